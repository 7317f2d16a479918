// The 3D viewer of a labelled result: a hand-written WebGL2 point renderer (smaller than
// three.js for what it does). It draws the decimated preview of GET /v1/jobs/{id}/preview.bin
// (layout in src/preview.rs and the OpenAPI document): orbit, pan, zoom, colour by class or by
// RGB, per-class visibility, point size, and picking a point.
//
// Level of detail: the preview's points are in a pseudo-random order, so any prefix is a
// uniform sample of the bridge. While the user orbits, pans or zooms, a prefix is drawn whose
// size follows the measured frame time (aiming at FRAME_MS); 250 ms after the last input the
// whole preview is drawn once. A fast GPU draws everything all the time; software GL stays
// responsive.
"use strict";

/** Parse a preview.bin ArrayBuffer. */
function parsePreview(buf) {
  const dv = new DataView(buf);
  const magic = String.fromCharCode(dv.getUint8(0), dv.getUint8(1), dv.getUint8(2), dv.getUint8(3));
  if (magic !== "BSPV") throw new Error("not a bridgeseg preview");
  const version = dv.getUint32(4, true);
  if (version !== 1) throw new Error("preview version " + version + " is not supported by this page");
  const n = dv.getUint32(8, true), total = dv.getUint32(12, true), flags = dv.getUint32(16, true);
  const centre = [dv.getFloat64(24, true), dv.getFloat64(32, true), dv.getFloat64(40, true)];
  const header = 48;
  const positions = new Float32Array(buf, header, 3 * n);
  const labels = new Uint8Array(buf, header + 12 * n, n);
  const rgb = flags & 1 ? new Uint8Array(buf, header + 13 * n, 3 * n) : null;
  return { n, total, centre, positions, labels, rgb };
}

/** Frame time the interactive prefix aims at (30 frames per second). */
const FRAME_MS = 33;
/** Input-free time after which the whole preview is drawn. */
const REST_MS = 250;

const VERTEX = `#version 300 es
precision highp float;
layout(location = 0) in vec3 position;
layout(location = 1) in uint label;
layout(location = 2) in vec3 rgb;
uniform mat4 mvp;
uniform float pointSize;
uniform int colourByRgb;
uniform uint visible;
uniform vec3 palette[9];
out vec3 colour;
void main() {
  if (((visible >> min(label, 31u)) & 1u) == 0u) { gl_Position = vec4(2.0, 2.0, 2.0, 1.0); gl_PointSize = 0.0; return; }
  gl_Position = mvp * vec4(position, 1.0);
  gl_PointSize = pointSize;
  colour = colourByRgb == 1 ? rgb : palette[min(label, 8u)];
}`;

const FRAGMENT = `#version 300 es
precision mediump float;
in vec3 colour;
out vec4 outColour;
void main() { outColour = vec4(colour, 1.0); }`;

function compile(gl, type, src) {
  const s = gl.createShader(type);
  gl.shaderSource(s, src);
  gl.compileShader(s);
  if (!gl.getShaderParameter(s, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(s));
  return s;
}

// Column-major 4x4 matrices.
function perspective(fovy, aspect, near, far) {
  const f = 1 / Math.tan(fovy / 2), nf = 1 / (near - far);
  return [f / aspect, 0, 0, 0, 0, f, 0, 0, 0, 0, (far + near) * nf, -1, 0, 0, 2 * far * near * nf, 0];
}
function lookAt(eye, target, up) {
  const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
  const norm = (a) => { const l = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / l, a[1] / l, a[2] / l]; };
  const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
  const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
  const z = norm(sub(eye, target)), x = norm(cross(up, z)), y = cross(z, x);
  return [x[0], y[0], z[0], 0, x[1], y[1], z[1], 0, x[2], y[2], z[2], 0, -dot(x, eye), -dot(y, eye), -dot(z, eye), 1];
}
function multiply(a, b) {
  const o = new Array(16).fill(0);
  for (let c = 0; c < 4; c++) for (let r = 0; r < 4; r++) for (let k = 0; k < 4; k++) o[c * 4 + r] += a[k * 4 + r] * b[c * 4 + k];
  return o;
}

