// The bridgeseg web page: scans, the prompt painter, jobs and results, on the public /v1 API
// only (everything here can be scripted with curl too; see the README and openapi.yaml).
"use strict";

const CLASSES = JSON.parse(document.getElementById("labels").textContent).classes;
const FEW_PIXELS = JSON.parse(document.getElementById("labels").textContent).few_prompt_pixels;
const UNANNOTATED = 255;
const $ = (s) => document.querySelector(s);
const el = (tag, attrs = {}, ...children) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (k === "class") e.className = v;
    else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else e.setAttribute(k, v);
  }
  for (const c of children) e.append(c instanceof Node ? c : document.createTextNode(String(c)));
  return e;
};

// ---------------------------------------------------------------- API

const state = {
  key: localStorage.getItem("bridgeseg.key") || "",
  scans: [],
  scan: null, // the selected scan's JSON
  views: [], // its views.json "views"
  view: 0, // the painter's view
  prompts: new Map(), // view -> Uint8Array of class ids (255: unannotated)
  promptOrder: [], // views in the order they were first painted (the first is the job's prompt_view)
  indexMaps: new Map(), // view -> Int32Array
  images: new Map(), // view -> ImageBitmap
  imageUrls: new Map(), // view -> object URL of its PNG
  job: null,
  jobTimer: null,
};

class ApiError extends Error {
  constructor(status, body) {
    super(body?.error?.message || `HTTP ${status}`);
    this.status = status;
    this.code = body?.error?.code;
  }
}

function authHeaders() {
  return state.key ? { Authorization: "Bearer " + state.key } : {};
}

async function api(path, opts = {}) {
  const res = await fetch(path, { ...opts, headers: { ...authHeaders(), ...(opts.headers || {}) } });
  if (!res.ok) {
    let body = null;
    try { body = await res.json(); } catch (_) { /* not JSON */ }
    const err = new ApiError(res.status, body);
    if (res.status === 401) askForKey(err.message);
    throw err;
  }
  return res;
}
const apiJson = async (path, opts) => (await api(path, opts)).json();

function setStatus(text) { $("#status").textContent = text; }

function askForKey(message) {
  $("#key-message").textContent = message;
  $("#key-input").value = state.key;
  const d = $("#key-dialog");
  if (!d.open) d.showModal();
}

$("#key-button").addEventListener("click", () => askForKey(state.key ? "The key this page sends as a Bearer token." : "Enter the API key this server gave you (none is needed when the server has no keys)."));
$("#key-form").addEventListener("submit", (e) => {
  if (e.submitter && e.submitter.value === "save") {
    state.key = $("#key-input").value.trim();
    localStorage.setItem("bridgeseg.key", state.key);
    // Nothing from the previous key's tenant stays on the page.
    resetScan();
    refreshScans();
  }
});

// ---------------------------------------------------------------- scans

function scanLabel(s) { return s.name || s.id.slice(0, 8); }

async function refreshScans() {
  let list;
  try { list = await apiJson("/v1/scans?limit=200"); } catch (e) { setStatus(e.message); state.scans = []; renderScans(); return; }
  state.scans = list.items;
  renderScans();
  if (state.scan) {
    const s = state.scans.find((x) => x.id === state.scan.id);
    if (!s) resetScan();
    else if (s.status === "ready" && state.scan.status !== "ready") selectScan(s);
    else state.scan = s;
  }
  if (state.scans.some((s) => s.status === "preparing")) setTimeout(refreshScans, 1000);
}

function renderScans() {
  const body = $("#scans-table tbody");
  body.replaceChildren();
  for (const s of state.scans) {
    let status = s.status;
    if (s.status === "preparing") status = `preparing: ${s.stage || "queued"} ${Math.round((s.progress || 0) * 100)} %`;
    if (s.status === "failed") status = `failed: ${s.error?.message || ""}`;
    const row = el("tr", { "data-scan": s.id, class: state.scan?.id === s.id ? "selected" : "" },
      el("td", { title: s.id, onclick: () => s.status === "ready" && selectScan(s) }, scanLabel(s)),
      el("td", { class: "scan-status" }, status),
      el("td", {}, s.points != null ? s.points.toLocaleString() : ""),
      el("td", {}, el("button", { type: "button", title: "Delete this scan and its jobs", onclick: () => deleteScan(s) }, "Delete")));
    body.append(row);
  }
}

