#!/usr/bin/env python3
"""End-to-end test of the web page in a real browser: Debian's headless Chromium driven over
WebDriver (Selenium, chromedriver from Debian; nothing is downloaded).

Usage: check_browser.py PATH/TO/bridgeseg OUT_DIR

Starts `bridgeseg serve` on 127.0.0.1:0 with an API key, then, as a user would:
- opens the page: the 401 of a wrong key is shown in the key dialog with the server's message
  and no scan is listed; then the right key;
- uploads a file that is not a point cloud: the page shows the server's error;
- uploads a synthetic beam scan through the file picker, waits until its views are ready;
- paints strokes on view 0 with real pointer events (the brush, every class of the view
  touched, far fewer pixels than a full mask) and one click of the fill-surface tool;
- submits the job, waits for it to succeed, then checks: the mean IoU of the result against the
  scan's true labels is at least 90 %; the 3D canvas shows at least three class colours
  (read back from a screenshot); the inventory table has one row per class present.
Screenshots go to OUT_DIR (painter.png, result.png, viewer.png). Exits non-zero on a failure.
"""
import io
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np
import plyfile
from PIL import Image
from selenium.webdriver.common.actions.action_builder import ActionBuilder
from selenium.webdriver.common.actions.pointer_input import PointerInput
from selenium.webdriver.common.actions import interaction
from selenium.webdriver.common.by import By
from selenium.webdriver.common.keys import Keys
from selenium.webdriver.support.ui import Select, WebDriverWait

BIN, OUT = sys.argv[1], sys.argv[2]
KEY = "browser-test-key"
# Strokes: brush diameter and the spacing of the rows and columns they follow, pixels.
BRUSH = int(os.environ.get("BRUSH", 7))
STEP = int(os.environ.get("STEP", 48))
# The label table (crates/pipeline/src/labels.rs PALETTE).
PALETTE = [(128, 128, 128), (0, 114, 178), (230, 159, 0), (213, 94, 0), (0, 158, 115), (204, 121, 167), (86, 180, 233), (240, 228, 66), (255, 255, 255)]

from testlib import check, chrome, finish  # noqa: E402


