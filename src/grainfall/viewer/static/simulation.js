// A scene stepped on the page: the GPU's block steps (gpu.js), the levelling pass (level.js)
// and the sliding pass (slide.js) one step in LEVEL_EVERY while the grid holds a material they
// move (a fluid, grains with an angle of repose), and the scene's emitters and drains
// after the steps they act on; the order of grainfall.Simulation.step and Backend.run, so that
// the grid equals the reference backend's, bit for bit.
import { GpuGrid } from "./gpu.js";
import { level } from "./level.js";
import { slide } from "./slide.js";

const VOID = 0;

// scene.json of a bundle (grainfall/viewer/bundle.py) and its decoded files.
export class PageSimulation {
  constructor(device, shaderSource, scene, cells, table) {
    this.scene = scene;
    this.seed = scene.seed;
    this.contract = scene.contract;
    this.dims = scene.grid;
    this.initial = cells;
    this.grid = new GpuGrid(device, shaderSource, this.dims, table, scene.consts);
    this.sources = scene.sources.map(decodeSource);
    // the materials the passes move: with none in the grid, the passes are skipped
    this.movers = new Set([...scene.levelling, ...scene.sliding].map((f) => f.material));
    this.reset();
  }

  reset() {
    this.t = this.scene.t;
    // net cells each material gained (emitters) or lost (drains), as Simulation.source_totals
    this.sourceTotals = Object.fromEntries(this.scene.materials.map((m) => [m.name, 0]));
    this.grid.setCells(this.initial);
    this.holdsMovers = this.hasMovers(this.initial);
  }

  hasMovers(values) {
    if (!this.movers.size) return false;
    for (let i = 0; i < values.length; i++) if (this.movers.has(values[i] & 7)) return true;
    return false;
  }

  // Advance n steps; resolves when the grid on the GPU is at step t + n (block steps may be
  // queued; a levelling pass or a source reads the grid, which waits for them).
  async step(n) {
    const end = this.t + n;
    const every = this.contract.level_every;
    while (this.t < end) {
      let stop = end;
      if (this.holdsMovers) stop = Math.min(stop, this.t + every - (this.t % every));
      for (const s of this.sources) stop = Math.min(stop, this.t + s.every - (this.t % s.every));
      this.grid.runBlocks(this.t, stop - this.t, this.seed, this.contract);
      const last = stop - 1;
      this.t = stop;
      if (this.holdsMovers && (last + 1) % every === 0) await this.passes(last);
      for (const source of this.sources) if (this.t % source.every === 0) await this.apply(source);
    }
  }

  // The levelling pass, then the sliding pass, after step t; the layers they changed go back.
  async passes(t) {
    const cells = await this.grid.readCells();
    const spans = [level(cells, this.dims, this.scene, t), slide(cells, this.dims, this.scene, t)].filter(Boolean);
    if (spans.length) {
      const lo = Math.min(...spans.map((s) => s[0])), hi = Math.max(...spans.map((s) => s[1]));
      const [nx, ny] = this.dims;
      this.grid.writeLayers(cells.subarray(lo * nx * ny, hi * nx * ny), lo);
    }
  }

  async apply(source) {
    const wanted = source.action === "emit" ? VOID : source.material;
    const changed = await this.editRegion(source.region, (block) => {
      let n = 0;
      for (let i = 0; i < block.length; i++) {
        if (source.mask[i] && (block[i] & 7) === wanted) {
          block[i] = source.action === "emit" ? source.material : VOID;
          n += 1;
        }
      }
      return n;
    });
    if (changed && source.action === "emit") this.holdsMovers ||= this.movers.has(source.material);
    this.sourceTotals[this.scene.materials[source.material].name] += source.action === "emit" ? changed : -changed;
  }

  // Read the cells of region [[z0, z1], [y0, y1], [x0, x1]] (a Uint8Array in C order), let
  // edit(block) change them and return the count changed, and write them back if any.
  async editRegion(region, edit) {
    const [[z0, z1], [y0, y1], [x0, x1]] = region;
    const [nx, ny] = this.dims;
    const layers = await this.grid.readLayers(z0, z1);
    const w = x1 - x0, h = y1 - y0;
    const block = new Uint8Array((z1 - z0) * h * w);
    for (let z = 0; z < z1 - z0; z++) {
      for (let y = 0; y < h; y++) {
        const from = (z * ny + y + y0) * nx + x0;
        block.set(layers.subarray(from, from + w), (z * h + y) * w);
      }
    }
    const changed = edit(block);
    if (changed) {
      for (let z = 0; z < z1 - z0; z++) {
        for (let y = 0; y < h; y++) layers.set(block.subarray((z * h + y) * w, (z * h + y + 1) * w), (z * ny + y + y0) * nx + x0);
      }
      this.grid.writeLayers(layers, z0);
      this.holdsMovers ||= this.hasMovers(block);
    }
    return changed;
  }

  readCells() {
    return this.grid.readCells();
  }

  destroy() {
    this.grid.destroy();
  }
}

function decodeSource(source) {
  const [[z0, z1], [y0, y1], [x0, x1]] = source.region;
  const size = (z1 - z0) * (y1 - y0) * (x1 - x0);
  const bits = Uint8Array.from(atob(source.mask), (c) => c.charCodeAt(0));
  const mask = new Uint8Array(size);
  for (let i = 0; i < size; i++) mask[i] = (bits[i >> 3] >> (i & 7)) & 1;
  return { ...source, mask };
}
