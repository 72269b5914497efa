// The grainfall page: picks where the grid comes from (a source), draws it, and wires the
// controls. Sources share one interface (start, play, pause, step, reset, speed, colourBy,
// paint, seek, save, stepTo, readCells; they report through onInfo, onFrame, onStats, onPainted, onSaved,
// onStatus, onError; webgpu's also readAux, a scene with momentum's aux bytes):
//   webgpu    the page steps a scene bundle itself (local.js), where the browser has WebGPU;
//   stream    a grainfall server steps and sends frames over a WebSocket (stream.js);
//   playback  a saved run from files (playback.js), or streamed by a server.
// `manifest.json` beside the page says whether a server or a static host serves it and which
// bundle lies beside it; `?mode=stream` asks a server to stream even where WebGPU is present,
// and `?colour=temperature` (or `speed`) colours the cells so from the start.
import { Camera } from "./camera.js";
import { wireControls } from "./controls.js";
import { requestDevice } from "./gpu.js";
import { LocalSource, loadScene } from "./local.js";
import { pick, strokeCentre } from "./pick.js";
import { FilePlayback } from "./playback.js";
import { Renderer, loadShaders } from "./render.js";
import { StreamSource } from "./stream.js";

const $ = (id) => document.getElementById(id);
const canvas = $("view");

// What the page shows, and the API the browser tests use (also handy in the console).
const state = {
  mode: null, info: null, dims: [0, 0, 0], cells: null, step: 0, frameIndex: 0,
  camera: new Camera(), tool: "orbit", material: 4, brush: 2, paused: false, playing: false,
  counts: {}, framesReceived: 0, framesDrawn: 0, connected: false, lastPainted: null,
  closed: null, stats: null, frameHistory: [], framesPerSecond: 0, error: null, fallback: null, lastSaved: null,
  pause: () => { state.paused = true; state.source.pause(); },
  play: () => { state.paused = false; state.source.play(); },
  stepTo: (t) => state.source.stepTo(t),
  readCells: () => state.source.readCells(),
  readAux: () => state.source.readAux(),
  colourBy: "material", // or one of info.colourings: "speed", "temperature"
  setColouring: (by) => {
    showColouring(by);
    state.source.colourBy(by);
  },
};
window.grainfall = state;

let renderer = null;
let dirty = true;

const handlers = {
  onInfo(info) {
    state.info = info;
    state.dims = info.grid;
    renderer.setPalette(info.colourings[state.colourBy].palette);
    showInfo(info);
    // `?colour=temperature` (or speed) colours the cells so from the start, where it can
    const asked = new URLSearchParams(location.search).get("colour");
    if (asked && asked !== state.colourBy && asked in info.colourings) state.setColouring(asked);
  },
  onFrame({ cells, dims, step, frame, runs }) {
    state.cells = cells;
    state.dims = dims;
    state.step = step;
    state.frameIndex = frame;
    state.framesReceived += 1;
    if (state.stats) state.stats.t = step; // stats.t is the step shown
    if (state.frameHistory.at(-1) !== frame) state.frameHistory.push(frame);
    renderer.setCells(cells, dims, runs);
    dirty = true;
    if (state.info && state.info.mode === "playback") {
      $("frame").value = frame;
      $("frame-label").textContent = `frame ${frame} (step ${step})`;
      if (state.playing) setTimeout(nextFrame, 1000 / 12);
    }
  },
  onStats(stats) {
    // a server shades its frames for every page: follow what another page chose
    if (stats.colour_by && stats.colour_by !== state.colourBy) showColouring(stats.colour_by);
    state.stats = { ...stats, t: state.step };
    state.counts = stats.counts;
    if (state.info && state.info.mode === "live") state.paused = stats.paused;
    showStats(stats);
  },
  onSaved(message) {
    state.lastSaved = message;
    $("saved").textContent = message.type === "saved"
      ? `saved step ${message.step} as frame ${message.frame} of ${message.path}` : `not saved: ${message.message}`;
  },
  onPainted(message) {
    state.lastPainted = message;
    $("painted").textContent = `last stroke: ${message.changed} cells (${message.tool})`;
  },
  onStatus(text) {
    state.connected = state.source.connected;
    state.closed = state.source.closed || null;
    $("status").textContent = state.fallback ? `${text}: ${state.fallback}` : text;
  },
  onError(error) {
    state.error = String(error.message || error);
    $("status").textContent = state.error;
  },
};

// Draw the cells coloured `by` (one of info.colourings) from now on.
function showColouring(by) {
  state.colourBy = by;
  $("colour-by").value = by;
  renderer.setPalette(state.info.colourings[by].palette);
  dirty = true;
}

