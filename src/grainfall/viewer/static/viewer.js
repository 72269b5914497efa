// grainfall viewer: receives grids over a WebSocket and draws them with WebGL2 by casting a
// ray per pixel through a 3D texture of the cells (the same camera and shading ideas as
// grainfall/render.py). Plain WebGL2, no libraries.
"use strict";

const state = {
  info: null, dims: [0, 0, 0], cells: null, step: 0, frameIndex: 0,
  camera: { azimuth: 35, elevation: 28, distance: null, target: null },
  tool: "orbit", material: 4, brush: 2, paused: false,
  counts: {}, framesReceived: 0, framesDrawn: 0, connected: false, lastPainted: null,
  closed: null, stats: null, frameHistory: [],
};
window.grainfall = state; // read by the browser tests and handy in the console

const canvas = document.getElementById("view");
const gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false });
const $ = (id) => document.getElementById(id);
let socket = null;
let dirty = true;
let scale = 1.0; // render resolution relative to the canvas' CSS size, adapted to keep 60 fps

// ---------------------------------------------------------------- WebGL2 ray caster

const VERTEX = `#version 300 es
void main() {
  vec2 p = vec2(float((gl_VertexID << 1) & 2), float(gl_VertexID & 2));
  gl_Position = vec4(p * 2.0 - 1.0, 0.0, 1.0);
}`;

const FRAGMENT = `#version 300 es
precision highp float;
precision highp int;
precision highp usampler3D;
uniform usampler3D u_cells;
uniform ivec3 u_dims;
uniform vec4 u_palette[8];
uniform vec3 u_eye, u_forward, u_right, u_up, u_light;
uniform float u_tan_half;
uniform vec2 u_resolution;
out vec4 out_color;

vec3 sky(vec3 d) { return mix(vec3(0.95, 0.96, 0.97), vec3(0.70, 0.80, 0.92), 0.5 * (d.z + 1.0)); }

void main() {
  vec2 ndc = (2.0 * gl_FragCoord.xy / u_resolution - 1.0);
  float aspect = u_resolution.x / u_resolution.y;
  vec3 d = normalize(u_forward + u_right * ndc.x * u_tan_half * aspect + u_up * ndc.y * u_tan_half);
  vec3 dims = vec3(u_dims);
  vec3 inv = 1.0 / d;
  vec3 t0 = (vec3(0.0) - u_eye) * inv, t1 = (dims - u_eye) * inv;
  vec3 tmin = min(t0, t1), tmax = max(t0, t1);
  float t_in = max(max(tmin.x, tmin.y), max(tmin.z, 0.0));
  float t_out = min(min(tmax.x, tmax.y), tmax.z);
  vec3 colour = vec3(0.0);
  float trans = 1.0;
  vec3 normal = vec3(0.0);
  bool hit = false;
  vec3 base = vec3(0.0);
  float t_hit = 0.0;
  if (t_in < t_out) {
    vec3 p = u_eye + d * (t_in + 1e-4);
    ivec3 c = clamp(ivec3(floor(p)), ivec3(0), u_dims - 1);
    ivec3 stp = ivec3(sign(d));
    vec3 delta = abs(inv);
    vec3 tm = (vec3(c) + step(0.0, d) - u_eye) * inv;
    // the face the ray entered the box through
    if (tmin.x >= tmin.y && tmin.x >= tmin.z) normal = vec3(-sign(d.x), 0.0, 0.0);
    else if (tmin.y >= tmin.z) normal = vec3(0.0, -sign(d.y), 0.0);
    else normal = vec3(0.0, 0.0, -sign(d.z));
    uint previous = 0u;
    float t = t_in;
    int limit = u_dims.x + u_dims.y + u_dims.z + 3;
    for (int i = 0; i < 8192; i++) {
      if (i >= limit) break;
      uint m = texelFetch(u_cells, c, 0).r & 7u;
      vec4 pc = u_palette[m];
      if (pc.a >= 0.999) { hit = true; base = pc.rgb; t_hit = t; break; }
      if (pc.a > 0.0) {
        float w = pc.a * (m != previous ? 0.55 : 0.07);
        colour += trans * w * pc.rgb;
        trans *= 1.0 - w;
        if (trans < 0.02) break;
      }
      previous = m;
      if (tm.x <= tm.y && tm.x <= tm.z) { t = tm.x; tm.x += delta.x; c.x += stp.x; normal = vec3(-float(stp.x), 0.0, 0.0); }
      else if (tm.y <= tm.z) { t = tm.y; tm.y += delta.y; c.y += stp.y; normal = vec3(0.0, -float(stp.y), 0.0); }
      else { t = tm.z; tm.z += delta.z; c.z += stp.z; normal = vec3(0.0, 0.0, -float(stp.z)); }
      if (any(lessThan(c, ivec3(0))) || any(greaterThanEqual(c, u_dims))) break;
    }
  }
  if (!hit && d.z < -1e-6 && trans > 0.02) {
    float tf = -u_eye.z / d.z;
    vec2 f = u_eye.xy + d.xy * tf;
    bool under = all(greaterThanEqual(f, vec2(0.0))) && all(lessThanEqual(f, dims.xy));
    base = vec3(under ? 0.72 : 0.86);
    normal = vec3(0.0, 0.0, 1.0);
    hit = true;
  }
  if (hit) {
    float lambert = max(0.0, dot(normal, u_light));
    float shade = 0.38 + 0.62 * lambert + 0.06 * normal.z;
    colour += trans * base * shade;
  } else {
    colour += trans * sky(d);
  }
  out_color = vec4(colour, 1.0);
}`;