class PointViewer {
  /** @param {HTMLCanvasElement} canvas @param {{id:number,name:string,color:number[]}[]} classes */
  constructor(canvas, classes) {
    this.canvas = canvas;
    this.classes = classes;
    const gl = canvas.getContext("webgl2", { antialias: false, preserveDrawingBuffer: true });
    if (!gl) throw new Error("this browser has no WebGL2");
    this.gl = gl;
    const prog = gl.createProgram();
    gl.attachShader(prog, compile(gl, gl.VERTEX_SHADER, VERTEX));
    gl.attachShader(prog, compile(gl, gl.FRAGMENT_SHADER, FRAGMENT));
    gl.linkProgram(prog);
    if (!gl.getProgramParameter(prog, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(prog));
    this.prog = prog;
    this.u = {};
    for (const name of ["mvp", "pointSize", "colourByRgb", "visible", "palette"]) this.u[name] = gl.getUniformLocation(prog, name);
    this.vao = gl.createVertexArray();
    this.visible = 0xffffffff;
    this.colourByRgb = false;
    this.pointSize = 2;
    this.cloud = null;
    this.yaw = -0.8; this.pitch = 0.45; this.distance = 100; this.target = [0, 0, 0];
    this.pending = false;
    this.onPick = null;
    this.budget = 300000; // points drawn while interacting; adapted to the frame time
    this.lastFrameMs = 0;
    this.restTimer = null;
    this.installControls();
  }

  /** Show a parsed preview. */
  setCloud(cloud) {
    const gl = this.gl;
    this.cloud = cloud;
    gl.bindVertexArray(this.vao);
    const buffer = (data, loc, size, type, integer, normalized) => {
      const b = gl.createBuffer();
      gl.bindBuffer(gl.ARRAY_BUFFER, b);
      gl.bufferData(gl.ARRAY_BUFFER, data, gl.STATIC_DRAW);
      gl.enableVertexAttribArray(loc);
      if (integer) gl.vertexAttribIPointer(loc, size, type, 0, 0);
      else gl.vertexAttribPointer(loc, size, type, normalized, 0, 0);
    };
    buffer(cloud.positions, 0, 3, gl.FLOAT, false, false);
    buffer(cloud.labels, 1, 1, gl.UNSIGNED_BYTE, true, false);
    if (cloud.rgb) buffer(cloud.rgb, 2, 3, gl.UNSIGNED_BYTE, false, true);
    else { gl.disableVertexAttribArray(2); gl.vertexAttrib3f(2, 0.7, 0.7, 0.7); }
    // Frame the cloud: the radius of its bounding box.
    let lo = [Infinity, Infinity, Infinity], hi = [-Infinity, -Infinity, -Infinity];
    const p = cloud.positions;
    for (let i = 0; i < p.length; i += 3) for (let k = 0; k < 3; k++) { const v = p[i + k]; if (v < lo[k]) lo[k] = v; if (v > hi[k]) hi[k] = v; }
    this.target = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
    this.radius = Math.max(1, Math.hypot(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]) / 2);
    this.distance = this.radius * 1.6;
    this.render();
  }

  setVisible(mask) { this.visible = mask >>> 0; this.render(); }
  setColourByRgb(on) { this.colourByRgb = on; this.render(); }
  setPointSize(px) { this.pointSize = px; this.render(); }

  eye() {
    const cp = Math.cos(this.pitch);
    return [this.target[0] + this.distance * cp * Math.cos(this.yaw), this.target[1] + this.distance * cp * Math.sin(this.yaw), this.target[2] + this.distance * Math.sin(this.pitch)];
  }

