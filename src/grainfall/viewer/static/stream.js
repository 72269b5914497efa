// Streaming mode: the server steps (or plays a saved run) and sends frames over a WebSocket;
// the page sends commands back (grainfall/viewer/viewer.py documents the messages, wire.py
// the frames).
import { MATERIAL_MASK } from "./contract.js";
import { decodeZstd } from "./zstd.js";

const HEADER = 32;

export class StreamSource {
  constructor(handlers) {
    this.mode = "stream";
    this.handlers = handlers; // onInfo, onFrame, onStats, onPainted, onStatus
    this.info = null;
    this.cells = null;
    this.dims = null;
    this.t = 0;
    this.paused = false;
    this.waiters = []; // [step, resolve] of stepTo calls
    this.framesReceived = 0;
    this.deltasReceived = 0;
  }

  start() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    const base = location.pathname.replace(/[^/]*$/, "");
    const socket = new WebSocket(`${scheme}://${location.host}${base}ws`);
    this.socket = socket;
    socket.binaryType = "arraybuffer";
    socket.onopen = () => { this.connected = true; this.handlers.onStatus("connected (streaming from the server)"); };
    socket.onclose = (e) => {
      this.connected = false;
      this.closed = { code: e.code, reason: e.reason };
      this.handlers.onStatus(`disconnected${e.reason ? ": " + e.reason : ""} — reload to reconnect`);
    };
    socket.onmessage = (e) => {
      if (typeof e.data !== "string") { this.onFrame(e.data); return; }
      const message = JSON.parse(e.data);
      if (message.type === "info") { this.info = message; this.handlers.onInfo(message); }
      else if (message.type === "stats") { this.paused = message.paused; this.handlers.onStats(message); }
      else if (message.type === "painted") this.handlers.onPainted(message);
      else if (message.type === "saved" || message.type === "error") this.handlers.onSaved(message);
    };
  }

  // A full frame (GF01) replaces the grid; a delta (GFD1) carries, after the header, u32 k,
  // k runs of layers as u32 lo, hi, and the XOR of those layers with the frame before it.
  onFrame(buffer) {
    const header = new DataView(buffer);
    const magic = String.fromCharCode(...new Uint8Array(buffer, 0, 4));
    const step = Number(header.getBigUint64(8, true));
    const dims = [header.getUint32(16, true), header.getUint32(20, true), header.getUint32(24, true)];
    const frame = header.getUint32(28, true);
    const layer = dims[0] * dims[1];
    let runs = null;
    if (magic === "GF01") {
      const cells = decodeZstd(new Uint8Array(buffer, HEADER));
      if (cells.length !== layer * dims[2]) return;
      this.cells = cells;
    } else if (magic === "GFD1" && this.cells && this.cells.length === layer * dims[2]) {
      const k = header.getUint32(HEADER, true);
      runs = [];
      for (let i = 0; i < k; i++) runs.push([header.getUint32(HEADER + 4 + 8 * i, true), header.getUint32(HEADER + 8 + 8 * i, true)]);
      const xor = k ? decodeZstd(new Uint8Array(buffer, HEADER + 4 + 8 * k)) : new Uint8Array(0);
      if (xor.length !== runs.reduce((n, [lo, hi]) => n + (hi - lo) * layer, 0)) return;
      this.deltasReceived += 1;
      let at = 0;
      for (const [lo, hi] of runs) {
        xorInto(this.cells, lo * layer, xor.subarray(at, at + (hi - lo) * layer));
        at += (hi - lo) * layer;
      }
    } else {
      return;
    }
    this.dims = dims;
    this.t = step;
    this.framesReceived += 1;
    this.handlers.onFrame({ cells: this.cells, dims, step, frame, runs });
    this.waiters = this.waiters.filter(([t, resolve]) => (t === step ? (resolve(), false) : true));
  }

  send(message) {
    if (this.socket && this.socket.readyState === WebSocket.OPEN) this.socket.send(JSON.stringify(message));
  }

  play() { this.paused = false; this.send({ type: "play" }); }
  pause() { this.paused = true; this.send({ type: "pause" }); }
  step(n = 1) { this.send({ type: "step", n }); }
  reset() { this.send({ type: "reset" }); }
  speed(stepsPerSecond) { this.send({ type: "speed", steps_per_second: stepsPerSecond }); }
  colourBy(by) { this.send({ type: "colour", by }); } // the server shades the frames it sends
  paint(stroke) { this.send({ type: "paint", ...stroke }); }
  seek(frame) { this.send({ type: "seek", frame }); }
  save() { this.send({ type: "save" }); } // the server saves its own grid

  // Pause and bring the server's grid to step t (from a reset where it is past t); resolves
  // once a frame of step t has arrived.
  stepTo(t) {
    if (this.info.mode !== "live") return Promise.reject(new Error("stepTo needs a live simulation"));
    this.paused = true;
    const done = new Promise((resolve) => this.waiters.push([t, resolve]));
    this.send({ type: "step_to", t });
    return done;
  }

  // The material ids of the newest frame (the stream carries no tags; coloured by speed or
  // temperature, its high bits are shades).
  async readCells() {
    return this.cells.map((c) => c & MATERIAL_MASK);
  }
}

// cells[offset + i] ^= xor[i], four bytes at a time where the offset allows.
function xorInto(cells, offset, xor) {
  let i = 0;
  if (offset % 4 === 0 && xor.byteOffset % 4 === 0) {
    const words = xor.length >> 2;
    const target = new Uint32Array(cells.buffer, cells.byteOffset + offset, words);
    const source = new Uint32Array(xor.buffer, xor.byteOffset, words);
    for (let w = 0; w < words; w++) target[w] ^= source[w];
    i = words << 2;
  }
  for (; i < xor.length; i++) cells[offset + i] ^= xor[i];
}