function compile(type, source) {
  const shader = gl.createShader(type);
  gl.shaderSource(shader, source);
  gl.compileShader(shader);
  if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
  return shader;
}

let program = null;
let texture = null;
const uniforms = {};
function setupGL() {
  program = gl.createProgram();
  gl.attachShader(program, compile(gl.VERTEX_SHADER, VERTEX));
  gl.attachShader(program, compile(gl.FRAGMENT_SHADER, FRAGMENT));
  gl.linkProgram(program);
  if (!gl.getProgramParameter(program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(program));
  for (const name of ["u_cells", "u_dims", "u_palette", "u_eye", "u_forward", "u_right", "u_up",
    "u_light", "u_tan_half", "u_resolution"]) {
    uniforms[name] = gl.getUniformLocation(program, name);
  }
  texture = gl.createTexture();
  gl.bindTexture(gl.TEXTURE_3D, texture);
  for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_3D, p, gl.NEAREST);
  gl.bindVertexArray(gl.createVertexArray());
}

function cameraFrame() {
  const [nx, ny, nz] = state.dims;
  const cam = state.camera;
  const target = cam.target || [nx / 2, ny / 2, nz / 2];
  const az = cam.azimuth * Math.PI / 180, el = cam.elevation * Math.PI / 180;
  const back = [-Math.sin(az) * Math.cos(el), -Math.cos(az) * Math.cos(el), Math.sin(el)];
  if (cam.distance === null) {
    const radius = 0.5 * Math.hypot(nx, ny, nz);
    let half = 20 * Math.PI / 180;
    half = Math.min(half, Math.atan(Math.tan(half) * canvas.clientWidth / Math.max(1, canvas.clientHeight)));
    cam.distance = 1.05 * radius / Math.sin(half);
  }
  const eye = target.map((t, i) => t + cam.distance * back[i]);
  const forward = back.map((b) => -b);
  let right = [forward[1], -forward[0], 0];
  const len = Math.hypot(...right) || 1;
  right = right.map((r) => r / len);
  const up = [right[1] * forward[2] - right[2] * forward[1], right[2] * forward[0] - right[0] * forward[2],
    right[0] * forward[1] - right[1] * forward[0]];
  return { eye, forward, right, up, tanHalf: Math.tan(20 * Math.PI / 180) };
}

