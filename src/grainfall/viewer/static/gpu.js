// The engine on the browser's GPU: step.wgsl and passes.wgsl, the shaders the wgpu backend
// runs, driven as grainfall/backends/webgpu.py drives them for a grid of one slab with sparse
// stepping. Cells live on the GPU padded and packed 4 to a u32 word, the same layout as the
// wgpu backend's; everything the layout needs (sizes, the Grid uniform, the pass program)
// comes from the bundle's "gpu" section (grainfall/backends/webgpu_passes.py, page_plan), so
// no size or constant is worked out here a second time.
import { MATERIAL_MASK } from "./contract.js";
import { levelKey, slideKey, stepKey } from "./hash.js";

const WORKGROUP = 64;
const STEPS_PER_SUBMIT = 256;

// A WebGPU device with the adapter's largest storage bindings, or null where the browser has
// no WebGPU (then the page streams from a server instead).
export async function requestDevice() {
  if (!navigator.gpu) return null;
  const adapter = await navigator.gpu.requestAdapter({ powerPreference: "high-performance" });
  if (!adapter) return null;
  const { maxStorageBufferBindingSize, maxBufferSize } = adapter.limits;
  const device = await adapter.requestDevice({ requiredLimits: { maxStorageBufferBindingSize, maxBufferSize } });
  const info = adapter.info || {};
  const name = [info.vendor, info.architecture, info.description].filter(Boolean).join(" ") || "WebGPU";
  return { device, name };
}

export class GpuGrid {
  // dims: [nx, ny, nz]; shaders: {step, passes} (WGSL); gpu: the bundle's "gpu" section;
  // table: Uint32Array; consts: step.wgsl's consts binding (shaders.step_consts); quiet: Uint32Array.
  constructor(device, shaders, dims, gpu, table, consts, quiet) {
    const [nx, ny, nz] = dims;
    this.device = device;
    this.dims = dims;
    this.gpu = gpu;
    this.padded = gpu.padded;
    this.layerBytes = this.padded[1] * this.padded[2];
    // with momentum, the cells' aux bytes lie after them in their buffer, from word aux_at
    // (step.wgsl); 0: none
    this.auxAt = gpu.aux_at;
    const bytes = this.padded[0] * this.layerBytes * (this.auxAt ? 2 : 1);
    const limit = device.limits.maxStorageBufferBindingSize;
    const largest = 4 * Math.max(gpu.lists, gpu.scratch);
    const needed = Math.max(bytes, largest);
    if (needed > limit) throw new Error(`the grid and its passes need ${needed} bytes in one buffer, over this GPU's binding limit of ${limit}`);
    if (table.byteLength > limit) throw new Error("the transition table exceeds this GPU's binding limit");
    const U = GPUBufferUsage;
    const storage = U.STORAGE | U.COPY_SRC | U.COPY_DST;
    const words = (n) => device.createBuffer({ size: 4 * Math.max(n, 4), usage: storage });
    this.cells = device.createBuffer({ size: bytes, usage: storage });
    this.table = this.upload(table, U.STORAGE);
    this.consts = this.upload(new Uint32Array(consts), U.STORAGE);
    this.quiet = this.upload(quiet, U.STORAGE);
    this.bricks = words(gpu.brick_words);
    this.control = device.createBuffer({ size: 48, usage: storage | U.INDIRECT });
    this.gridSizes = this.upload(new Uint32Array(gpu.grid), U.UNIFORM);
    this.labels = words(gpu.labels);
    this.lists = words(gpu.lists);
    this.scratch = words(gpu.scratch);
    this.args = device.createBuffer({ size: 4 * gpu.args, usage: storage | U.INDIRECT });
    this.tables = this.upload(new Uint32Array(gpu.tables), U.STORAGE);
    this.stride = Math.max(256, device.limits.minUniformBufferOffsetAlignment);
    this.params = null;
    // every pass dispatch's parameters, once (a pass writes only its keys): the program in
    // order, each dispatch at the record of its place
    this.program = [gpu.start, ...gpu.stages.flatMap((s) => s.dispatches)];
    const records = new Uint32Array(this.program.length * (this.stride / 4));
    this.program.forEach((d, i) => records.set(d.params, i * (this.stride / 4)));
    this.passParams = this.upload(records, U.UNIFORM);
    this.makePipelines(shaders);
  }

  upload(array, usage) {
    const buffer = this.device.createBuffer({ size: Math.max(16, Math.ceil(array.byteLength / 4) * 4), usage: usage | GPUBufferUsage.COPY_DST });
    this.device.queue.writeBuffer(buffer, 0, array.buffer, array.byteOffset, array.byteLength);
    return buffer;
  }

