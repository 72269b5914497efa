// Block steps on the browser's GPU: step.wgsl, the shader the wgpu backend runs, driven as
// grainfall/backends/webgpu.py drives it for a grid of one slab with dense steps. Cells live
// on the GPU padded (a solid layer on every side, rows rounded up to 8 cells) and packed 4 to
// a u32 word, the same layout as the wgpu backend's.
import { stepKey } from "./hash.js";

const PARAM_WORDS = 16; // the Params struct of step.wgsl
const WORKGROUP = 64;
const SOLID = 1;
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
  // dims: [nx, ny, nz]; table: Uint32Array; consts: the 128 u32 of step.wgsl's binding 3.
  constructor(device, shaderSource, dims, table, consts) {
    const [nx, ny, nz] = dims;
    this.device = device;
    this.dims = dims;
    this.padded = [nz + 2, ny + 2, Math.ceil((nx + 2) / 8) * 8];
    this.wordsPerRow = this.padded[2] / 4;
    this.layerBytes = this.padded[1] * this.padded[2];
    const bytes = this.padded[0] * this.layerBytes;
    const limit = device.limits.maxStorageBufferBindingSize;
    if (bytes > limit) throw new Error(`the grid needs ${bytes} bytes, over this GPU's binding limit of ${limit}`);
    if (table.byteLength > limit) throw new Error("the transition table exceeds this GPU's binding limit");
    const U = GPUBufferUsage;
    this.cells = device.createBuffer({ size: bytes, usage: U.STORAGE | U.COPY_SRC | U.COPY_DST });
    this.table = this.upload(table, U.STORAGE);
    this.consts = this.upload(new Uint32Array(consts), U.STORAGE);
    // sparse stepping's buffers: step.wgsl declares them; dense steps never read them
    this.bricks = device.createBuffer({ size: 64, usage: U.STORAGE });
    this.control = device.createBuffer({ size: 48, usage: U.STORAGE });
    const grid = new Uint32Array(12);
    grid.set([1, 1, 1, nz, ny, nx, this.wordsPerRow, this.padded[1]]);
    this.gridSizes = this.upload(grid, U.UNIFORM);
    this.stride = Math.max(256, device.limits.minUniformBufferOffsetAlignment);
    this.params = null;
    const module = device.createShaderModule({ code: shaderSource });
    const entry = (binding, type) => ({ binding, visibility: GPUShaderStage.COMPUTE, buffer: { type } });
    this.layout = device.createBindGroupLayout({
      entries: [
        { ...entry(0, "uniform"), buffer: { type: "uniform", hasDynamicOffset: true, minBindingSize: 4 * PARAM_WORDS } },
        entry(1, "storage"), entry(2, "read-only-storage"), entry(3, "read-only-storage"),
        entry(4, "storage"), entry(5, "read-only-storage"), entry(8, "uniform"),
      ],
    });
    this.pipeline = device.createComputePipeline({
      layout: device.createPipelineLayout({ bindGroupLayouts: [this.layout] }),
      compute: { module, entryPoint: "step" },
    });
  }

  upload(array, usage) {
    const buffer = this.device.createBuffer({ size: Math.max(16, Math.ceil(array.byteLength / 4) * 4), usage: usage | GPUBufferUsage.COPY_DST });
    this.device.queue.writeBuffer(buffer, 0, array.buffer, array.byteOffset, array.byteLength);
    return buffer;
  }

  // The dispatches of step t: [params (Uint32Array of 16), workgroup counts].
  dispatches(t, seed, contract) {
    const [nx, ny, nz] = this.dims;
    const [oz, oy, ox] = contract.offsets[t % 8];
    const key = stepKey(t, seed, contract);
    const nbz = (nz + oz + 1) >> 1, nby = (ny + oy + 1) >> 1;
    // odd block origins (ox = 0) straddle words: even words, then odd words
    const passes = ox === 0 ? [[2, 0], [2, 1]] : [[1, 0]];
    return passes.map(([stride, parity]) => {
      const wordsPerPass = Math.floor(this.wordsPerRow / stride);
      const params = new Uint32Array([key, ox, oy, oz, parity, 0, nbz, nby, nx, this.wordsPerRow,
        this.padded[1], 0, wordsPerPass, stride, 0, 0]);
      return [params, [Math.ceil(wordsPerPass / WORKGROUP), nby, nbz]];
    });
  }

  // Submit the block steps t .. t + n - 1 (returns before the GPU has done them).
  runBlocks(t, n, seed, contract) {
    for (let start = t; start < t + n; start += STEPS_PER_SUBMIT) {
      const steps = [];
      for (let s = start; s < Math.min(t + n, start + STEPS_PER_SUBMIT); s++) steps.push(this.dispatches(s, seed, contract));
      const records = steps.flat();
      const words = this.stride / 4;
      const data = new Uint32Array(records.length * words);
      records.forEach(([params], i) => data.set(params, i * words));
      this.ensureParams(data.byteLength);
      this.device.queue.writeBuffer(this.params, 0, data);
      const encoder = this.device.createCommandEncoder();
      let record = 0;
      for (const dispatches of steps) {
        const pass = encoder.beginComputePass();
        pass.setPipeline(this.pipeline);
        for (const [, [gx, gy, gz]] of dispatches) {
          pass.setBindGroup(0, this.group, [record * this.stride]);
          pass.dispatchWorkgroups(gx, gy, gz);
          record += 1;
        }
        pass.end();
      }
      this.device.queue.submit([encoder.finish()]);
    }
  }

  ensureParams(bytes) {
    if (this.params && this.params.size >= bytes) return;
    this.params = this.device.createBuffer({ size: Math.max(bytes, 2 * (this.params ? this.params.size : 0)),
      usage: GPUBufferUsage.UNIFORM | GPUBufferUsage.COPY_DST });
    const bound = (binding, buffer, size) => ({ binding, resource: { buffer, ...(size ? { size } : {}) } });
    this.group = this.device.createBindGroup({
      layout: this.layout,
      entries: [bound(0, this.params, 4 * PARAM_WORDS), bound(1, this.cells), bound(2, this.table),
        bound(3, this.consts), bound(4, this.bricks), bound(5, this.control), bound(8, this.gridSizes)],
    });
  }

  // Grid layers lo .. hi - 1 as a Uint8Array ((hi - lo), ny, nx), once the steps asked for are done.
  async readLayers(lo, hi) {
    const [nx, ny] = this.dims;
    const size = (hi - lo) * this.layerBytes;
    const staging = this.device.createBuffer({ size, usage: GPUBufferUsage.MAP_READ | GPUBufferUsage.COPY_DST });
    const encoder = this.device.createCommandEncoder();
    encoder.copyBufferToBuffer(this.cells, (lo + 1) * this.layerBytes, staging, 0, size);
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

  // Write `layers` (Uint8Array, (k, ny, nx)) as grid layers z .. z + k - 1.
  writeLayers(layers, z) {
    const [nx, ny] = this.dims;
    const k = layers.length / (nx * ny);
    const padded = new Uint8Array(k * this.layerBytes).fill(SOLID);
    const rowBytes = this.padded[2];
    for (let i = 0; i < k; i++) {
      for (let y = 0; y < ny; y++) {
        const to = i * this.layerBytes + (y + 1) * rowBytes + 1;
        padded.set(layers.subarray((i * ny + y) * nx, (i * ny + y + 1) * nx), to);
      }
    }
    this.device.queue.writeBuffer(this.cells, (z + 1) * this.layerBytes, padded);
  }

  setCells(cells) {
    const solid = new Uint8Array(this.layerBytes).fill(SOLID);
    this.device.queue.writeBuffer(this.cells, 0, solid);
    this.device.queue.writeBuffer(this.cells, (this.padded[0] - 1) * this.layerBytes, solid);
    this.writeLayers(cells, 0);
  }

  destroy() {
    for (const b of [this.cells, this.table, this.consts, this.bricks, this.control, this.gridSizes, this.params]) {
      if (b) b.destroy();
    }
  }
}