function showInfo(info) {
  const palette = $("palette");
  palette.textContent = "";
  for (const m of info.materials) {
    if (m.id === 0) continue;
    const [r, g, b] = m.color;
    const swatch = document.createElement("button");
    swatch.className = "swatch" + (m.id === state.material ? " active" : "");
    swatch.style.background = `rgb(${r},${g},${b})`;
    swatch.title = `${m.id}: ${m.name}`;
    swatch.dataset.material = m.id;
    swatch.addEventListener("click", () => controls.selectMaterial(m.id));
    palette.appendChild(swatch);
  }
  const colourings = Object.keys(info.colourings);
  $("colour-by").textContent = "";
  for (const by of colourings) {
    const option = document.createElement("option");
    option.value = option.textContent = by;
    $("colour-by").appendChild(option);
  }
  $("colour-by").value = state.colourBy;
  $("colouring").hidden = colourings.length < 2;
  $("fig-grid").textContent = info.grid.join("×");
  $("fig-backend").textContent = info.backend || "";
  $("fig-mode").textContent = state.mode;
  const playback = info.mode === "playback";
  $("timeline").hidden = !playback;
  $("tools").hidden = playback;
  $("step").disabled = $("reset").disabled = playback;
  if (playback) { $("frame").max = info.frames - 1; state.paused = true; $("play").textContent = "Play"; }
}

function showStats(stats) {
  $("fig-step").textContent = stats.step;
  $("fig-rate").textContent = stats.steps_per_second.toFixed(0);
  $("fig-updates").textContent = stats.cell_updates_per_second.toExponential(2);
  // the share of the grid the next step reads (settled regions sleep); none elsewhere
  $("fig-awake").textContent = stats.awake === null || stats.awake === undefined ? "" : `${(100 * stats.awake).toFixed(1)}%`;
  if (state.info && state.info.mode === "live") $("play").textContent = stats.paused ? "Play" : "Pause";
  const table = $("counts");
  table.textContent = "";
  for (const [name, n] of Object.entries(stats.counts)) {
    const row = table.insertRow();
    row.insertCell().outerHTML = `<th>${name}</th>`;
    row.insertCell().textContent = n.toLocaleString("en");
  }
}

function draw() {
  if (!state.cells) return;
  renderer.draw(state.camera.frame(state.dims, canvas));
  state.framesDrawn += 1;
  $("fig-draw").textContent = `${renderer.lastMs.toFixed(1)} ms at ${Math.round(renderer.scale * 100)} %`;
}

// Draw when something changed, leaving the page at least half its time where drawing is
// slow (a software renderer: the frames keep arriving and the stepping keeps its share).
let lastDraw = -Infinity;
function loop(now) {
  if (dirty && now - lastDraw >= 2 * renderer.lastMs) {
    dirty = false;
    lastDraw = now;
    draw();
  }
  requestAnimationFrame(loop);
}

function nextFrame() {
  if (!state.playing) return;
  const next = state.frameIndex + 1;
  if (next >= state.info.frames) { state.playing = false; $("play").textContent = "Play"; return; }
  state.source.seek(next);
}

// The stroke under the pointer, or null: pour and solid land on the face hit, erase takes
// the cell hit.
function strokeAt(event) {
  if (!state.cells) return null;
  const hit = pick(state.camera.frame(state.dims, canvas), canvas.getBoundingClientRect(), state.cells,
    state.dims, event.clientX, event.clientY);
  const centre = strokeCentre(hit, state.tool, state.dims);
  if (!centre) return null;
  return { x: centre[0], y: centre[1], z: centre[2], radius: state.brush, tool: state.tool, material: state.material };
}

let controls = null;

async function chooseSource(manifest) {
  const wanted = new URLSearchParams(location.search).get("mode");
  if (manifest.bundle === "run") return new FilePlayback(handlers);
  if (manifest.bundle === "scene" && wanted !== "stream") {
    const gpu = await requestDevice();
    let why = "this browser has no WebGPU";
    if (gpu) {
      try {
        return new LocalSource(handlers, gpu, await loadScene());
      } catch (error) { // the grid is larger than this GPU takes, say: stream it if a server can
        why = `this page cannot step the scene here (${error.message})`;
      }
    }
    if (manifest.host !== "server") {
      throw new Error(`${why}, which this page needs to step the scene; open it in a browser with `
        + "WebGPU (recent Chrome or Edge, among others), or run it with `grainfall view`");
    }
    state.fallback = why;
  }
  return new StreamSource(handlers);
}

async function main() {
  try {
    renderer = new Renderer(canvas, await loadShaders());
    const response = await fetch("manifest.json");
    const manifest = response.ok ? await response.json() : { host: "server", bundle: null, saves: false };
    const source = await chooseSource(manifest);
    $("save").hidden = !manifest.saves;
    state.source = source;
    state.mode = source.mode;
    controls = wireControls({ state, canvas, strokeAt, nextFrame, requestDraw: () => { dirty = true; }, draw });
    await source.start();
    requestAnimationFrame(loop);
  } catch (error) {
    handlers.onError(error);
    throw error;
  }
}

let framesAtLastSecond = 0;
setInterval(() => {
  state.framesPerSecond = state.framesReceived - framesAtLastSecond;
  framesAtLastSecond = state.framesReceived;
  $("fig-fps").textContent = state.framesPerSecond;
}, 1000);

main();