  makePipelines(shaders) {
    const device = this.device;
    // binding numbers by name, from the bundle (shaders.BINDINGS)
    const { step: S, passes: Q } = this.gpu.bindings;
    const entry = (binding, type, extra = {}) => ({ binding, visibility: GPUShaderStage.COMPUTE, buffer: { type, ...extra } });
    const params = (binding, words) => entry(binding, "uniform", { hasDynamicOffset: true, minBindingSize: 4 * words });
    const bound = (binding, buffer, size) => ({ binding, resource: { buffer, ...(size ? { size } : {}) } });
    const step = device.createShaderModule({ code: shaders.step });
    this.stepLayout = device.createBindGroupLayout({
      entries: [params(S.P, this.gpu.params), entry(S.cells, "storage"), entry(S.table, "read-only-storage"),
        entry(S.consts, "read-only-storage"), entry(S.bricks, "storage"), entry(S.control, "read-only-storage"),
        entry(S.G, "uniform")],
    });
    this.stepPipeline = device.createComputePipeline({
      layout: device.createPipelineLayout({ bindGroupLayouts: [this.stepLayout] }),
      compute: { module: step, entryPoint: "step_sparse", constants: {
        WITH_AUX: this.auxAt ? 1 : 0,
        WITH_FALLS: this.gpu.momentum ? 1 : 0,
        WITH_REACTIONS: this.gpu.reactions ? 1 : 0,
        WITH_HEAT: this.gpu.heat ? 1 : 0,
      } },
    });
    // the brick passes of sparse stepping, each with the bindings it uses (webgpu_bricks.py)
    const resources = { cells: this.cells, consts: this.consts, bricks: this.bricks, quiet: this.quiet, control_out: this.control,
      G: this.gridSizes };
    this.brickPasses = {};
    for (const [name, bindings] of Object.entries(this.gpu.brick_passes)) {
      const pipeline = device.createComputePipeline({ layout: "auto", compute: { module: step, entryPoint: name } });
      const group = device.createBindGroup({ layout: pipeline.getBindGroupLayout(0), entries: bindings.map((b) => bound(S[b], resources[b])) });
      this.brickPasses[name] = [pipeline, group];
    }
    // the passes: every binding of passes.wgsl, `args` only for the kernels that write it
    const passes = device.createShaderModule({ code: shaders.passes });
    const passBuffers = { cells: this.cells, labels: this.labels, lists: this.lists, scratch: this.scratch, bricks: this.bricks,
      tables: this.tables, args: this.args, G: this.gridSizes };
    const kinds = { tables: "read-only-storage", G: "uniform" };
    this.passLayouts = [false, true].map((writesArgs) => device.createBindGroupLayout({
      entries: [params(Q.P, this.gpu.params), ...Object.keys(passBuffers).filter((name) => name !== "args" || writesArgs)
        .map((name) => entry(Q[name], kinds[name] ?? "storage"))],
    }));
    this.passBuffers = passBuffers;
    const first = bound(Q.P, this.passParams, 4 * this.gpu.params);
    this.passGroups = this.passLayouts.map((layout, writesArgs) => device.createBindGroup({
      layout, entries: [first, ...Object.entries(passBuffers).filter(([name]) => name !== "args" || writesArgs)
        .map(([name, buffer]) => bound(Q[name], buffer))],
    }));
    this.passPipelines = {};
    for (const d of this.program) {
      if (this.passPipelines[d.entry]) continue;
      this.passPipelines[d.entry] = device.createComputePipeline({
        layout: device.createPipelineLayout({ bindGroupLayouts: [this.passLayouts[d.writes_args ? 1 : 0]] }),
        compute: { module: passes, entryPoint: d.entry },
      });
    }
  }