  matrix() {
    const c = this.canvas;
    const aspect = c.width / c.height;
    const near = Math.max(0.01, this.distance - this.radius * 2) * 0.5 + this.distance * 0.001;
    const far = this.distance + this.radius * 2;
    return multiply(perspective(0.8, aspect, near, far), lookAt(this.eye(), this.target, [0, 0, 1]));
  }

  /** Draw now (renders are otherwise coalesced into the next animation frame): `count`
   * points of the preview's prefix, all of them by default. */
  draw(count) {
    const gl = this.gl, c = this.canvas;
    const dpr = window.devicePixelRatio || 1;
    const w = Math.round(c.clientWidth * dpr) || c.width, h = Math.round(c.clientHeight * dpr) || c.height;
    if (c.width !== w || c.height !== h) { c.width = w; c.height = h; }
    gl.viewport(0, 0, c.width, c.height);
    gl.clearColor(0.063, 0.078, 0.094, 1);
    gl.clear(gl.COLOR_BUFFER_BIT | gl.DEPTH_BUFFER_BIT);
    if (!this.cloud) return;
    gl.enable(gl.DEPTH_TEST);
    gl.useProgram(this.prog);
    gl.uniformMatrix4fv(this.u.mvp, false, new Float32Array(this.matrix()));
    gl.uniform1f(this.u.pointSize, this.pointSize * dpr);
    gl.uniform1i(this.u.colourByRgb, this.colourByRgb && this.cloud.rgb ? 1 : 0);
    gl.uniform1ui(this.u.visible, this.visible);
    const pal = new Float32Array(27);
    this.classes.forEach((cl) => { if (cl.id < 9) for (let k = 0; k < 3; k++) pal[cl.id * 3 + k] = cl.color[k] / 255; });
    gl.uniform3fv(this.u.palette, pal);
    gl.bindVertexArray(this.vao);
    gl.drawArrays(gl.POINTS, 0, Math.min(this.cloud.n, count ?? this.cloud.n));
  }

  /** One interactive frame: the adaptive prefix, timed to completion by a 1-pixel read-back
   * (the draw calls are otherwise queued and their cost never seen), then the budget follows. */
  interactiveFrame() {
    const t0 = performance.now();
    const count = Math.min(this.cloud ? this.cloud.n : 0, this.budget);
    this.draw(count);
    this.gl.readPixels(0, 0, 1, 1, this.gl.RGBA, this.gl.UNSIGNED_BYTE, new Uint8Array(4));
    const ms = performance.now() - t0;
    this.lastFrameMs = ms;
    if (count >= this.budget || ms > FRAME_MS) this.budget = Math.max(20000, Math.round(this.budget * Math.min(2, Math.max(0.5, FRAME_MS / Math.max(ms, 1)))));
    return { count, ms };
  }

  /** Redraw after an input: the interactive prefix now, everything once the view rests. */
  render() {
    if (this.pending) return;
    this.pending = true;
    requestAnimationFrame(() => {
      this.pending = false;
      this.interactiveFrame();
      clearTimeout(this.restTimer);
      this.restTimer = setTimeout(() => requestAnimationFrame(() => this.draw()), REST_MS);
    });
  }

  /** Frames per second while orbiting for `seconds` (each frame waited for), with the number
   * of points the adaptive prefix settled at (for the bench). */
  measureFps(seconds) {
    return new Promise((resolve) => {
      let frames = 0;
      const counts = [];
      const t0 = performance.now();
      const step = () => {
        this.yaw += 0.01;
        counts.push(this.interactiveFrame().count);
        frames++;
        const t = performance.now() - t0;
        if (t < seconds * 1000) requestAnimationFrame(step);
        else {
          counts.sort((a, b) => a - b);
          resolve({ fps: frames / (t / 1000), points: counts[counts.length >> 1] });
        }
      };
      requestAnimationFrame(step);
    });
  }

