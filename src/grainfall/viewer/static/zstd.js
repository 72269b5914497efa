// Decodes the server's frames: single zstd frames of raw and RLE blocks only
// (grainfall/io/zstd.py). The header is magic 28 B5 2F FD, descriptor 0xE0 and an 8-byte
// content size; then 3-byte block headers (last | type << 1 | size << 3), each followed by
// size bytes (raw) or one byte (RLE).

export function decodeZstd(bytes) {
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

// The bytes of a gzip file (a bundle's .bin.gz), or the bytes themselves where a host has
// already undone the compression.
export async function gunzip(bytes) {
  if (bytes[0] !== 0x1f || bytes[1] !== 0x8b) return bytes;
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream("gzip"));
  return new Uint8Array(await new Response(stream).arrayBuffer());
}