async function deleteScan(s) {
  if (!confirm(`Delete scan ${scanLabel(s)} and all its jobs and results?`)) return;
  try { await api(`/v1/scans/${s.id}`, { method: "DELETE" }); } catch (e) { setStatus(e.message); return; }
  if (state.scan?.id === s.id) resetScan();
  refreshScans();
}

function upload(file) {
  const ext = (file.name.split(".").pop() || "").toLowerCase();
  const known = ["ply", "las", "laz", "e57", "xyz", "txt", "csv", "pts"];
  const q = new URLSearchParams({ name: file.name.slice(0, 200) });
  if (known.includes(ext)) q.set("format", ext);
  const bar = $("#upload-progress"), err = $("#upload-error");
  err.hidden = true;
  bar.hidden = false;
  setProgress(bar, 0, `uploading ${file.name}`);
  const xhr = new XMLHttpRequest();
  xhr.open("POST", "/v1/scans?" + q);
  for (const [k, v] of Object.entries(authHeaders())) xhr.setRequestHeader(k, v);
  xhr.upload.onprogress = (e) => { if (e.lengthComputable) setProgress(bar, e.loaded / e.total, `uploading ${file.name}: ${Math.round((100 * e.loaded) / e.total)} %`); };
  xhr.onload = () => {
    let body = null;
    try { body = JSON.parse(xhr.responseText); } catch (_) { /* empty */ }
    if (xhr.status >= 200 && xhr.status < 300) {
      setProgress(bar, 1, `uploaded ${file.name}; the server is preparing its views`);
      state.pendingSelect = body.id;
      refreshScans();
      waitForScan(body.id);
    } else {
      bar.hidden = true;
      err.textContent = `upload refused (${xhr.status}): ${body?.error?.message || xhr.statusText}`;
      err.hidden = false;
      if (xhr.status === 401) askForKey(body?.error?.message || "unauthorized");
    }
  };
  xhr.onerror = () => { bar.hidden = true; err.textContent = "the upload failed: the connection was lost"; err.hidden = false; };
  xhr.send(file);
}

async function waitForScan(id) {
  const bar = $("#upload-progress"), err = $("#upload-error");
  for (;;) {
    let s;
    try { s = await apiJson(`/v1/scans/${id}`); } catch (e) { err.textContent = e.message; err.hidden = false; return; }
    if (s.status === "preparing") setProgress(bar, s.progress || 0, `preparing views: ${s.stage || "queued"} ${Math.round((s.progress || 0) * 100)} %`);
    else if (s.status === "failed") { bar.hidden = true; err.textContent = `the scan could not be prepared: ${s.error?.message}`; err.hidden = false; refreshScans(); return; }
    else { setProgress(bar, 1, `ready: ${s.points.toLocaleString()} points, ${s.views} views`); refreshScans(); if (state.pendingSelect === id) selectScan(s); return; }
    await sleep(500);
  }
}

const sleep = (ms) => new Promise((r) => setTimeout(r, ms));

function setProgress(bar, frac, text) {
  bar.querySelector(".bar").style.width = `${Math.round(Math.max(0, Math.min(1, frac)) * 100)}%`;
  bar.querySelector(".label").textContent = text;
}

$("#file-input").addEventListener("change", (e) => { if (e.target.files[0]) upload(e.target.files[0]); e.target.value = ""; });
const zone = $("#drop-zone");
zone.addEventListener("dragover", (e) => { e.preventDefault(); zone.classList.add("over"); });
zone.addEventListener("dragleave", () => zone.classList.remove("over"));
zone.addEventListener("drop", (e) => { e.preventDefault(); zone.classList.remove("over"); if (e.dataTransfer.files[0]) upload(e.dataTransfer.files[0]); });

function resetScan() {
  state.scan = null; state.views = []; state.prompts.clear(); state.promptOrder = []; state.indexMaps.clear(); state.images.clear();
  for (const u of state.imageUrls.values()) URL.revokeObjectURL(u);
  state.imageUrls.clear();
  state.job = null;
  clearTimeout(state.jobTimer);
  $("#work").hidden = true;
  $("#result-panel").hidden = true;
}

async function selectScan(s) {
  if (state.scan?.id !== s.id) resetScan();
  state.scan = s;
  state.pendingSelect = null;
  renderScans();
  $("#work").hidden = false;
  $("#scan-title").textContent = scanLabel(s);
  const vj = await apiJson(`/v1/scans/${s.id}/views`);
  state.views = vj.views;
  renderGallery();
  await openView(0);
  refreshJobs();
}

// ---------------------------------------------------------------- views

