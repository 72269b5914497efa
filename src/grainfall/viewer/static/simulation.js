// A scene stepped on the page: the GPU's block steps and, one step in LEVEL_EVERY while the
// grid holds a material they move (a fluid, grains with an angle of repose), the levelling
// and sliding passes (gpu.js: the wgpu backend's shaders), and the scene's emitters and drains
// after the steps they act on; the order of grainfall.Simulation.step and Backend.run, so that
// the grid equals the reference backend's, bit for bit.
import { MATERIAL_MASK } from "./contract.js";
import { GpuGrid } from "./gpu.js";

// The step at which stepping from t towards end stops to act (core.stretch_end): end, or
// sooner the first step s > t that a period divides (the passes, a source).
function stretchEnd(t, end, periods) {
  let stop = end;
  for (const p of periods) stop = Math.min(stop, t + p - (t % p));
  return stop;
}

// scene.json of a bundle (grainfall/viewer/bundle.py) and its decoded files.
export class PageSimulation {
  constructor(device, shaders, scene, cells, table, quiet) {
    // null, or {blocks, passes}: milliseconds step() adds to, waiting for the GPU after each
    // part (to measure what the passes cost: benchmarks/passes.py)
    this.timing = null;
    this.scene = scene;
    this.seed = scene.seed;
    this.contract = scene.contract;
    this.dims = scene.grid;
    this.initial = cells;
    this.grid = new GpuGrid(device, shaders, this.dims, scene.gpu, table, scene.consts, quiet);
    this.sources = scene.sources.map(decodeSource);
    // the materials the passes move: each one's pass is skipped while the grid lacks it
    this.movers = new Set(scene.gpu.stages.map((s) => s.material));
    this.reset();
  }

  reset() {
    this.t = this.scene.t;
    // net cells each material gained (emitters) or lost (drains), as Simulation.source_totals
    this.sourceTotals = Object.fromEntries(this.scene.materials.map((m) => [m.name, 0]));
    this.grid.setCells(this.initial);
    // a material that a reaction makes counts from the start, as in Rules.pass_materials_in
    this.present = new Set(this.scene.gpu.products.filter((m) => this.movers.has(m)));
    this.notePresent(this.initial);
  }

  // Add the materials of `values` that the passes move to those present (as the backends'
  // pass_materials: written over, a material still counts until the whole grid is set).
  notePresent(values) {
    if (this.present.size === this.movers.size) return;
    for (let i = 0; i < values.length; i++) {
      const m = values[i] & MATERIAL_MASK;
      if (this.movers.has(m)) this.present.add(m);
    }
  }

  // Advance n steps; resolves when the GPU has the work of steps t .. t + n - 1 (steps and
  // passes may be queued; a source reads its region, which waits for them).
  async step(n) {
    const end = this.t + n;
    const every = this.contract.level_every;
    while (this.t < end) {
      const periods = this.sources.map((s) => s.every);
      if (this.present.size) periods.push(every);
      const stop = stretchEnd(this.t, end, periods);
      await this.timed("blocks", () => this.grid.runBlocks(this.t, stop - this.t, this.seed, this.contract));
      const last = stop - 1;
      this.t = stop;
      if (this.present.size && (last + 1) % every === 0) {
        await this.timed("passes", () => this.grid.runPass(last, this.seed, this.contract, this.present));
      }
      for (const source of this.sources) if (this.t % source.every === 0) await this.apply(source);
    }
  }

  // Submit `work`; with timing on, wait for the GPU and add the time to `timing[part]`.
  async timed(part, work) {
    const start = performance.now();
    work();
    if (!this.timing) return;
    await this.grid.device.queue.onSubmittedWorkDone();
    this.timing[part] += performance.now() - start;
  }

  async apply(source) {
    const empty = this.contract.void;
    const wanted = source.action === "emit" ? empty : source.material;
    const changed = await this.editRegion(source.region, source.energy, (block) => {
      let n = 0;
      for (let i = 0; i < block.length; i++) {
        if (source.mask[i] && (block[i] & MATERIAL_MASK) === wanted) {
          block[i] = source.action === "emit" ? source.material : empty;
          n += 1;
        }
      }
      return n;
    });
    if (changed && source.action === "emit" && this.movers.has(source.material)) this.present.add(source.material);
    this.sourceTotals[this.scene.materials[source.material].name] += source.action === "emit" ? changed : -changed;
  }

  // Read the cells of region [[z0, z1], [y0, y1], [x0, x1]] (a Uint8Array in C order), let
  // edit(block) change them and return the count changed, and write them back if any; with
  // aux bytes the cells it changed get `energy` (an emitter's), or null: their material's.
  async editRegion(region, energy, edit) {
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
      const before = this.grid.auxAt ? layers.slice() : null;
      for (let z = 0; z < z1 - z0; z++) {
        for (let y = 0; y < h; y++) layers.set(block.subarray((z * h + y) * w, (z * h + y + 1) * w), (z * ny + y + y0) * nx + x0);
      }
      if (before) await this.grid.restWritten(z0, before, layers, energy);
      this.grid.writeLayers(layers, z0);
      this.notePresent(block);
    }
    return changed;
  }

  readCells() {
    return this.grid.readCells();
  }

  // The aux bytes (Uint8Array, as readCells), or null without momentum.
  readAux() {
    return this.grid.auxAt ? this.grid.readLayers(0, this.dims[2], true) : Promise.resolve(null);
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
