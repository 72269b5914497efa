// The levelling pass of grainfall/backends/reference.py (its docstring is the specification),
// on the page's copy of the grid: each resting body of a fluid swaps its highest surface cells
// with its lowest exits, so that liquids find their level (gases, seen upside down, under
// ceilings). Bit for bit the reference's result: bodies are named by their first cell in C
// order (the order of scipy's labels), and ties break by the same cell hash and C order.
import { cellHash, jetBits, levelKey } from "./hash.js";

// Level every fluid of `scene.levelling` in `cells` (Uint8Array, (nz, ny, nx)) in place after
// step t; returns the layers [lo, hi) that changed, or null when none did.
export function level(cells, dims, scene, t) {
  const key = levelKey(t, scene.seed, scene.contract);
  let lo = Infinity, hi = -Infinity;
  for (const fluid of scene.levelling) {
    const moved = levelFluid(cells, dims, fluid, key, scene.contract);
    if (moved) { lo = Math.min(lo, moved[0]); hi = Math.max(hi, moved[1]); }
  }
  return lo <= hi ? [lo, hi] : null;
}

function levelFluid(cells, [nx, ny, nz], fluid, key, contract) {
  const layer = nx * ny, n = layer * nz;
  // view index v = (z * ny + y) * nx + x with z counted downwards for a gas
  const real = fluid.rises ? (v) => (nz - 1 - Math.floor(v / layer)) * layer + (v % layer) : (v) => v;
  const material = new Uint8Array(n);
  let any = false;
  for (let v = 0; v < n; v++) {
    const m = cells[real(v)] & 7;
    material[v] = m;
    any ||= m === fluid.material;
  }
  if (!any) return null;
  const displaces = fluid.displaces;
  const isBody = (v) => material[v] === fluid.material;
  const isOpen = (v) => displaces[material[v]];

  // bodies: union-find over face neighbours, each root the body's first cell in C order
  const parent = new Int32Array(n).fill(-1);
  const find = (v) => {
    while (parent[v] !== v) { parent[v] = parent[parent[v]]; v = parent[v]; }
    return v;
  };
  const union = (a, b) => {
    const ra = find(a), rb = find(b);
    if (ra < rb) parent[rb] = ra; else if (rb < ra) parent[ra] = rb;
  };
  for (let v = 0; v < n; v++) {
    if (!isBody(v)) continue;
    parent[v] = v;
    const x = v % nx, y = Math.floor(v / nx) % ny, z = Math.floor(v / layer);
    if (x > 0 && isBody(v - 1)) union(v, v - 1);
    if (y > 0 && isBody(v - nx)) union(v, v - nx);
    if (z > 0 && isBody(v - layer)) union(v, v - layer);
  }
  const resting = new Uint8Array(n);
  for (let v = 0; v < n; v++) {
    if (!isBody(v)) continue;
    const below = v - layer;
    if (v < layer || !(isBody(below) || isOpen(below))) resting[find(v)] = 1;
  }

  // sources (free surface cells) and exits (open cells beside a body, of the first body)
  const sources = new Map(), exits = new Map(); // body -> [view index, ...]
  const add = (map, body, v) => { const list = map.get(body); if (list) list.push(v); else map.set(body, [v]); };
  for (let v = 0; v < n; v++) {
    const x = v % nx, y = Math.floor(v / nx) % ny, z = Math.floor(v / layer);
    if (isBody(v)) {
      const root = find(v);
      if (z + 1 < nz && isOpen(v + layer) && resting[root]) add(sources, root, v);
      continue;
    }
    if (!isOpen(v)) continue;
    let nearest = n;
    const near = (u) => { if (isBody(u)) nearest = Math.min(nearest, find(u)); };
    if (x > 0) near(v - 1);
    if (x + 1 < nx) near(v + 1);
    if (y > 0) near(v - nx);
    if (y + 1 < ny) near(v + nx);
    if (z > 0) near(v - layer);
    if (z + 1 < nz) near(v + layer);
    if (nearest < n && resting[nearest]) add(exits, nearest, v);
  }

  const hashOf = (v) => cellHash(Math.floor(v / layer), Math.floor(v / nx) % ny, v % nx, key);
  const order = (list, highestFirst) => {
    const keyed = list.map((v) => ({ v, z: Math.floor(v / layer), h: hashOf(v) }));
    keyed.sort((a, b) => (highestFirst ? b.z - a.z : a.z - b.z) || a.h - b.h || a.v - b.v);
    return keyed;
  };
  const swaps = [];
  for (const [body, list] of sources) {
    const out = exits.get(body);
    if (!out) continue;
    const src = order(list, true), dst = order(out, false);
    for (let i = 0; i < Math.min(src.length, dst.length); i++) {
      const a = src[i], b = dst[i];
      if (a.z <= b.z) continue;
      const overOpen = b.z > 0 && isOpen(b.v - layer);
      const drop = Math.min(a.z - b.z, contract.jet_head);
      if (!overOpen || jetBits(b.h) < contract.jet_accept[drop]) swaps.push(real(a.v), real(b.v));
    }
  }
  if (!swaps.length) return null;
  let lo = nz, hi = 0;
  for (let i = 0; i < swaps.length; i += 2) {
    const a = swaps[i], b = swaps[i + 1];
    const held = cells[a];
    cells[a] = cells[b];
    cells[b] = held;
    for (const c of [a, b]) { const z = Math.floor(c / layer); lo = Math.min(lo, z); hi = Math.max(hi, z + 1); }
  }
  return [lo, hi];
}