async function viewImage(k) {
  if (!state.images.has(k)) {
    const blob = await (await api(`/v1/scans/${state.scan.id}/views/${k}/image.png`)).blob();
    state.images.set(k, await createImageBitmap(blob));
  }
  return state.images.get(k);
}

async function indexMap(k) {
  if (!state.indexMaps.has(k)) {
    const buf = await (await api(`/v1/scans/${state.scan.id}/views/${k}/index.npy`)).arrayBuffer();
    const dv = new DataView(buf);
    const hlen = dv.getUint16(8, true);
    state.indexMaps.set(k, new Int32Array(buf.slice(10 + hlen)));
  }
  return state.indexMaps.get(k);
}

/** The views' thumbnails (fetched once per scan). */
function renderGallery() {
  const g = $("#views-gallery");
  g.replaceChildren();
  state.views.forEach((v, k) => {
    const img = el("img", { alt: `view ${k}` });
    const fig = el("figure", { "data-view": k, class: k === state.view ? "selected" : "", onclick: () => openView(k) }, img, el("figcaption", {}, `view ${k}`));
    g.append(fig);
    viewImageUrl(k).then((u) => { img.src = u; }).catch(() => {});
  });
  markPainted();
}

/** Mark the thumbnails of views with a painted prompt. */
function markPainted() {
  document.querySelectorAll("#views-gallery figure").forEach((f) => {
    const k = Number(f.dataset.view);
    f.querySelector("figcaption").textContent = `view ${k}${countAnnotated(k) > 0 ? " ●" : ""}`;
  });
}

async function viewImageUrl(k) {
  if (!state.imageUrls.has(k)) {
    const blob = await (await api(`/v1/scans/${state.scan.id}/views/${k}/image.png`)).blob();
    state.imageUrls.set(k, URL.createObjectURL(blob));
  }
  return state.imageUrls.get(k);
}

function countAnnotated(k) {
  const m = state.prompts.get(k);
  if (!m) return 0;
  let n = 0;
  for (let i = 0; i < m.length; i++) if (m[i] !== UNANNOTATED) n++;
  return n;
}

// ---------------------------------------------------------------- painter

const painter = {
  tool: "brush", cls: 1, size: 6, zoom: 1, panX: 0, panY: 0, undo: [], redo: [], width: 0, height: 0,
  imageCanvas: $("#image-canvas"), maskCanvas: $("#mask-canvas"), stage: $("#stage"), viewport: $("#stage-viewport"),
};

function promptOf(k) {
  if (!state.prompts.has(k)) {
    const v = state.views[k];
    state.prompts.set(k, new Uint8Array(v.width * v.height).fill(UNANNOTATED));
  }
  if (!state.promptOrder.includes(k)) state.promptOrder.push(k);
  return state.prompts.get(k);
}

async function openView(k) {
  state.view = k;
  const v = state.views[k];
  painter.width = v.width; painter.height = v.height;
  for (const c of [painter.imageCanvas, painter.maskCanvas]) { c.width = v.width; c.height = v.height; }
  painter.stage.style.width = v.width + "px";
  painter.stage.style.height = v.height + "px";
  painter.undo = []; painter.redo = [];
  $("#painter-view").textContent = k;
  document.querySelectorAll("#views-gallery figure").forEach((f) => f.classList.toggle("selected", Number(f.dataset.view) === k));
  const [img] = await Promise.all([viewImage(k), indexMap(k)]);
  painter.imageCanvas.getContext("2d").drawImage(img, 0, 0);
  drawMask();
  renderCounts();
  fitView();
}

function currentMask() { return state.prompts.get(state.view); }

function fitView() {
  const vw = painter.viewport.clientWidth, vh = painter.viewport.clientHeight;
  painter.zoom = Math.min(vw / painter.width, vh / painter.height);
  painter.panX = (vw - painter.width * painter.zoom) / 2;
  painter.panY = (vh - painter.height * painter.zoom) / 2;
  applyTransform();
}

// The viewport changes size with the window and the counts beside it: fit the view again.
new ResizeObserver(() => { if (painter.width) fitView(); }).observe(painter.viewport);

function applyTransform() {
  painter.stage.style.transform = `translate(${painter.panX}px, ${painter.panY}px) scale(${painter.zoom})`;
}