  // A uniform buffer of the steps' parameters of at least `bytes`, with its bind group.
  ensureParams(bytes) {
    if (this.params && this.params.size >= bytes) return;
    const size = Math.max(bytes, 2 * (this.params ? this.params.size : 0));
    if (this.params) this.params.destroy();
    this.params = this.device.createBuffer({ size, usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
    const bound = (binding, buffer, bytes) => ({ binding, resource: { buffer, ...(bytes ? { size: bytes } : {}) } });
    const S = this.gpu.bindings.step;
    this.stepGroup = this.device.createBindGroup({
      layout: this.stepLayout,
      entries: [bound(S.P, this.params, 4 * this.gpu.params), bound(S.cells, this.cells), bound(S.table, this.table),
        bound(S.consts, this.consts), bound(S.bricks, this.bricks), bound(S.control, this.control), bound(S.G, this.gridSizes)],
    });
  }

  // The brick passes: `first` (settle after a step, wake over a box, wake_marked after a
  // pass), then plan and finish, which size the next step's dispatches.
  encodeBrickPasses(pass, first, groups) {
    const sizes = { settle: Math.ceil(this.gpu.bricks / WORKGROUP), wake_marked: Math.ceil(this.gpu.bricks / WORKGROUP),
      wake: groups, plan: Math.ceil(this.gpu.brick_rows / WORKGROUP), finish: 1 };
    for (const name of [first, "plan", "finish"]) {
      const [pipeline, group] = this.brickPasses[name];
      pass.setPipeline(pipeline);
      pass.setBindGroup(0, group);
      pass.dispatchWorkgroups(sizes[name]);
    }
  }

  // The dispatches of step t: its params (the fields of step.wgsl's Params, in the order of
  // the bundle's gpu.step_params) per pass over the words (webgpu.py, _dispatches, for one
  // slab).
  dispatches(t, seed, contract) {
    const [nx, ny, nz] = this.dims;
    const [oz, oy, ox] = contract.offsets[t % 8];
    const key = stepKey(t, seed, contract);
    const nbz = (nz + oz + 1) >> 1, nby = (ny + oy + 1) >> 1;
    const wordsPerRow = this.gpu.words_per_row;
    // odd block origins (ox = 0) straddle words: even words, then odd words
    const passes = ox === 0 ? [[2, 0], [2, 1]] : [[1, 0]];
    return passes.map(([stride, parity]) => {
      const fields = { key, ox, oy, oz, parity, jz_first: 0, nbz, nby, x_last: nx,
        words_per_row: wordsPerRow, rows_per_layer: this.padded[1], layer_first: 0,
        words_per_pass: Math.floor(wordsPerRow / stride), stride, sparse: 1, jz_origin: 0 };
      return new Uint32Array(this.gpu.step_params.map((name) => fields[name] ?? 0));
    });
  }

  // Submit the block steps t .. t + n - 1 (returns before the GPU has done them).
  runBlocks(t, n, seed, contract) {
    for (let start = t; start < t + n; start += STEPS_PER_SUBMIT) {
      const steps = [];
      for (let s = start; s < Math.min(t + n, start + STEPS_PER_SUBMIT); s++) steps.push(this.dispatches(s, seed, contract));
      const words = this.stride / 4;
      const data = new Uint32Array(steps.flat().length * words);
      steps.flat().forEach((params, i) => data.set(params, i * words));
      this.ensureParams(data.byteLength);
      this.device.queue.writeBuffer(this.params, 0, data);
      const encoder = this.device.createCommandEncoder();
      let record = 0;
      for (const dispatches of steps) {
        const pass = encoder.beginComputePass();
        pass.setPipeline(this.stepPipeline);
        for (let i = 0; i < dispatches.length; i++) {
          pass.setBindGroup(0, this.stepGroup, [record * this.stride]);
          pass.dispatchWorkgroupsIndirect(this.control, 0); // a workgroup per entry of the plan
          record += 1;
        }
        this.encodeBrickPasses(pass, "settle");
        pass.end();
      }
      this.device.queue.submit([encoder.finish()]);
    }
  }

  // Submit the levelling and sliding passes after step t over the materials `present` (a
  // Set of ids): the pass program, then the bricks it changed wake.
  runPass(t, seed, contract, present) {
    const keys = new Uint32Array([levelKey(t, seed, contract), slideKey(t, seed, contract)]);
    this.device.queue.writeBuffer(this.scratch, 4 * this.gpu.keys_at, keys);
    const work = [[0, this.gpu.start]];
    let record = 1;
    for (const stage of this.gpu.stages) {
      if (present.has(stage.material)) stage.dispatches.forEach((d, i) => work.push([record + i, d]));
      record += stage.dispatches.length;
    }
    const encoder = this.device.createCommandEncoder();
    const pass = encoder.beginComputePass();
    for (const [at, d] of work) {
      pass.setPipeline(this.passPipelines[d.entry]);
      pass.setBindGroup(0, this.passGroups[d.writes_args ? 1 : 0], [at * this.stride]);
      if (d.indirect === null) pass.dispatchWorkgroups(...d.size);
      else pass.dispatchWorkgroupsIndirect(this.args, 4 * d.indirect);
    }
    this.encodeBrickPasses(pass, "wake_marked");
    pass.end();
    this.device.queue.submit([encoder.finish()]);
  }

  // Grid layers lo .. hi - 1 (or, with `aux`, their aux bytes) as a Uint8Array ((hi - lo), ny,
  // nx), once the steps asked for are done.
  async readLayers(lo, hi, aux = false) {
    const [nx, ny] = this.dims;
    const size = (hi - lo) * this.layerBytes;
    const staging = this.device.createBuffer({ size, usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    const encoder = this.device.createCommandEncoder();
    encoder.copyBufferToBuffer(this.cells, (lo + 1) * this.layerBytes + (aux ? 4 * this.auxAt : 0), staging, 0, size);
    this.device.queue.submit([encoder.finish()]);
    await staging.mapAsync(GPUMapMode.READ);
    const padded = new Uint8Array(staging.getMappedRange());
    const out = new Uint8Array((hi - lo) * nx * ny);
    const rowBytes = this.padded[2];
    for (let z = 0; z < hi - lo; z++) {
      for (let y = 0; y < ny; y++) {
        const from = z * this.layerBytes + (y + 1) * rowBytes + 1;
        out.set(padded.subarray(from, from + nx), (z * ny + y) * nx);
      }
    }
    staging.unmap();
    staging.destroy();
    return out;
  }

  readCells() {
    return this.readLayers(0, this.dims[2]);
  }

  // Write `layers` (Uint8Array, (k, ny, nx)) as grid layers z .. z + k - 1; their bricks wake
  // (on the GPU, which sees what they now hold). With `aux`, write their aux bytes instead.
  writeLayers(layers, z, aux = false) {
    const [nx, ny] = this.dims;
    const k = layers.length / (nx * ny);
    const padded = new Uint8Array(k * this.layerBytes).fill(aux ? 0 : this.gpu.pad);
    const rowBytes = this.padded[2];
    for (let i = 0; i < k; i++) {
      for (let y = 0; y < ny; y++) {
        const to = i * this.layerBytes + (y + 1) * rowBytes + 1;
        padded.set(layers.subarray((i * ny + y) * nx, (i * ny + y + 1) * nx), to);
      }
    }
    this.device.queue.writeBuffer(this.cells, (z + 1) * this.layerBytes + (aux ? 4 * this.auxAt : 0), padded);
    if (!aux) this.wake(z, z + k - 1);
  }

  // With aux bytes: the cells of layers z .. that `after` (Uint8Array, as readLayers gives
  // them) writes anew over `before` start with `energy` (an emitter's), or null: fresh (at
  // rest, at their material's temperature: gpu.fresh); the others keep their byte.
  async restWritten(z, before, after, energy = null) {
    const [nx, ny] = this.dims;
    const aux = await this.readLayers(z, z + after.length / (nx * ny), true);
    for (let i = 0; i < aux.length; i++) {
      if (before[i] !== after[i]) aux[i] = energy ?? this.gpu.fresh[after[i] & MATERIAL_MASK];
    }
    this.writeLayers(aux, z, true);
  }

  // Wake the bricks of layers lo .. hi (inclusive), all rows and columns.
  wake(lo, hi) {
    const [, nbry, nbrx] = this.gpu.grid;
    const first = lo >> 3, count = (hi >> 3) - first + 1;
    const box = new Uint32Array([first, 0, 0, count, nbry, nbrx]);
    this.device.queue.writeBuffer(this.bricks, 4 * (this.gpu.bricks + 1), box);
    const encoder = this.device.createCommandEncoder();
    const pass = encoder.beginComputePass();
    this.encodeBrickPasses(pass, "wake", Math.ceil((count * nbry * nbrx) / WORKGROUP));
    pass.end();
    this.device.queue.submit([encoder.finish()]);
  }

  setCells(cells) {
    const solid = new Uint8Array(this.layerBytes).fill(this.gpu.pad);
    this.device.queue.writeBuffer(this.cells, 0, solid);
    this.device.queue.writeBuffer(this.cells, (this.padded[0] - 1) * this.layerBytes, solid);
    if (this.auxAt) {  // every cell fresh: at rest, at its material's temperature
      this.device.queue.writeBuffer(this.cells, 4 * this.auxAt, new Uint8Array(4 * this.auxAt));
      this.writeLayers(cells.map((c) => this.gpu.fresh[c & MATERIAL_MASK]), 0, true);
    }
    this.writeLayers(cells, 0);
  }

  destroy() {
    for (const b of [this.cells, this.table, this.consts, this.quiet, this.bricks, this.control, this.gridSizes,
      this.labels, this.lists, this.scratch, this.args, this.tables, this.params, this.passParams]) {
      if (b) b.destroy();
    }
  }
}
