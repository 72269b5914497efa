// WebGPU mode: the page steps the scene itself (simulation.js) from a bundle beside it
// (grainfall/viewer/bundle.py); painting, pause, step, reset and the speed limit act at once,
// and the server, if any, only serves files.
import { BUNDLE_FORMAT, MATERIAL_MASK } from "./contract.js";
import { brushRegion, paint } from "./brush.js";
import { materialCounts } from "./counts.js";
import { PageSimulation } from "./simulation.js";
import { gunzip } from "./zstd.js";

const FRAME_MS = 1000 / 30; // how often the grid is read back to be drawn, at most
const STATS_MS = 250;
const CHUNK_MS = 12; // stepping between looks at the queue of commands

async function fetchBytes(name) {
  const response = await fetch(name);
  if (!response.ok) throw new Error(`${name}: HTTP ${response.status}`);
  return new Uint8Array(await response.arrayBuffer());
}

// The scene bundle beside the page: [scene.json, cells, table].
export async function loadScene() {
  const response = await fetch("scene.json");
  if (!response.ok) throw new Error(`scene.json: HTTP ${response.status}`);
  const scene = await response.json();
  if (scene.format !== BUNDLE_FORMAT) throw new Error(`scene.json: bundle format ${scene.format}, this page reads ${BUNDLE_FORMAT}`);
  const text = (name) => fetch(name).then((r) => {
    if (!r.ok) throw new Error(`${name}: HTTP ${r.status}`);
    return r.text();
  });
  const [cells, table, quiet, step, passes] = await Promise.all([
    fetchBytes("cells.bin.gz").then(gunzip),
    fetchBytes("table.bin.gz").then(gunzip),
    fetchBytes("quiet.bin.gz").then(gunzip),
    text("step.wgsl"),
    text("passes.wgsl"),
  ]);
  const [nx, ny, nz] = scene.grid;
  if (cells.length !== nx * ny * nz) throw new Error(`cells.bin.gz: ${cells.length} cells, the grid has ${nx * ny * nz}`);
  const words = (bytes) => new Uint32Array(bytes.buffer, bytes.byteOffset, bytes.byteLength / 4);
  return { scene, cells, table: words(table), quiet: words(quiet), shaders: { step, passes } };
}

export class LocalSource {
  constructor(handlers, gpu, bundle) {
    this.mode = "webgpu";
    this.handlers = handlers;
    this.sim = new PageSimulation(gpu.device, bundle.shaders, bundle.scene, bundle.cells, bundle.table, bundle.quiet);
    const scene = bundle.scene;
    this.info = { type: "info", mode: "live", grid: scene.grid, backend: `${gpu.name} (on the page)`,
      materials: scene.materials, colourings: scene.colourings, frames: null, steps: null, name: scene.name };
    // what the cells are coloured by, and the shade of each (material, aux byte) per colouring
    this.colouring = "material";
    this.shades = Object.fromEntries(Object.entries(scene.colourings)
      .filter(([, c]) => c.shades).map(([by, c]) => [by, Uint8Array.from(c.shades)]));
    this.paused = false;
    this.limit = null; // steps per second, or null for full speed
    this.pending = 0; // steps asked for while paused
    this.queue = []; // commands that run between stretches of steps
    this.cells = null;
    this.shownStep = 0;
    this.showMs = 0; // how long reading the grid back and handing it over took
    this.rate = 0;
    this.chunk = 1;
    this.wake = null;
  }

  start() {
    this.handlers.onInfo(this.info);
    this.handlers.onStatus("stepping on this page with WebGPU");
    this.connected = true;
    this.loop().catch((error) => { // the GPU device lost, say: stop and say why
      this.connected = false;
      this.handlers.onError(new Error(`stepping stopped: ${error.message || error}`));
    });
  }

  // Run a command between stretches of steps, so it sees the grid at one step.
  command(work) {
    return new Promise((resolve, reject) => {
      this.queue.push([work, resolve, reject]);
      if (this.wake) this.wake();
    });
  }