function draw() {
  if (!state.cells) return;
  const start = performance.now();
  const w = Math.max(1, Math.round(canvas.clientWidth * devicePixelRatio * scale));
  const h = Math.max(1, Math.round(canvas.clientHeight * devicePixelRatio * scale));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  gl.viewport(0, 0, w, h);
  gl.useProgram(program);
  const f = cameraFrame();
  gl.uniform1i(uniforms.u_cells, 0);
  gl.uniform3i(uniforms.u_dims, ...state.dims);
  gl.uniform4fv(uniforms.u_palette, state.palette);
  gl.uniform3fv(uniforms.u_eye, f.eye);
  gl.uniform3fv(uniforms.u_forward, f.forward);
  gl.uniform3fv(uniforms.u_right, f.right);
  gl.uniform3fv(uniforms.u_up, f.up);
  gl.uniform3fv(uniforms.u_light, [0.55 / 1.0403, -0.35 / 1.0403, 0.76 / 1.0403]);
  gl.uniform1f(uniforms.u_tan_half, f.tanHalf);
  gl.uniform2f(uniforms.u_resolution, w, h);
  gl.drawArrays(gl.TRIANGLES, 0, 3);
  state.framesDrawn += 1;
  // keep drawing cheap enough for smooth interaction: adapt the resolution
  gl.finish();
  const ms = performance.now() - start;
  if (ms > 24 && scale > 0.2) scale = Math.max(0.2, scale * 0.8);
  else if (ms < 8 && scale < 1.0) scale = Math.min(1.0, scale * 1.1);
  $("fig-draw").textContent = `${ms.toFixed(1)} ms at ${Math.round(scale * 100)} %`;
}

function loop() {
  if (dirty) { dirty = false; draw(); }
  requestAnimationFrame(loop);
}

// ---------------------------------------------------------------- picking (the same DDA on the CPU)

function pick(clientX, clientY) {
  const rect = canvas.getBoundingClientRect();
  const x = (clientX - rect.left) / rect.width, y = (clientY - rect.top) / rect.height;
  const f = cameraFrame();
  const aspect = rect.width / rect.height;
  const u = (2 * x - 1) * f.tanHalf * aspect, v = (1 - 2 * y) * f.tanHalf;
  let d = f.forward.map((fw, i) => fw + f.right[i] * u + f.up[i] * v);
  const len = Math.hypot(...d);
  d = d.map((c) => c / len);
  const [nx, ny, nz] = state.dims;
  const dims = [nx, ny, nz];
  let tIn = 0, tOut = Infinity, axisIn = -1;
  for (let a = 0; a < 3; a++) {
    if (Math.abs(d[a]) < 1e-12) { if (f.eye[a] < 0 || f.eye[a] > dims[a]) return null; continue; }
    let ta = (0 - f.eye[a]) / d[a], tb = (dims[a] - f.eye[a]) / d[a];
    if (ta > tb) [ta, tb] = [tb, ta];
    if (ta > tIn) { tIn = ta; axisIn = a; }
    tOut = Math.min(tOut, tb);
  }
  if (tIn < tOut) {
    const p = f.eye.map((e, i) => e + d[i] * (tIn + 1e-4));
    const c = p.map((q, i) => Math.min(dims[i] - 1, Math.max(0, Math.floor(q))));
    const stp = d.map((q) => (q > 0 ? 1 : -1));
    const tm = c.map((ci, i) => (Math.abs(d[i]) < 1e-12 ? Infinity : (ci + (d[i] > 0 ? 1 : 0) - f.eye[i]) / d[i]));
    const delta = d.map((q) => (Math.abs(q) < 1e-12 ? Infinity : Math.abs(1 / q)));
    let normal = [0, 0, 0];
    if (axisIn >= 0) normal[axisIn] = -stp[axisIn];
    for (let i = 0; i < nx + ny + nz + 3; i++) {
      const m = state.cells[(c[2] * ny + c[1]) * nx + c[0]] & 7;
      if (m !== 0) return { cell: c, normal };
      let a = 0;
      if (tm[1] < tm[a]) a = 1;
      if (tm[2] < tm[a]) a = 2;
      tm[a] += delta[a];
      c[a] += stp[a];
      normal = [0, 0, 0];
      normal[a] = -stp[a];
      if (c[a] < 0 || c[a] >= dims[a]) break;
    }
  }
  if (d[2] < 0) { // the floor of the box
    const t = -f.eye[2] / d[2];
    const fx = Math.floor(f.eye[0] + d[0] * t), fy = Math.floor(f.eye[1] + d[1] * t);
    if (fx >= 0 && fx < nx && fy >= 0 && fy < ny) return { cell: [fx, fy, -1], normal: [0, 0, 1] };
  }
  return null;
}