  /** Median milliseconds of one full redraw, over `frames` redraws each waited for (a 1-pixel
   * read-back makes the GPU finish), outside the animation-frame clock (for the bench). */
  drawTimeMs(frames) {
    const gl = this.gl, px = new Uint8Array(4), t = [];
    for (let k = 0; k < frames; k++) {
      const t0 = performance.now();
      this.yaw += 0.01;
      this.draw();
      gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, px);
      t.push(performance.now() - t0);
    }
    t.sort((a, b) => a - b);
    return t[t.length >> 1];
  }

  /** The visible point nearest to canvas pixel (x, y), within 8 px, front-most first. */
  pick(x, y) {
    if (!this.cloud) return null;
    const m = this.matrix(), p = this.cloud.positions, labels = this.cloud.labels;
    const c = this.canvas, dpr = window.devicePixelRatio || 1;
    const W = c.width, H = c.height, px = x * dpr, py = y * dpr, r2max = (8 * dpr) ** 2;
    let best = -1, bestZ = Infinity;
    for (let i = 0, n = this.cloud.n; i < n; i++) {
      if (((this.visible >>> labels[i]) & 1) === 0) continue;
      const X = p[3 * i], Y = p[3 * i + 1], Z = p[3 * i + 2];
      const w = m[3] * X + m[7] * Y + m[11] * Z + m[15];
      if (w <= 0) continue;
      const sx = ((m[0] * X + m[4] * Y + m[8] * Z + m[12]) / w * 0.5 + 0.5) * W;
      const sy = (1 - ((m[1] * X + m[5] * Y + m[9] * Z + m[13]) / w * 0.5 + 0.5)) * H;
      const d2 = (sx - px) ** 2 + (sy - py) ** 2;
      if (d2 > r2max) continue;
      const z = (m[2] * X + m[6] * Y + m[10] * Z + m[14]) / w + d2 * 1e-6;
      if (z < bestZ) { bestZ = z; best = i; }
    }
    if (best < 0) return null;
    const cen = this.cloud.centre;
    return { index: best, label: labels[best], world: [cen[0] + p[3 * best], cen[1] + p[3 * best + 1], cen[2] + p[3 * best + 2]] };
  }

  installControls() {
    const c = this.canvas;
    let drag = null;
    c.addEventListener("contextmenu", (e) => e.preventDefault());
    c.addEventListener("pointerdown", (e) => {
      c.setPointerCapture(e.pointerId);
      drag = { x: e.clientX, y: e.clientY, x0: e.clientX, y0: e.clientY, pan: e.button === 2 || e.shiftKey };
    });
    c.addEventListener("pointermove", (e) => {
      if (!drag) return;
      const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
      drag.x = e.clientX; drag.y = e.clientY;
      if (drag.pan) {
        const s = this.distance * 0.0015;
        const right = [-Math.sin(this.yaw), Math.cos(this.yaw), 0];
        const up = [-Math.sin(this.pitch) * Math.cos(this.yaw), -Math.sin(this.pitch) * Math.sin(this.yaw), Math.cos(this.pitch)];
        for (let k = 0; k < 3; k++) this.target[k] += (-dx * right[k] + dy * up[k]) * s;
      } else {
        this.yaw -= dx * 0.008;
        this.pitch = Math.max(-1.5, Math.min(1.5, this.pitch + dy * 0.008));
      }
      this.render();
    });
    c.addEventListener("pointerup", (e) => {
      const moved = drag && Math.hypot(e.clientX - drag.x0, e.clientY - drag.y0) > 3;
      drag = null;
      if (!moved && this.onPick) {
        const r = c.getBoundingClientRect();
        this.onPick(this.pick(e.clientX - r.left, e.clientY - r.top));
      }
    });
    c.addEventListener("wheel", (e) => {
      e.preventDefault();
      this.distance = Math.max(0.5, this.distance * Math.exp(e.deltaY * 0.001));
      this.render();
    }, { passive: false });
  }
}

window.BridgesegViewer = { PointViewer, parsePreview };
