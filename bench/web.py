#!/usr/bin/env python3
"""bench/web: see that script. Prints medians (and every run) as Markdown rows."""
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.request

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
from testlib import chrome  # noqa: E402
import plyfile
from selenium.webdriver.common.by import By
from selenium.webdriver.support.ui import WebDriverWait

BIN, POINTS = sys.argv[1], int(sys.argv[2])


def api(base, path, method="GET", data=None, headers=None):
    req = urllib.request.Request(base + path, data=data, method=method, headers=headers or {})
    with urllib.request.urlopen(req, timeout=600) as r:
        return r.read(), dict(r.headers)


def wait_status(base, path, pending):
    while True:
        v = json.loads(api(base, path)[0])
        if v["status"] not in pending:
            return v
        time.sleep(0.5)


def main():
    with tempfile.TemporaryDirectory() as d:
        scan = os.path.join(d, "scan.ply")
        subprocess.run([BIN, "--quiet", "synth", "--kind", "beam", "--seed", "1", "--points", str(POINTS), "--out", scan], check=True)
        proc = subprocess.Popen([BIN, "--quiet", "serve", "--bind", "127.0.0.1:0", "--data-dir", os.path.join(d, "data")], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        base = re.search(r"(http://\S+)", proc.stdout.readline()).group(1)
        try:
            run(base, scan)
        finally:
            proc.terminate()
            proc.wait(timeout=60)


def run(base, scan):
    t0 = time.time()
    with open(scan, "rb") as f:
        body, _ = api(base, "/v1/scans?format=ply&name=bench.ply", "POST", f.read())
    sid = json.loads(body)["id"]
    s = wait_status(base, f"/v1/scans/{sid}", ["preparing"])
    print(f"scan: {s['points']} points, {s['views']} views, upload + preparation {time.time() - t0:.1f} s")
    # An oracle prompt of view 0 (bench/oracle_prompt.py's rule: each pixel's point's label).
    npy, _ = api(base, f"/v1/scans/{sid}/views/0/index.npy")
    hl = int.from_bytes(npy[8:10], "little")
    h, w = (int(v) for v in re.search(rb"\((\d+), (\d+)\)", npy[10 : 10 + hl]).groups())
    index = np.frombuffer(npy[10 + hl :], dtype="<i4").reshape(h, w)
    labels = np.asarray(plyfile.PlyData.read(scan)["vertex"]["label"])
    mask = np.where(index >= 0, labels[np.maximum(index, 0)], 255).astype(np.uint8)
    from PIL import Image
    import io

    buf = io.BytesIO()
    Image.fromarray(mask, mode="L").save(buf, format="PNG")
    boundary = "benchboundary"
    parts = [f'--{boundary}\r\nContent-Disposition: form-data; name="scan_id"\r\n\r\n{sid}\r\n'.encode(),
             f'--{boundary}\r\nContent-Disposition: form-data; name="prompt"; filename="p.png"\r\nContent-Type: image/png\r\n\r\n'.encode() + buf.getvalue() + b"\r\n",
             f"--{boundary}--\r\n".encode()]
    t1 = time.time()
    body, _ = api(base, "/v1/jobs", "POST", b"".join(parts), {"Content-Type": f"multipart/form-data; boundary={boundary}"})
    jid = json.loads(body)["id"]
    j = wait_status(base, f"/v1/jobs/{jid}", ["queued", "running"])
    print(f"job: {j['status']} in {time.time() - t1:.1f} s")
    preview, _ = api(base, f"/v1/jobs/{jid}/preview.bin")
    n = int.from_bytes(preview[8:12], "little")
    print(f"preview: {n} points, {len(preview) / 1e6:.1f} MB")

    # Fill latency at the server: a road pixel (the deck pixel with most deck pixels within 12 px).
    deck = (mask == 1).astype(np.int32)
    ii = np.cumsum(np.cumsum(np.pad(deck, ((1, 0), (1, 0))), 0), 1)
    r = 12
    ys, xs = np.nonzero(deck)
    y0, y1, x0, x1 = np.maximum(ys - r, 0), np.minimum(ys + r + 1, h), np.maximum(xs - r, 0), np.minimum(xs + r + 1, w)
    k = np.argmax(ii[y1, x1] - ii[y0, x1] - ii[y1, x0] + ii[y0, x0])
    fx, fy = int(xs[k]), int(ys[k])
    server = []
    for _ in range(21):
        t = time.perf_counter()
        _, hd = api(base, f"/v1/scans/{sid}/views/0/fill?x={fx}&y={fy}")
        server.append(1000 * (time.perf_counter() - t))
    print(f"fill (HTTP round trip, {hd.get('x-fill-pixels', hd.get('X-Fill-Pixels'))} px): median {statistics.median(server):.1f} ms, max {max(server):.1f} ms over {len(server)}")

    driver = chrome()
    try:
        first = []
        for _ in range(5):
            t = time.perf_counter()
            driver.get(base + "/")
            WebDriverWait(driver, 60, 0.02).until(lambda dr: dr.find_elements(By.CSS_SELECTOR, f'#scans-table tr[data-scan="{sid}"] td'))
            driver.find_element(By.CSS_SELECTOR, f'#scans-table tr[data-scan="{sid}"] td').click()
            WebDriverWait(driver, 60, 0.02).until(lambda dr: dr.execute_script("return state.images.has(0) && painter.width > 0"))
            first.append(time.perf_counter() - t)
        print(f"page load to the first rendered view (scan ready): median {statistics.median(first):.2f} s, runs {[round(v, 2) for v in first]}")
        page_fill = []
        for _ in range(5):
            ms = driver.execute_async_script(
                "const done = arguments[arguments.length - 1]; const t = performance.now();"
                f"fillAt([{fx}, {fy}]).then(() => done(performance.now() - t));")
            page_fill.append(ms)
        print(f"fill in the page (request, decode, label, redraw): median {statistics.median(page_fill):.0f} ms, runs {[round(v) for v in page_fill]}")
        driver.execute_script(f"watchJob('{jid}')")
        WebDriverWait(driver, 300, 0.1).until(lambda dr: dr.execute_script("return window.bridgesegViewer && window.bridgesegViewer.cloud !== null"))
        gl = driver.execute_script("const gl = document.getElementById('viewer-canvas').getContext('webgl2'); const e = gl.getExtension('WEBGL_debug_renderer_info'); return e ? gl.getParameter(e.UNMASKED_RENDERER_WEBGL) : gl.getParameter(gl.RENDERER)")
        size = driver.execute_script("const c = document.getElementById('viewer-canvas'); return [c.width, c.height]")
        driver.set_script_timeout(600)
        ms = [driver.execute_script("return window.bridgesegViewer.drawTimeMs(5)") for _ in range(3)]
        print(f"3D viewer, {n} points on a {size[0]}x{size[1]} canvas, renderer {gl!r}")
        print(f"  a full redraw (all {n} points, waited for by a read-back): median {statistics.median(ms):.0f} ms ({1000 / statistics.median(ms):.1f} fps), runs {[round(v) for v in ms]}")
        runs = [driver.execute_async_script("const done = arguments[arguments.length - 1]; window.bridgesegViewer.measureFps(6).then(done);") for _ in range(3)]
        fps = [r["fps"] for r in runs]
        print(f"  orbiting with the adaptive prefix: median {statistics.median(fps):.1f} fps at a median {statistics.median([r['points'] for r in runs]):.0f} points per frame, runs {[(round(r['fps'], 1), r['points']) for r in runs]}")
    finally:
        driver.quit()


if __name__ == "__main__":
    main()