let lastPaint = { key: "", time: 0 };
function paintAt(event) {
  const hit = pick(event.clientX, event.clientY);
  if (!hit) return;
  const erase = state.tool === "erase";
  const centre = hit.cell.map((c, i) => (erase ? c : c + hit.normal[i]));
  const [nx, ny, nz] = state.dims;
  if (centre[2] < 0 || centre.some((c, i) => c < 0 || c >= [nx, ny, nz][i])) return;
  const key = centre.join(",");
  const now = performance.now();
  if (key === lastPaint.key && now - lastPaint.time < 200) return;
  if (now - lastPaint.time < 30) return; // stay well under the server's message rate
  lastPaint = { key, time: now };
  send({ type: "paint", x: centre[0], y: centre[1], z: centre[2], radius: state.brush,
    tool: state.tool, material: state.material });
}

// ---------------------------------------------------------------- the connection

function send(message) {
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify(message));
}

// Frames are single zstd frames of raw and RLE blocks only (grainfall/io/zstd.py): the
// header is magic 28 B5 2F FD, descriptor 0xE0, an 8-byte content size; then 3-byte block
// headers (last | type << 1 | size << 3) followed by size bytes (raw) or one byte (RLE).
function decodeFrame(bytes) {
  if (bytes[0] !== 0x28 || bytes[1] !== 0xb5 || bytes[2] !== 0x2f || bytes[3] !== 0xfd || bytes[4] !== 0xe0) {
    throw new Error("not a grainfall zstd frame");
  }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const size = Number(view.getBigUint64(5, true));
  const out = new Uint8Array(size);
  let pos = 13, at = 0, last = 0;
  while (!last) {
    const h = bytes[pos] | (bytes[pos + 1] << 8) | (bytes[pos + 2] << 16);
    pos += 3;
    last = h & 1;
    const type = (h >> 1) & 3, n = h >>> 3;
    if (type === 0) { out.set(bytes.subarray(pos, pos + n), at); pos += n; }
    else if (type === 1) { out.fill(bytes[pos], at, at + n); pos += 1; }
    else throw new Error(`unsupported zstd block type ${type}`);
    at += n;
  }
  if (at !== size) throw new Error("frame size mismatch");
  return out;
}

function onFrame(buffer) {
  const header = new DataView(buffer, 0, 32);
  const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
  if (magic !== "GF01") return;
  const step = Number(header.getBigUint64(8, true));
  const nx = header.getUint32(16, true), ny = header.getUint32(20, true), nz = header.getUint32(24, true);
  const frame = header.getUint32(28, true);
  const cells = decodeFrame(new Uint8Array(buffer, 32));
  if (cells.length !== nx * ny * nz) return;
  state.cells = cells;
  state.dims = [nx, ny, nz];
  state.step = step;
  state.frameIndex = frame;
  state.framesReceived += 1;
  if (state.frameHistory.at(-1) !== frame) state.frameHistory.push(frame);
  gl.bindTexture(gl.TEXTURE_3D, texture);
  gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
  gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8UI, nx, ny, nz, 0, gl.RED_INTEGER, gl.UNSIGNED_BYTE, cells);
  dirty = true;
  if (state.info && state.info.mode === "playback") {
    $("frame").value = frame;
    $("frame-label").textContent = `frame ${frame} (step ${step})`;
    if (playing) setTimeout(nextFrame, 1000 / 12);
  }
}

