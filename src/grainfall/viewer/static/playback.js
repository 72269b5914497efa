// Playback of a saved run from a run bundle beside the page (grainfall web RUN): the frames
// are files, fetched as the timeline reaches them; no server is needed.
import { BUNDLE_FORMAT } from "./contract.js";
import { materialCounts } from "./counts.js";
import { gunzip } from "./zstd.js";

export class FilePlayback {
  constructor(handlers) {
    this.mode = "playback";
    this.handlers = handlers;
    this.frameIndex = 0;
    this.paused = true;
    this.cells = null;
  }

  async start() {
    const response = await fetch("run.json");
    if (!response.ok) throw new Error(`run.json: HTTP ${response.status}`);
    const run = await response.json();
    if (run.format !== BUNDLE_FORMAT) throw new Error(`run.json: bundle format ${run.format}, this page reads ${BUNDLE_FORMAT}`);
    this.run = run;
    this.info = { type: "info", mode: "playback", grid: run.grid, backend: run.backend, materials: run.materials,
      colourings: run.colourings, frames: run.steps.length, steps: run.steps, name: run.name };
    this.handlers.onInfo(this.info);
    this.handlers.onStatus("playing a saved run from files");
    this.connected = true;
    await this.seek(0);
  }

  async seek(frame) {
    const [nx, ny, nz] = this.run.grid;
    const cells = await gunzip(new Uint8Array(await (await fetch(`frames/${frame}.bin.gz`)).arrayBuffer()));
    if (cells.length !== nx * ny * nz) throw new Error(`frames/${frame}.bin.gz: ${cells.length} cells, the grid has ${nx * ny * nz}`);
    this.cells = cells;
    this.frameIndex = frame;
    const step = this.run.steps[frame];
    this.handlers.onFrame({ cells, dims: this.run.grid, step, frame, runs: null });
    this.handlers.onStats(this.stats(step));
  }

  stats(step) {
    const counts = materialCounts(this.cells, this.info.materials);
    return { type: "stats", t: step, step, paused: true, steps_per_second: 0, cell_updates_per_second: 0, counts,
      frame: this.frameIndex, limit: null, awake: null };
  }

  play() {}
  pause() {}
  step() {}
  reset() {}
  speed() {}
  colourBy() {} // a run bundle keeps no aux bytes: its frames show materials
  paint() {}
  save() {}

  stepTo(t) {
    const frame = this.run.steps.indexOf(t);
    if (frame < 0) return Promise.reject(new Error(`the run has no frame at step ${t}`));
    return this.seek(frame);
  }

  async readCells() {
    return this.cells.slice();
  }
}