/** Redraw the mask layer (all of it, or the rectangle [x0, x1) x [y0, y1)). */
function drawMask(x0 = 0, y0 = 0, x1 = painter.width, y1 = painter.height) {
  const m = currentMask();
  const ctx = painter.maskCanvas.getContext("2d");
  x0 = Math.max(0, x0 | 0); y0 = Math.max(0, y0 | 0); x1 = Math.min(painter.width, Math.ceil(x1)); y1 = Math.min(painter.height, Math.ceil(y1));
  if (x1 <= x0 || y1 <= y0) return;
  const img = ctx.createImageData(x1 - x0, y1 - y0);
  const d = img.data;
  if (m) {
    for (let y = y0; y < y1; y++) for (let x = x0; x < x1; x++) {
      const c = m[y * painter.width + x];
      if (c === UNANNOTATED) continue;
      const o = ((y - y0) * (x1 - x0) + (x - x0)) * 4, col = CLASSES[c]?.color || [255, 0, 255];
      d[o] = col[0]; d[o + 1] = col[1]; d[o + 2] = col[2]; d[o + 3] = 255;
    }
  }
  ctx.putImageData(img, x0, y0);
}

function imageCoords(e) {
  const r = painter.viewport.getBoundingClientRect();
  return [(e.clientX - r.left - painter.panX) / painter.zoom, (e.clientY - r.top - painter.panY) / painter.zoom];
}

function pushUndo() {
  painter.undo.push({ view: state.view, mask: promptOf(state.view).slice() });
  if (painter.undo.length > 40) painter.undo.shift();
  painter.redo = [];
}

function stamp(m, cx, cy, value) {
  const r = painter.size / 2, w = painter.width, h = painter.height;
  const x0 = Math.max(0, Math.floor(cx - r)), x1 = Math.min(w - 1, Math.ceil(cx + r));
  const y0 = Math.max(0, Math.floor(cy - r)), y1 = Math.min(h - 1, Math.ceil(cy + r));
  for (let y = y0; y <= y1; y++) for (let x = x0; x <= x1; x++) {
    if ((x + 0.5 - cx) ** 2 + (y + 0.5 - cy) ** 2 <= r * r + 0.25) m[y * w + x] = value;
  }
}

function strokeTo(from, to) {
  const m = promptOf(state.view);
  const value = painter.tool === "eraser" ? UNANNOTATED : painter.cls;
  const steps = Math.max(1, Math.ceil(Math.hypot(to[0] - from[0], to[1] - from[1]) / Math.max(1, painter.size / 4)));
  for (let s = 1; s <= steps; s++) stamp(m, from[0] + ((to[0] - from[0]) * s) / steps, from[1] + ((to[1] - from[1]) * s) / steps, value);
  if (steps === 1) stamp(m, from[0], from[1], value);
  const r = painter.size / 2 + 2;
  drawMask(Math.min(from[0], to[0]) - r, Math.min(from[1], to[1]) - r, Math.max(from[0], to[0]) + r, Math.max(from[1], to[1]) + r);
}

let drag = null;
let spaceDown = false;
painter.viewport.addEventListener("contextmenu", (e) => e.preventDefault());
painter.viewport.addEventListener("pointerdown", (e) => {
  painter.viewport.setPointerCapture(e.pointerId);
  const p = imageCoords(e);
  if (painter.tool === "pan" || spaceDown || e.button === 1 || e.button === 2) { drag = { pan: true, x: e.clientX, y: e.clientY }; return; }
  if (painter.tool === "fill") { fillAt(p); return; }
  pushUndo();
  drag = { pan: false, last: p };
  strokeTo(p, p);
});
painter.viewport.addEventListener("pointermove", (e) => {
  if (!drag) return;
  if (drag.pan) {
    painter.panX += e.clientX - drag.x; painter.panY += e.clientY - drag.y;
    drag.x = e.clientX; drag.y = e.clientY;
    applyTransform();
    return;
  }
  // Coalesced events keep fast strokes continuous.
  const events = e.getCoalescedEvents ? e.getCoalescedEvents() : [e];
  for (const ev of events.length ? events : [e]) {
    const p = imageCoords(ev);
    strokeTo(drag.last, p);
    drag.last = p;
  }
});
const endStroke = () => { if (drag && !drag.pan) { renderCounts(); markPainted(); } drag = null; };
painter.viewport.addEventListener("pointerup", endStroke);
painter.viewport.addEventListener("pointercancel", endStroke);
painter.viewport.addEventListener("wheel", (e) => {
  e.preventDefault();
  const r = painter.viewport.getBoundingClientRect();
  const mx = e.clientX - r.left, my = e.clientY - r.top;
  const f = Math.exp(-e.deltaY * 0.0015);
  const z = Math.max(0.1, Math.min(32, painter.zoom * f));
  painter.panX = mx - ((mx - painter.panX) * z) / painter.zoom;
  painter.panY = my - ((my - painter.panY) * z) / painter.zoom;
  painter.zoom = z;
  applyTransform();
}, { passive: false });