function onInfo(info) {
  state.info = info;
  state.dims = info.grid;
  state.palette = new Float32Array(32);
  const palette = $("palette");
  palette.textContent = "";
  for (const m of info.materials) {
    const [r, g, b, a] = m.color;
    state.palette.set([r / 255, g / 255, b / 255, m.id === 0 ? 0 : a / 255], 4 * m.id);
    if (m.id === 0) continue;
    const swatch = document.createElement("button");
    swatch.className = "swatch" + (m.id === state.material ? " active" : "");
    swatch.style.background = `rgb(${r},${g},${b})`;
    swatch.title = `${m.id}: ${m.name}`;
    swatch.dataset.material = m.id;
    swatch.addEventListener("click", () => selectMaterial(m.id));
    palette.appendChild(swatch);
  }
  $("fig-grid").textContent = info.grid.join("×");
  $("fig-backend").textContent = info.backend || "";
  const playback = info.mode === "playback";
  $("timeline").hidden = !playback;
  $("tools").hidden = playback;
  $("step").disabled = $("reset").disabled = playback;
  if (playback) { $("frame").max = info.frames - 1; state.paused = true; $("play").textContent = "Play"; }
}

function onStats(stats) {
  state.stats = stats;
  state.counts = stats.counts;
  if (!state.info || state.info.mode === "live") state.paused = stats.paused;
  $("fig-step").textContent = stats.step;
  $("fig-rate").textContent = stats.steps_per_second.toFixed(0);
  $("fig-updates").textContent = stats.cell_updates_per_second.toExponential(2);
  // the share of the grid the next step reads (settled regions sleep); none in playback
  $("fig-awake").textContent = stats.awake === null ? "" : `${(100 * stats.awake).toFixed(1)}%`;
  if (state.info && state.info.mode === "live") $("play").textContent = stats.paused ? "Play" : "Pause";
  const table = $("counts");
  table.textContent = "";
  for (const [name, n] of Object.entries(stats.counts)) {
    const row = table.insertRow();
    row.insertCell().outerHTML = `<th>${name}</th>`;
    row.insertCell().textContent = n.toLocaleString("en");
  }
}

function connect() {
  socket = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  socket.binaryType = "arraybuffer";
  socket.onopen = () => { state.connected = true; $("status").textContent = "connected"; };
  socket.onclose = (e) => {
    state.connected = false;
    state.closed = { code: e.code, reason: e.reason };
    $("status").textContent = `disconnected${e.reason ? ": " + e.reason : ""} — reload to reconnect`;
  };
  socket.onmessage = (e) => {
    if (typeof e.data !== "string") { onFrame(e.data); return; }
    const message = JSON.parse(e.data);
    if (message.type === "info") onInfo(message);
    else if (message.type === "stats") onStats(message);
    else if (message.type === "painted") {
      state.lastPainted = message;
      $("painted").textContent = `last stroke: ${message.changed} cells (${message.tool})`;
    }
  };
}

// ---------------------------------------------------------------- controls

let playing = false;
function nextFrame() {
  if (!playing) return;
  const next = state.frameIndex + 1;
  if (next >= state.info.frames) { playing = false; $("play").textContent = "Play"; return; }
  send({ type: "seek", frame: next });
}

function togglePlay() {
  if (state.info && state.info.mode === "playback") {
    playing = !playing;
    if (playing && state.frameIndex >= state.info.frames - 1) send({ type: "seek", frame: 0 });
    else if (playing) nextFrame();
    $("play").textContent = playing ? "Pause" : "Play";
    return;
  }
  state.paused = !state.paused;
  send({ type: state.paused ? "pause" : "play" });
  $("play").textContent = state.paused ? "Play" : "Pause";
}

function selectTool(tool) {
  state.tool = tool;
  for (const b of document.querySelectorAll("[data-tool]")) b.classList.toggle("active", b.dataset.tool === tool);
  canvas.classList.toggle("painting", tool !== "orbit");
}

function selectMaterial(id) {
  if (!state.info || id <= 0 || id >= state.info.materials.length) return;
  state.material = id;
  for (const b of document.querySelectorAll(".swatch")) b.classList.toggle("active", Number(b.dataset.material) === id);
  if (state.tool === "orbit" || state.tool === "erase") selectTool("pour");
}