def start_server(data):
    env = dict(os.environ, BRIDGESEG_API_KEYS=KEY, BRIDGESEG_WORKERS="1")
    proc = subprocess.Popen([BIN, "--quiet", "serve", "--bind", "127.0.0.1:0", "--data-dir", data], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = proc.stdout.readline()
    m = re.search(r"listening on (http://\S+)", line)
    if not m:
        proc.kill()
        raise SystemExit(f"the server did not start: {line}{proc.stderr.read()}")
    return proc, m.group(1)


def get(base, path):
    req = urllib.request.Request(base + path, headers={"Authorization": f"Bearer {KEY}"})
    with urllib.request.urlopen(req, timeout=60) as r:
        return r.read()


def wait(driver, cond, timeout, what):
    try:
        return WebDriverWait(driver, timeout, poll_frequency=0.2).until(lambda d: cond(d))
    except Exception:
        driver.save_screenshot(os.path.join(OUT, "failure.png"))
        raise SystemExit(f"timed out after {timeout} s waiting for {what} (screenshot: {OUT}/failure.png)")


def strokes_for(truth, brush):
    """(class, brush, strokes) for each class of `truth`: the largest brush of BRUSH, 5, 3, 1 px
    whose strokes inside the class add up to 60 px or more (a user zooms in on a railing and
    takes a small brush)."""
    plans = {}
    for b in sorted({brush, 5, 3, 1}, reverse=True):
        for c, strokes in strokes_with(truth, b):
            length = sum(max(abs(q[0] - p[0]), abs(q[1] - p[1])) + 1 for p, q in strokes)
            if c not in plans or (plans[c][2] < 60 and length > plans[c][2]):
                plans[c] = (b, strokes, length)
    return [(c, b, strokes) for c, (b, strokes, _) in sorted(plans.items())]


def strokes_with(truth, brush):
    """Horizontal and vertical strokes inside each class of `truth` (H x W class ids, 255 none):
    along every STEP-th row and column of the class's extent (at least 4 lines across it), the
    middle of each run of the class at least 2 brushes long, shrunk by half a brush at each end;
    a class no run reaches gets one dot at its most interior pixel."""
    h, w = truth.shape
    out = []
    r = brush // 2
    # A sparse scan's view has empty pixels between its splats: plan on the classes' regions
    # with those gaps closed (each empty pixel takes a neighbour's class, 3 passes).
    truth = truth.copy()
    for _ in range(3):
        for sh in ((0, 1), (0, -1), (1, 0), (-1, 0)):
            moved = np.roll(truth, sh, axis=(0, 1))
            empty = truth == 255
            truth[empty] = moved[empty]
    for c in sorted(set(np.unique(truth)) - {255}):
        m = truth == c
        # Pixels at least r from another class in the four directions (a cheap erosion).
        inner = m.copy()
        for k in range(1, r + 1):
            inner[k:, :] &= m[:-k, :]
            inner[:-k, :] &= m[k:, :]
            inner[:, k:] &= m[:, :-k]
            inner[:, :-k] &= m[:, k:]
        mine = []
        for axis in (0, 1):
            lines = inner if axis == 0 else inner.T
            used = np.flatnonzero(lines.any(axis=1))
            if len(used) == 0:
                continue
            # Every STEP-th line of the class's extent, and at least 4 lines across it, so
            # that a thin member (a deck seen edge-on, a pier) gets strokes too.
            count = max(4, (used[-1] - used[0]) // STEP)
            for i in sorted(set(np.linspace(used[0], used[-1], count).round().astype(int))):
                row = lines[i]
                edges = np.flatnonzero(np.diff(np.concatenate([[0], row.astype(np.int8), [0]])))
                for a, b in zip(edges[::2], edges[1::2]):
                    if b - a >= 2 * brush:
                        a2, b2 = a + brush // 2, b - 1 - brush // 2
                        mine.append(((a2, i), (b2, i)) if axis == 0 else ((i, a2), (i, b2)))
        if not mine:
            ys, xs = np.nonzero(inner if inner.any() else m)
            k = len(xs) // 2
            mine.append(((xs[k], ys[k]), (xs[k], ys[k])))
        out.append((int(c), mine))
    return out


def main():
    os.makedirs(OUT, exist_ok=True)
    with tempfile.TemporaryDirectory() as d:
        scan = os.path.join(d, "beam.ply")
        subprocess.run([BIN, "--quiet", "synth", "--kind", "beam", "--seed", "7", "--points", "150000", "--out", scan], check=True)
        truth_pts = np.asarray(plyfile.PlyData.read(scan)["vertex"]["label"], dtype=np.int64)
        notcloud = os.path.join(d, "notes.ply")
        with open(notcloud, "w") as f:
            f.write("these are my site notes, not a point cloud\n")
        proc, base = start_server(os.path.join(d, "data"))
        driver = chrome()
        try:
            run(driver, base, scan, notcloud, truth_pts)
        finally:
            logs = driver.get_log("browser")
            # The test provokes a 401 (wrong key) and a 400 (an unavailable segmenter) on purpose;
            # the browser logs those answers as network errors.
            expected = lambda l: l.get("source") == "network" and re.search(r"status of (400|401)", l["message"])
            errors = [l for l in logs if l["level"] == "SEVERE" and not expected(l)]
            check(not errors, f"no JavaScript errors in the console {errors[:3]}")
            driver.quit()
            proc.terminate()
            proc.wait(timeout=30)
    finish("browser checks")


def run(driver, base, scan, notcloud, truth_pts):
    t0 = time.time()
    driver.get(base + "/")
    # No key yet: the page asks for one; a wrong key shows the server's 401 message.
    wait(driver, lambda d: d.find_element(By.ID, "key-dialog").get_attribute("open") is not None, 20, "the key dialog")
    key_input = driver.find_element(By.ID, "key-input")
    key_input.clear()
    key_input.send_keys("not-the-key")
    driver.find_element(By.ID, "key-save").click()
    wait(driver, lambda d: d.find_element(By.ID, "key-dialog").get_attribute("open") is not None, 20, "the key dialog after a wrong key")
    msg = driver.find_element(By.ID, "key-message").text
    check("API key" in msg or "key" in msg.lower(), f"a wrong key shows the server's 401 message: {msg!r}")
    check(len(driver.find_elements(By.CSS_SELECTOR, "#scans-table tbody tr")) == 0, "no scan is listed without the right key")
    key_input = driver.find_element(By.ID, "key-input")
    key_input.clear()
    key_input.send_keys(KEY)
    driver.find_element(By.ID, "key-save").click()

    # A file that is not a point cloud: the server's error on the page.
    driver.find_element(By.ID, "file-input").send_keys(notcloud)
    wait(driver, lambda d: d.find_element(By.ID, "upload-error").is_displayed(), 60, "the error of a non-point-cloud upload")
    err = driver.find_element(By.ID, "upload-error").text
    check("could not be prepared" in err or "refused" in err, f"a non-point-cloud upload shows the server's error: {err!r}")

    # The scan, through the file picker.
    driver.find_element(By.ID, "file-input").send_keys(scan)
    wait(driver, lambda d: d.execute_script("return state.scan && state.scan.status === 'ready' && painter.width > 0 && state.images.has(0)"), 300, "the scan's views")
    print(f"  (page load to the first rendered view, upload and preparation included: {time.time() - t0:.1f} s)")
    sid = driver.execute_script("return state.scan.id")
    n_views = driver.execute_script("return state.views.length")
    check(len(driver.find_elements(By.CSS_SELECTOR, "#views-gallery figure")) == n_views, f"the gallery shows the {n_views} views")

    # View 0's true mask, from its index map and the scan's labels (the test's oracle).
    npy = get(base, f"/v1/scans/{sid}/views/0/index.npy")
    hlen = int.from_bytes(npy[8:10], "little")
    shape = tuple(int(v) for v in re.search(rb"\((\d+), (\d+)\)", npy[10 : 10 + hlen]).groups())
    index = np.frombuffer(npy[10 + hlen :], dtype="<i4").reshape(shape)
    truth = np.where(index >= 0, truth_pts[np.maximum(index, 0)], 255)
    on_points = int((index >= 0).sum())

    brush = BRUSH
    driver.execute_script(f"const s = document.getElementById('brush-size'); s.value = {brush}; s.dispatchEvent(new Event('input'));")
    vp = driver.find_element(By.ID, "stage-viewport")
    driver.execute_script("arguments[0].scrollIntoView({block: 'center'})", vp)
    time.sleep(0.3)
    zoom, pan_x, pan_y = driver.execute_script("return [painter.zoom, painter.panX, painter.panY]")
    vw, vh = driver.execute_script("const r = arguments[0].getBoundingClientRect(); return [r.width, r.height]", vp)

    def offset(p):
        # Image pixel centre -> offset from the viewport element's centre, CSS pixels.
        return (int(round(pan_x + (p[0] + 0.5) * zoom - vw / 2)), int(round(pan_y + (p[1] + 0.5) * zoom - vh / 2)))

    plan = strokes_for(truth, brush)
    body = driver.find_element(By.TAG_NAME, "body")
    size = brush
    for cls, b, strokes in plan:
        body.send_keys(str(cls))  # the palette's keyboard shortcut
        while size > b:  # the brush-size shortcuts
            body.send_keys("[")
            size -= 1
        while size < b:
            body.send_keys("]")
            size += 1
        mouse = PointerInput(interaction.POINTER_MOUSE, "mouse")
        actions = ActionBuilder(driver, mouse=mouse, duration=0)
        for a, b in strokes:
            ax, ay = offset(a)
            bx, by = offset(b)
            actions.pointer_action.move_to(vp, ax, ay).pointer_down()
            n = max(1, int(max(abs(bx - ax), abs(by - ay)) // 8))
            for k in range(1, n + 1):
                actions.pointer_action.move_to(vp, ax + (bx - ax) * k // n, ay + (by - ay) * k // n)
            actions.pointer_action.pointer_up()
        actions.perform()
    # One click of the fill-surface tool on the deck's most interior road pixel, then undone
    # and redone (the tool and the history are exercised; the result is what stays painted).
    deck = truth == 1
    if deck.any():
        ys, xs = np.nonzero(deck)
        k = len(xs) // 2
        body.send_keys("1")
        body.send_keys("f")
        fill_actions = ActionBuilder(driver, mouse=PointerInput(interaction.POINTER_MOUSE, "mouse"), duration=0)
        fill_actions.pointer_action.move_to(vp, *offset((xs[k], ys[k]))).click()
        before = driver.execute_script("return countAnnotated(0)")
        fill_actions.perform()
        wait(driver, lambda d: "filled" in d.find_element(By.ID, "fill-info").text or "no point" in d.find_element(By.ID, "fill-info").text, 20, "the fill")
        info = driver.find_element(By.ID, "fill-info").text
        after = driver.execute_script("return countAnnotated(0)")
        check(after > before, f"the fill-surface click labelled the surface: {info!r}")
        body.send_keys(Keys.CONTROL, "z")
        check(driver.execute_script("return countAnnotated(0)") == before, "undo takes the fill back")
        body.send_keys(Keys.CONTROL, "y")
        check(driver.execute_script("return countAnnotated(0)") == after, "redo puts it back")
        body.send_keys("b")

    # The eraser takes paint off (then undone); the wheel zooms about the cursor; Fit restores.
    count = lambda: driver.execute_script("return countAnnotated(0)")
    before = count()
    (a, b) = plan[0][2][0]
    body.send_keys("e")
    er = ActionBuilder(driver, mouse=PointerInput(interaction.POINTER_MOUSE, "mouse"), duration=0)
    er.pointer_action.move_to(vp, *offset(a)).pointer_down().move_to(vp, *offset(b)).pointer_up()
    er.perform()
    check(count() < before, f"the eraser removed paint ({before} -> {count()} px)")
    body.send_keys(Keys.CONTROL, "z")
    check(count() == before, "undo restores the erased stroke")
    body.send_keys("b")
    z0 = driver.execute_script("return painter.zoom")
    driver.execute_script("arguments[0].dispatchEvent(new WheelEvent('wheel', {deltaY: -300, clientX: 300, clientY: 300, bubbles: true, cancelable: true}))", vp)
    z1 = driver.execute_script("return painter.zoom")
    driver.find_element(By.ID, "zoom-fit").click()
    check(z1 > z0 * 1.3 and abs(driver.execute_script("return painter.zoom") - z0) < 1e-6, f"the wheel zooms in ({z0:.3f} -> {z1:.3f}) and Fit restores")

    painted = np.frombuffer(bytes(driver.execute_script("return Array.from(state.prompts.get(0))")), dtype=np.uint8).reshape(shape)
    ann = (painted != 255) & (index >= 0)
    classes_view = sorted(set(np.unique(truth)) - {255})
    check(all(((painted == c) & ann).any() for c in classes_view), f"every class of view 0 is painted ({len(classes_view)} classes)")
    share = ann.sum() / on_points
    check(share < 0.3, f"far fewer pixels than a full mask: {ann.sum()} of {on_points} ({100 * share:.1f} %)")
    agree = (painted[ann] == truth[ann]).mean()
    check(agree > 0.97, f"the painted pixels carry their true class ({100 * agree:.1f} %)")
    rows = driver.find_elements(By.CSS_SELECTOR, "#counts-table tbody tr")
    check(len(rows) == len(PALETTE), "the per-class pixel counts list every class")
    driver.find_element(By.ID, "painter-panel").screenshot(os.path.join(OUT, "painter.png"))

    # A segmenter the server does not have: the refusal is shown.
    Select(driver.find_element(By.ID, "segmenter")).select_by_value("seggpt")
    driver.find_element(By.ID, "submit-job").click()
    wait(driver, lambda d: d.find_element(By.ID, "job-error").is_displayed(), 30, "the refusal of an unavailable segmenter")
    check("seggpt" in driver.find_element(By.ID, "job-error").text, f"an unavailable segmenter shows the server's message: {driver.find_element(By.ID, 'job-error').text!r}")
    Select(driver.find_element(By.ID, "segmenter")).select_by_value("builtin")
    # A job cancelled from the page ends cancelled.
    driver.find_element(By.ID, "submit-job").click()
    wait(driver, lambda d: d.execute_script("return state.job") is not None, 30, "the job to be accepted")
    cancelled = driver.execute_script("return state.job")
    driver.find_element(By.ID, "cancel-job").click()
    wait(driver, lambda d: "cancelled" in d.find_element(By.CSS_SELECTOR, "#job-progress .label").text or "succeeded" in d.find_element(By.CSS_SELECTOR, "#job-progress .label").text, 120, "the cancelled job to end")
    check(json.loads(get(base, f"/v1/jobs/{cancelled}"))["status"] == "cancelled", "Cancel stops the job (status cancelled)")

    driver.find_element(By.ID, "submit-job").click()
    wait(driver, lambda d: d.execute_script("return state.job") not in (None, cancelled), 30, "the job to be accepted")
    wait(driver, lambda d: "succeeded" in d.find_element(By.CSS_SELECTOR, "#job-progress .label").text or d.find_element(By.ID, "job-error").is_displayed(), 900, "the job")
    check(not driver.find_element(By.ID, "job-error").is_displayed(), "the job succeeded")
    job = driver.execute_script("return state.job")
    wait(driver, lambda d: len(d.find_elements(By.CSS_SELECTOR, "#inventory-classes tbody tr")) > 0 and d.execute_script("return window.bridgesegViewer && window.bridgesegViewer.cloud !== null"), 120, "the result")
    time.sleep(1.0)

    # The result against the scan's true labels.
    ply = plyfile.PlyData.read(io.BytesIO(get(base, f"/v1/jobs/{job}/result.ply")))
    pred = np.asarray(ply["vertex"]["label"], dtype=np.int64)
    check(len(pred) == len(truth_pts), f"the result has every point ({len(pred)})")
    ious = []
    for c in sorted(set(np.unique(truth_pts)) | set(np.unique(pred))):
        inter = np.sum((pred == c) & (truth_pts == c))
        union = np.sum((pred == c) | (truth_pts == c))
        if np.sum(truth_pts == c) > 0:
            ious.append(inter / union)
            print(f"        class {c}: IoU {100 * inter / union:.2f} %, painted {int(((painted == c) & ann).sum())} px")
    miou = float(np.mean(ious))
    check(miou >= 0.90, f"mean IoU against the true labels {100 * miou:.2f} % >= 90 % ({len(ious)} classes)")

    # The 3D canvas, read back from a screenshot.
    canvas = driver.find_element(By.ID, "viewer-canvas")
    png = canvas.screenshot_as_png
    with open(os.path.join(OUT, "viewer.png"), "wb") as f:
        f.write(png)
    img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(np.int32)
    seen = []
    for c, col in enumerate(PALETTE):
        near = np.all(np.abs(img - np.array(col)) <= 3, axis=2).sum()
        if near >= 30:
            seen.append(c)
    check(len(seen) >= 3, f"the 3D canvas shows {len(seen)} class colours {seen} (at least 3)")
    present = sorted(set(np.unique(pred)))
    inv_rows = driver.find_elements(By.CSS_SELECTOR, "#inventory-classes tbody tr")
    check(len(inv_rows) == len(present), f"the inventory table has one row per class present ({len(inv_rows)} rows, {len(present)} classes)")
    # Picking a point shows its class and coordinates.
    a = ActionBuilder(driver, mouse=PointerInput(interaction.POINTER_MOUSE, "mouse"), duration=0)
    a.pointer_action.move_to(canvas, 0, 0).click()
    a.perform()
    pick = driver.find_element(By.ID, "pick-info").text
    check("(" in pick or "no point" in pick, f"a click in the 3D view answers: {pick!r}")
    masks = driver.find_elements(By.CSS_SELECTOR, "#masks-gallery figure")
    check(len(masks) == n_views, f"every view's predicted mask is shown ({len(masks)})")
    driver.find_element(By.ID, "result-panel").screenshot(os.path.join(OUT, "result.png"))

    # Correct and rerun: a result view's mask into the painter, sent as one more prompt.
    k = n_views - 1
    driver.find_element(By.CSS_SELECTOR, f'button[data-correct="{k}"]').click()
    wait(driver, lambda d: d.execute_script(f"return state.view === {k} && countAnnotated({k}) > 0"), 30, "the corrected view in the painter")
    driver.find_element(By.ID, "submit-job").click()
    wait(driver, lambda d: d.execute_script("return state.job") != job, 30, "the second job")
    wait(driver, lambda d: "succeeded" in d.find_element(By.CSS_SELECTOR, "#job-progress .label").text or d.find_element(By.ID, "job-error").is_displayed(), 900, "the second job")
    job2 = driver.execute_script("return state.job")
    j2 = json.loads(get(base, f"/v1/jobs/{job2}"))
    check(j2["status"] == "succeeded" and j2["prompt_views"] == [0, k], f"the rerun succeeded with prompts of views {j2['prompt_views']}")

    # Delete the scan that failed, through its row's button and the confirmation.
    scans = json.loads(get(base, "/v1/scans"))["items"]
    bad = [x["id"] for x in scans if x["status"] == "failed"]
    check(len(bad) == 1, "the non-point-cloud upload is listed as failed")
    driver.find_element(By.CSS_SELECTOR, f'#scans-table tr[data-scan="{bad[0]}"] button').click()
    WebDriverWait(driver, 10).until(lambda d: d.switch_to.alert).accept()
    wait(driver, lambda d: not d.find_elements(By.CSS_SELECTOR, f'#scans-table tr[data-scan="{bad[0]}"]'), 20, "the deleted scan's row to go")
    left = [x["id"] for x in json.loads(get(base, "/v1/scans"))["items"]]
    check(left == [sid], f"deleting from the page removed the scan on the server ({len(left)} left)")


if __name__ == "__main__":
    main()