async function fillAt(p) {
  const x = Math.floor(p[0]), y = Math.floor(p[1]);
  if (x < 0 || y < 0 || x >= painter.width || y >= painter.height) return;
  const t0 = performance.now();
  let res;
  try { res = await api(`/v1/scans/${state.scan.id}/views/${state.view}/fill?x=${x}&y=${y}`); } catch (e) { $("#fill-info").textContent = e.message; return; }
  const bmp = await createImageBitmap(await res.blob());
  const c = new OffscreenCanvas(bmp.width, bmp.height);
  const ctx = c.getContext("2d");
  ctx.drawImage(bmp, 0, 0);
  const d = ctx.getImageData(0, 0, bmp.width, bmp.height).data;
  pushUndo();
  const m = promptOf(state.view);
  let n = 0, x0 = painter.width, y0 = painter.height, x1 = 0, y1 = 0;
  const w = painter.width;
  for (let i = 0; i < m.length; i++) {
    if (d[4 * i] > 127) {
      m[i] = painter.cls; n++;
      const px = i % w, py = (i - px) / w;
      if (px < x0) x0 = px; if (px > x1) x1 = px; if (py < y0) y0 = py; if (py > y1) y1 = py;
    }
  }
  if (n) drawMask(x0, y0, x1 + 1, y1 + 1);
  const ms = performance.now() - t0;
  $("#fill-info").textContent = n ? `filled ${n.toLocaleString()} px as ${CLASSES[painter.cls].name} in ${ms.toFixed(0)} ms` : "no point under the cursor";
  renderCounts();
  markPainted();
}

function undo() {
  const u = painter.undo.pop();
  if (!u) return;
  painter.redo.push({ view: u.view, mask: promptOf(u.view).slice() });
  state.prompts.set(u.view, u.mask);
  drawMask(); renderCounts(); markPainted();
}
function redo() {
  const r = painter.redo.pop();
  if (!r) return;
  painter.undo.push({ view: r.view, mask: promptOf(r.view).slice() });
  state.prompts.set(r.view, r.mask);
  drawMask(); renderCounts(); markPainted();
}

function setTool(t) {
  painter.tool = t;
  document.querySelectorAll("#tools .tool").forEach((b) => b.classList.toggle("active", b.dataset.tool === t));
  painter.viewport.style.cursor = t === "pan" ? "grab" : "crosshair";
}
function setClass(c) {
  painter.cls = c;
  document.querySelectorAll("#palette button").forEach((b) => b.classList.toggle("active", Number(b.dataset.class) === c));
  if (painter.tool === "eraser" || painter.tool === "pan") setTool("brush");
}

document.querySelectorAll("#tools .tool").forEach((b) => b.addEventListener("click", () => setTool(b.dataset.tool)));
$("#brush-size").addEventListener("input", (e) => { painter.size = Number(e.target.value); $("#brush-size-value").textContent = painter.size; });
$("#opacity").addEventListener("input", (e) => { painter.maskCanvas.style.opacity = Number(e.target.value) / 100; });
$("#undo").addEventListener("click", undo);
$("#redo").addEventListener("click", redo);
$("#zoom-fit").addEventListener("click", fitView);
$("#clear-view").addEventListener("click", () => { pushUndo(); promptOf(state.view).fill(UNANNOTATED); drawMask(); renderCounts(); markPainted(); });

const pal = $("#palette");
CLASSES.forEach((c) => {
  const b = el("button", { type: "button", "data-class": c.id, title: `${c.name} (key ${c.id})`, onclick: () => setClass(c.id) },
    el("span", { class: "swatch", style: `background: rgb(${c.color.join(",")})` }), `${c.id} ${c.name}`);
  pal.append(b);
});
setClass(1);