function setBrush(size) {
  state.brush = Math.max(0, Math.min(Number($("brush").max), size));
  $("brush").value = state.brush;
  $("brush-label").textContent = state.brush;
}

function screenshot() {
  draw();
  const link = document.createElement("a");
  link.download = `grainfall-step-${state.step}.png`;
  link.href = canvas.toDataURL("image/png");
  link.click();
}

$("play").addEventListener("click", togglePlay);
$("step").addEventListener("click", () => send({ type: "step", n: 1 }));
$("reset").addEventListener("click", () => send({ type: "reset" }));
$("shot").addEventListener("click", screenshot);
$("speed").addEventListener("change", (e) => send({ type: "speed",
  steps_per_second: e.target.value ? Number(e.target.value) : null }));
$("frame").addEventListener("input", (e) => send({ type: "seek", frame: Number(e.target.value) }));
$("brush").addEventListener("input", (e) => setBrush(Number(e.target.value)));
for (const b of document.querySelectorAll("[data-tool]")) b.addEventListener("click", () => selectTool(b.dataset.tool));

let drag = null;
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("pointerdown", (e) => {
  canvas.focus();
  canvas.setPointerCapture(e.pointerId);
  const painting = state.tool !== "orbit" && e.button === 0 && !e.shiftKey && state.info && state.info.mode === "live";
  drag = { x: e.clientX, y: e.clientY, mode: e.shiftKey ? "pan" : painting ? "paint" : "orbit" };
  if (painting) paintAt(e);
});
canvas.addEventListener("pointermove", (e) => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  const cam = state.camera;
  if (drag.mode === "paint") { paintAt(e); return; }
  if (drag.mode === "orbit") {
    cam.azimuth += dx * 0.4;
    cam.elevation = Math.max(-85, Math.min(85, cam.elevation + dy * 0.4));
  } else {
    const f = cameraFrame();
    const k = cam.distance * 0.0015;
    const [nx, ny, nz] = state.dims;
    const t = cam.target || [nx / 2, ny / 2, nz / 2];
    cam.target = t.map((c, i) => c - f.right[i] * dx * k + f.up[i] * dy * k);
  }
  dirty = true;
});
canvas.addEventListener("pointerup", () => { drag = null; });
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  state.camera.distance *= Math.exp(e.deltaY * 0.001);
  dirty = true;
}, { passive: false });

document.addEventListener("keydown", (e) => {
  if (e.target.tagName === "INPUT" || e.target.tagName === "SELECT") return;
  const k = e.key;
  if (k === " ") { e.preventDefault(); togglePlay(); }
  else if (k === "n" || k === "N") send({ type: "step", n: 1 });
  else if (k === "r" || k === "R") send({ type: "reset" });
  else if (k === "c" || k === "C") screenshot();
  else if (k === "o" || k === "O") selectTool("orbit");
  else if (k === "p" || k === "P") selectTool("pour");
  else if (k === "e" || k === "E") selectTool("erase");
  else if (k === "w" || k === "W") selectTool("solid");
  else if (k === "[") setBrush(state.brush - 1);
  else if (k === "]") setBrush(state.brush + 1);
  else if (k >= "1" && k <= "8") selectMaterial(Number(k));
  else if ((k === "ArrowRight" || k === "ArrowLeft") && state.info && state.info.mode === "playback") {
    const frame = Math.max(0, Math.min(state.info.frames - 1, state.frameIndex + (k === "ArrowRight" ? 1 : -1)));
    send({ type: "seek", frame });
  }
});

window.addEventListener("resize", () => { dirty = true; });
let framesAtLastSecond = 0;
setInterval(() => {
  state.framesPerSecond = state.framesReceived - framesAtLastSecond;
  framesAtLastSecond = state.framesReceived;
  $("fig-fps").textContent = state.framesPerSecond;
}, 1000);

if (!gl) {
  $("status").textContent = "this browser has no WebGL2";
} else {
  setupGL();
  setBrush(2);
  connect();
  requestAnimationFrame(loop);
}
