// The sliding pass of grainfall/backends/sliding.py (its docstring is the specification): the
// resting grains of each material with an angle of repose slide down slopes steeper than it.
// The same steps as that module's numba kernel, so the page's grid equals the reference's.
import { cellHash, slideKey } from "./hash.js";

// Slide every material of `scene.sliding` in `cells` (Uint8Array, (nz, ny, nx)) in place after
// step t; returns the layers [lo, hi) that changed, or null when none did.
export function slide(cells, dims, scene, t) {
  const contract = scene.contract;
  const key = slideKey(t, scene.seed, contract);
  let lo = Infinity, hi = -Infinity;
  for (const sliding of scene.sliding) {
    const moved = slideMaterial(cells, dims, sliding, key, contract);
    if (moved) { lo = Math.min(lo, moved[0]); hi = Math.max(hi, moved[1]); }
  }
  return lo <= hi ? [lo, hi] : null;
}

function slideMaterial(cells, [nx, ny, nz], sliding, key, contract) {
  const layer = nx * ny;
  const enters = sliding.enters, limits = sliding.limits;
  const directions = contract.slide_directions, steps = contract.slide_steps;
  const reach = limits[0].length;
  const open = (i) => enters[cells[i] & 7];
  // the ratio of each direction's distances, and the distances from the steepest (stably)
  const ratios = limits.map((row, d) => row.map((limit, j) => (limit + 1) / ((j + 1) * steps[d])));
  const bySteepness = ratios.map((row) =>
    row.map((_, j) => j).sort((a, b) => row[b] - row[a] || a - b));
  // column (y, x) open from layer z down through more than `limit` cells (the floor is not)
  const deeper = (z, column, limit) => {
    for (let i = 0; i <= limit; i++) {
      if (z - i < 0 || !open((z - i) * layer + column)) return false;
    }
    return true;
  };
  const moves = []; // [target, hash, grain]
  const steepness = new Float64Array(directions.length), landings = new Int32Array(directions.length);
  for (let z = 1; z < nz; z++) {
    for (let y = 0; y < ny; y++) {
      for (let x = 0; x < nx; x++) {
        const i = (z * ny + y) * nx + x;
        // only a resting grain: one over an open cell falls in the block steps instead
        if ((cells[i] & 7) !== sliding.material || open(i - layer)) continue;
        let beside = false; // a grain slides only past an open neighbour
        for (const [dy, dx] of directions) {
          const cy = y + dy, cx = x + dx;
          if (cy >= 0 && cy < ny && cx >= 0 && cx < nx && open(z * layer + cy * nx + cx)) {
            beside = true;
            break;
          }
        }
        if (!beside) continue;
        let best = -1;
        for (let d = 0; d < directions.length; d++) {
          const [dy, dx] = directions[d];
          steepness[d] = -1;
          landings[d] = -1;
          if (ratios[d][bySteepness[d][0]] < best) continue; // it cannot tie the best so far
          for (let k = 1; k <= reach; k++) {
            const cy = y + k * dy, cx = x + k * dx;
            if (cy < 0 || cy >= ny || cx < 0 || cx >= nx || !open(z * layer + cy * nx + cx)) break;
            if (open((z - 1) * layer + cy * nx + cx)) {
              landings[d] = k;
              break;
            }
          }
          if (landings[d] < 0) continue;
          for (const j of bySteepness[d]) {
            if (ratios[d][j] < best) break;
            const k = j + 1, cy = y + k * dy, cx = x + k * dx;
            if (cy >= 0 && cy < ny && cx >= 0 && cx < nx && deeper(z, cy * nx + cx, limits[d][j])) {
              steepness[d] = ratios[d][j];
              break;
            }
          }
          best = Math.max(best, steepness[d]);
        }
        if (best < 0) continue;
        let tied = 0;
        for (let d = 0; d < directions.length; d++) tied += steepness[d] === best ? 1 : 0;
        const h = cellHash(z, y, x, key);
        let pick = h % tied;
        for (let d = 0; d < directions.length; d++) {
          if (steepness[d] !== best) continue;
          if (pick-- === 0) {
            const [dy, dx] = directions[d];
            const target = ((z - 1) * ny + y + landings[d] * dy) * nx + x + landings[d] * dx;
            moves.push([target, h, i]);
            break;
          }
        }
      }
    }
  }
  // a grain waits when it or its target rests on a grain that would move too
  const leaving = new Set(moves.map((move) => move[2]));
  const standing = moves.filter((move) => !leaving.has(move[0] - layer) && !leaving.has(move[2] - layer));
  if (!standing.length) return null;
  // of the grains with one target, the lowest hash (then the first grain) moves
  standing.sort((a, b) => a[0] - b[0] || a[1] - b[1] || a[2] - b[2]);
  let lo = nz, hi = 0;
  for (let m = 0; m < standing.length; m++) {
    if (m > 0 && standing[m][0] === standing[m - 1][0]) continue;
    const [target, , grain] = standing[m];
    const held = cells[grain];
    cells[grain] = cells[target];
    cells[target] = held;
    lo = Math.min(lo, Math.floor(target / layer));
    hi = Math.max(hi, Math.floor(grain / layer) + 1);
  }
  return [lo, hi];
}