document.addEventListener("keydown", (e) => {
  if (e.target instanceof HTMLInputElement || e.target instanceof HTMLSelectElement || $("#key-dialog").open) return;
  if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "z") { e.preventDefault(); if (e.shiftKey) redo(); else undo(); return; }
  if ((e.ctrlKey || e.metaKey) && e.key.toLowerCase() === "y") { e.preventDefault(); redo(); return; }
  if (e.ctrlKey || e.metaKey || e.altKey) return;
  if (/^[0-8]$/.test(e.key) && e.code !== "Numpad0") { setClass(Number(e.key)); return; }
  const k = e.key.toLowerCase();
  if (k === "b") setTool("brush");
  else if (k === "e") setTool("eraser");
  else if (k === "f") setTool("fill");
  else if (k === "p") setTool("pan");
  else if (k === "[") { painter.size = Math.max(1, painter.size - 1); $("#brush-size").value = painter.size; $("#brush-size-value").textContent = painter.size; }
  else if (k === "]") { painter.size = Math.min(40, painter.size + 1); $("#brush-size").value = painter.size; $("#brush-size-value").textContent = painter.size; }
  else if (e.key === "Home") fitView();
  else if (e.key === " ") { spaceDown = true; e.preventDefault(); }
});
document.addEventListener("keyup", (e) => { if (e.key === " ") spaceDown = false; });

/** Annotated pixels on a point, per class, summed over every painted view. */
function annotatedCounts() {
  const counts = new Array(CLASSES.length).fill(0);
  for (const [k, m] of state.prompts) {
    const index = state.indexMaps.get(k);
    for (let i = 0; i < m.length; i++) if (m[i] !== UNANNOTATED && (!index || index[i] >= 0)) counts[m[i]]++;
  }
  return counts;
}

function renderCounts() {
  const counts = annotatedCounts();
  const body = $("#counts-table tbody");
  body.replaceChildren();
  const missing = [], few = [];
  CLASSES.forEach((c) => {
    if (counts[c.id] === 0) missing.push(c.name);
    else if (counts[c.id] < FEW_PIXELS) few.push(c.name);
    body.append(el("tr", { class: counts[c.id] === 0 ? "missing" : "", "data-class": c.id },
      el("td", {}, el("span", { class: "swatch", style: `display:inline-block;width:0.8em;height:0.8em;border:1px solid #555;background:rgb(${c.color.join(",")})` }), " ", c.name),
      el("td", { class: "n" }, counts[c.id].toLocaleString())));
  });
  const w = $("#prompt-warnings");
  w.replaceChildren();
  if (missing.length) w.append(el("li", {}, `not painted, so the result cannot contain them: ${missing.join(", ")} (paint each where it is visible, if the scan has any)`));
  if (few.length) w.append(el("li", {}, `fewer than ${FEW_PIXELS} pixels: ${few.join(", ")}`));
}

// ---------------------------------------------------------------- jobs

/** A prompt as the RGB PNG of the label table's palette (unannotated: black). */
function promptPng(k) {
  const m = state.prompts.get(k), v = state.views[k];
  const c = new OffscreenCanvas(v.width, v.height);
  const ctx = c.getContext("2d");
  const img = ctx.createImageData(v.width, v.height);
  for (let i = 0; i < m.length; i++) {
    const col = m[i] === UNANNOTATED ? [0, 0, 0] : CLASSES[m[i]].color;
    img.data[4 * i] = col[0]; img.data[4 * i + 1] = col[1]; img.data[4 * i + 2] = col[2]; img.data[4 * i + 3] = 255;
  }
  ctx.putImageData(img, 0, 0);
  return c.convertToBlob({ type: "image/png" });
}

async function submitJob() {
  const err = $("#job-error");
  err.hidden = true;
  const views = state.promptOrder.filter((k) => countAnnotated(k) > 0);
  if (!views.length) { err.textContent = "paint the prompt first: at least one class on one view"; err.hidden = false; return; }
  const fd = new FormData();
  fd.append("scan_id", state.scan.id);
  for (const k of views) {
    fd.append("prompt", await promptPng(k), `view_${k}.png`);
    fd.append("prompt_view", String(k));
  }
  fd.append("params", JSON.stringify({ segmenter: $("#segmenter").value }));
  let job;
  try { job = await apiJson("/v1/jobs", { method: "POST", body: fd }); } catch (e) { err.textContent = `the job was refused: ${e.message}`; err.hidden = false; return; }
  const w = $("#job-warnings");
  w.replaceChildren(...(job.prompt?.warnings || []).map((t) => el("li", {}, t)));
  watchJob(job.id);
}
$("#submit-job").addEventListener("click", submitJob);
$("#cancel-job").addEventListener("click", async () => {
  if (!state.job) return;
  try { await api(`/v1/jobs/${state.job}/cancel`, { method: "POST" }); } catch (e) { $("#job-error").textContent = e.message; $("#job-error").hidden = false; }
});