  async loop() {
    let lastFrame = -Infinity, lastStats = -Infinity, since = performance.now(), done = 0;
    for (;;) {
      while (this.queue.length) {
        const [work, resolve, reject] = this.queue.shift();
        try { resolve(await work()); } catch (error) { reject(error); }
      }
      const now = performance.now();
      // reading the grid back costs much on a software adapter: at most a third of the time
      if (now - lastFrame >= Math.max(FRAME_MS, 3 * this.showMs) || this.stale) {
        lastFrame = now;
        this.stale = false;
        await this.show();
        this.showMs = performance.now() - now;
      }
      if (now - lastStats >= STATS_MS) {
        if (now - since > 500) { this.rate = this.paused ? 0 : (1000 * done) / (now - since); done = 0; since = now; }
        lastStats = now;
        this.handlers.onStats(this.stats());
      }
      const running = !this.paused || this.pending > 0;
      if (!running) {
        await new Promise((resolve) => { this.wake = resolve; setTimeout(resolve, 50); });
        this.wake = null;
        since = performance.now();
        done = 0;
        continue;
      }
      const requested = this.paused; // the steps asked for one by one while paused
      let n = requested ? Math.min(this.pending, this.chunk) : this.chunk;
      if (this.limit) n = Math.max(1, Math.min(n, Math.floor(this.limit / 20)));
      const start = performance.now();
      await this.sim.step(n);
      await this.sim.grid.device.queue.onSubmittedWorkDone();
      const elapsed = performance.now() - start;
      if (requested) this.pending -= n;
      done += n;
      this.stale = this.paused; // a paused grid that stepped is drawn at once
      this.chunk = Math.max(1, Math.min(4096, Math.round((this.chunk * CHUNK_MS) / Math.max(elapsed, 0.1))));
      const wait = this.limit ? (1000 * n) / this.limit - elapsed : 0;
      await new Promise((resolve) => setTimeout(resolve, Math.max(0, wait)));
    }
  }

  // Read the grid back and hand it to the page to draw; coloured by speed or temperature, each
  // cell's high 5 bits are the shade of its aux byte (read back too).
  async show() {
    const cells = await this.sim.readCells();
    const shades = this.shades[this.colouring];
    if (shades) {
      const aux = await this.sim.readAux();
      for (let i = 0; i < cells.length; i++) {
        const m = cells[i] & MATERIAL_MASK;
        cells[i] = m | (shades[(m << 8) | aux[i]] << 3);
      }
    }
    this.cells = cells;
    this.shownStep = this.sim.t;
    this.handlers.onFrame({ cells: this.cells, dims: this.sim.dims, step: this.sim.t, frame: 0, runs: null });
  }

  stats() {
    const counts = materialCounts(this.cells || new Uint8Array(0), this.info.materials);
    const cellsPerGrid = this.sim.dims[0] * this.sim.dims[1] * this.sim.dims[2];
    return { type: "stats", t: this.shownStep, step: this.shownStep, paused: this.paused,
      steps_per_second: this.rate, cell_updates_per_second: this.rate * cellsPerGrid, counts,
      frame: null, limit: this.limit, awake: null };
  }

  play() { this.paused = false; this.pending = 0; if (this.wake) this.wake(); }
  pause() { this.paused = true; }
  step(n = 1) { this.pending = Math.min(10000, this.pending + n); if (this.wake) this.wake(); }
  speed(stepsPerSecond) { this.limit = stepsPerSecond; }
  colourBy(by) { this.colouring = by; this.stale = true; }
  seek() {}

  reset() {
    return this.command(() => { this.sim.reset(); this.stale = true; });
  }

  paint(stroke) {
    return this.command(async () => {
      const { region, inside } = brushRegion(this.sim.dims, [stroke.x, stroke.y, stroke.z], stroke.radius);
      const changed = await this.sim.editRegion(region, null, (block) => paint(block, region, inside, stroke.tool, stroke.material, this.sim.contract));
      this.stale = true;
      const message = { type: "painted", tool: stroke.tool, changed, center: [stroke.x, stroke.y, stroke.z],
        radius: stroke.radius, step: this.sim.t };
      this.handlers.onPainted(message);
      return message;
    });
  }

  // Send the grid (with momentum, its aux bytes after it) and the sources' totals to the
  // server, which adds them to its run.
  save() {
    return this.command(async () => {
      const cells = await this.sim.readCells();
      const aux = await this.sim.readAux();
      const body = await new Response(new Blob(aux ? [cells, aux] : [cells]).stream().pipeThrough(new CompressionStream("gzip"))).arrayBuffer();
      const response = await fetch("save", { method: "POST", body,
        headers: { "X-Grainfall-Step": String(this.sim.t), "X-Grainfall-Totals": JSON.stringify(this.sim.sourceTotals) } });
      const message = response.ok ? await response.json() : { type: "error", message: await response.text() };
      this.handlers.onSaved(message);
      return message;
    });
  }

  // Pause and bring the grid to step t (from a reset where it is past t).
  stepTo(t) {
    this.paused = true;
    this.pending = 0;
    return this.command(async () => {
      if (t < this.sim.t) this.sim.reset();
      await this.sim.step(t - this.sim.t);
      await this.show();
      this.handlers.onStats(this.stats());
    });
  }

  readCells() {
    return this.command(() => this.sim.readCells());
  }

  readAux() {
    return this.command(() => this.sim.readAux());
  }
}
