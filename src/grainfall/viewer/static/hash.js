// The counter-based hash of grainfall/core.py, in 32-bit integer arithmetic: every random
// choice of a step and of the levelling pass, so that the page draws exactly what the
// reference backend draws. The salts come from the bundle's "contract" (scene.json).

export function mix32(x) {
  x >>>= 0;
  x ^= x >>> 16;
  x = Math.imul(x, 0x7feb352d) >>> 0;
  x ^= x >>> 15;
  x = Math.imul(x, 0x846ca68b) >>> 0;
  x ^= x >>> 16;
  return x >>> 0;
}

export function stepKey(t, seed, contract) {
  return mix32(mix32((seed ^ contract.golden) >>> 0) ^ (t >>> 0));
}

export function levelKey(t, seed, contract) {
  return mix32(stepKey(t, seed, contract) ^ contract.level_salt);
}

export function slideKey(t, seed, contract) {
  return mix32(stepKey(t, seed, contract) ^ contract.slide_salt);
}

export function cellHash(z, y, x, key) {
  return mix32(mix32(mix32((key ^ z) >>> 0) ^ y) ^ x);
}

export function jetBits(h) {
  return mix32(h) & 0xffff;
}