function watchJob(id) {
  state.job = id;
  clearTimeout(state.jobTimer);
  const bar = $("#job-progress");
  bar.hidden = false;
  $("#cancel-job").hidden = false;
  const poll = async () => {
    let j;
    try { j = await apiJson(`/v1/jobs/${id}`); } catch (e) { $("#job-error").textContent = e.message; $("#job-error").hidden = false; return; }
    if (state.job !== id) return;
    if (j.status === "queued" || j.status === "running") {
      setProgress(bar, j.progress || 0, `${j.status}${j.stage ? ": " + j.stage : ""} ${Math.round((j.progress || 0) * 100)} %`);
      state.jobTimer = setTimeout(poll, 700);
      return;
    }
    $("#cancel-job").hidden = true;
    refreshJobs();
    if (j.status === "succeeded") { setProgress(bar, 1, "succeeded"); showResult(j); }
    else {
      setProgress(bar, j.progress || 0, j.status);
      if (j.status === "failed") { $("#job-error").textContent = `the job failed: ${j.error?.message || "unknown error"}`; $("#job-error").hidden = false; }
    }
  };
  poll();
}

async function refreshJobs() {
  if (!state.scan) return;
  let list;
  try { list = await apiJson(`/v1/jobs?scan_id=${state.scan.id}&limit=20`); } catch (_) { return; }
  const body = $("#jobs-table tbody");
  body.replaceChildren();
  for (const j of list.items) {
    body.append(el("tr", { "data-job": j.id, class: state.job === j.id ? "selected" : "" },
      el("td", { style: "cursor:pointer", onclick: () => watchJob(j.id) }, j.id.slice(0, 8)),
      el("td", {}, j.status), el("td", {}, (j.prompt_views || [j.prompt_view]).join(", ")),
      el("td", {}, new Date(j.created_at).toLocaleTimeString())));
  }
}

// ---------------------------------------------------------------- results

let viewer = null;

async function showResult(j) {
  $("#result-panel").hidden = false;
  $("#result-job").textContent = j.id.slice(0, 8);
  renderDownloads(j.id);
  const [inv] = await Promise.all([apiJson(`/v1/jobs/${j.id}/inventory`), showPreview(j.id), showMasks(j.id)]);
  renderInventory(inv);
}

function renderDownloads(id) {
  const d = $("#downloads");
  d.replaceChildren();
  for (const [label, path, name] of [["PLY", "result.ply", `${id}.ply`], ["LAS", "result.las", `${id}.las`], ["LAZ", "result.laz", `${id}.laz`],
    ["Inventory JSON", "inventory", `${id}.inventory.json`], ["IFC", "inventory.ifc", `${id}.inventory.ifc`], ["GeoJSON", "inventory.geojson", `${id}.inventory.geojson`]]) {
    d.append(el("button", { type: "button", "data-download": path, onclick: () => download(`/v1/jobs/${id}/${path}`, name) }, `Download ${label}`));
  }
}

async function download(path, name) {
  try {
    const blob = await (await api(path)).blob();
    const a = el("a", { href: URL.createObjectURL(blob), download: name });
    document.body.append(a); a.click(); a.remove();
    setTimeout(() => URL.revokeObjectURL(a.href), 10000);
  } catch (e) { setStatus(`download failed: ${e.message}`); }
}

async function showPreview(id) {
  const t0 = performance.now();
  const buf = await (await api(`/v1/jobs/${id}/preview.bin`)).arrayBuffer();
  const cloud = window.BridgesegViewer.parsePreview(buf);
  if (!viewer) {
    viewer = new window.BridgesegViewer.PointViewer($("#viewer-canvas"), CLASSES);
    viewer.onPick = (p) => {
      $("#pick-info").textContent = p ? `${CLASSES[p.label]?.name ?? "id " + p.label} at (${p.world.map((v) => v.toFixed(2)).join(", ")})` : "no point there";
    };
    window.bridgesegViewer = viewer;
  }
  viewer.setCloud(cloud);
  const present = new Set(cloud.labels);
  const toggles = $("#class-toggles");
  toggles.replaceChildren();
  for (const c of CLASSES) {
    if (!present.has(c.id)) continue;
    const box = el("input", { type: "checkbox", checked: "", "data-class": c.id });
    box.addEventListener("change", () => {
      let mask = 0;
      toggles.querySelectorAll("input").forEach((b) => { if (b.checked) mask |= 1 << Number(b.dataset.class); });
      viewer.setVisible(mask);
    });
    toggles.append(el("label", {}, box, el("span", { class: "swatch", style: `display:inline-block;width:0.8em;height:0.8em;border:1px solid #555;background:rgb(${c.color.join(",")})` }), c.name));
  }
  viewer.setVisible(0xffffffff);
  $("#viewer-info").textContent = `${cloud.n.toLocaleString()} of ${cloud.total.toLocaleString()} points shown; loaded in ${(performance.now() - t0).toFixed(0)} ms`;
}
document.querySelectorAll('input[name="colour"]').forEach((r) => r.addEventListener("change", () => viewer && viewer.setColourByRgb(r.value === "rgb" && r.checked)));
$("#point-size").addEventListener("input", (e) => viewer && viewer.setPointSize(Number(e.target.value)));

function renderInventory(inv) {
  const counts = {};
  for (const i of inv.instances || []) counts[i.class] = (counts[i.class] || 0) + 1;
  const body = $("#inventory-classes tbody");
  body.replaceChildren();
  for (const c of inv.classes || []) {
    if (!c.points) continue;
    const d = c.dimensions || {};
    body.append(el("tr", { "data-class": c.name }, el("td", {}, c.name), el("td", {}, c.points.toLocaleString()), el("td", {}, counts[c.name] || 0),
      el("td", {}, (d.length ?? 0).toFixed(2)), el("td", {}, (d.width ?? 0).toFixed(2)), el("td", {}, (d.height ?? 0).toFixed(2))));
  }
  const ib = $("#inventory-instances tbody");
  ib.replaceChildren();
  for (const i of inv.instances || []) {
    const d = i.dimensions || {};
    ib.append(el("tr", {}, el("td", {}, i.id), el("td", {}, i.class), el("td", {}, i.points.toLocaleString()),
      el("td", {}, (d.length ?? 0).toFixed(2)), el("td", {}, (d.width ?? 0).toFixed(2)), el("td", {}, (d.height ?? 0).toFixed(2)), el("td", {}, (i.on || []).join(", "))));
  }
}

async function showMasks(id) {
  const g = $("#masks-gallery");
  g.replaceChildren();
  const shown = $("#mask-toggle").checked;
  await Promise.all(state.views.map(async (v, k) => {
    const base = el("canvas", { width: v.width, height: v.height });
    const over = el("canvas", { width: v.width, height: v.height, class: "overlay" });
    over.style.width = "200px";
    over.hidden = !shown;
    const fig = el("figure", { "data-view": k }, base, over,
      el("figcaption", {}, `view ${k} `, el("button", { type: "button", "data-correct": k, onclick: () => correctView(k, id) }, "Correct")));
    fig.style.order = k;
    g.append(fig);
    base.getContext("2d").drawImage(await viewImage(k), 0, 0);
    const ids = await maskIds(id, k);
    const ctx = over.getContext("2d"), img = ctx.createImageData(v.width, v.height);
    for (let i = 0; i < ids.length; i++) {
      const col = CLASSES[ids[i]]?.color;
      if (!col) continue;
      img.data[4 * i] = col[0]; img.data[4 * i + 1] = col[1]; img.data[4 * i + 2] = col[2]; img.data[4 * i + 3] = 255;
    }
    ctx.putImageData(img, 0, 0);
  }));
}
$("#mask-toggle").addEventListener("change", (e) => document.querySelectorAll("#masks-gallery .overlay").forEach((o) => { o.hidden = !e.target.checked; }));

/** A job's predicted mask of view k as class ids (a grayscale PNG of ids). */
async function maskIds(id, k) {
  const bmp = await createImageBitmap(await (await api(`/v1/jobs/${id}/views/${k}/mask.png`)).blob(), { colorSpaceConversion: "none", premultiplyAlpha: "none" });
  const c = new OffscreenCanvas(bmp.width, bmp.height), ctx = c.getContext("2d");
  ctx.drawImage(bmp, 0, 0);
  const d = ctx.getImageData(0, 0, bmp.width, bmp.height).data;
  const out = new Uint8Array(bmp.width * bmp.height);
  for (let i = 0; i < out.length; i++) out[i] = d[4 * i];
  return out;
}

/** Take job `id`'s predicted mask of view k into the painter as that view's prompt. */
async function correctView(k, id) {
  const ids = await maskIds(id, k);
  const index = await indexMap(k);
  // Only pixels with a point are annotated (the mask has labels elsewhere too).
  const m = promptOf(k);
  for (let i = 0; i < ids.length; i++) m[i] = index[i] >= 0 && ids[i] < CLASSES.length ? ids[i] : UNANNOTATED;
  await openView(k);
  markPainted();
  $("#painter-panel").scrollIntoView({ behavior: "smooth" });
}

refreshScans();
