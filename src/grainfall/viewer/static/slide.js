// The sliding pass of grainfall/backends/sliding.py (its docstring is the specification): the
// surface grains of each material with an angle of repose slide down slopes steeper than it.
// The same steps as that module's numba kernel, so the page's grid equals the reference's.
import { cellHash, slideKey } from "./hash.js";

const RUN_CAP = 255;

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
  // per cell, the run of open cells from it down (at most RUN_CAP)
  const run = new Uint8Array(cells.length);
  for (let c = 0; c < layer; c++) {
    let below = 0;
    for (let z = 0; z < nz; z++) {
      below = open(z * layer + c) ? Math.min(below + 1, RUN_CAP) : 0;
      run[z * layer + c] = below;
    }
  }
  const moves = []; // [target, hash, grain]
  const steepness = new Float64Array(directions.length), landings = new Int32Array(directions.length);
  for (let z = 1; z < nz; z++) {
    for (let y = 0; y < ny; y++) {
      for (let x = 0; x < nx; x++) {
        const i = (z * ny + y) * nx + x;
        // only a resting grain: one over an open cell falls in the block steps instead
        if ((cells[i] & 7) !== sliding.material || open(i - layer)) continue;
        let best = -1;
        for (let d = 0; d < directions.length; d++) {
          const [dy, dx] = directions[d];
          let steep = -1, clear = true, landing = -1;
          for (let k = 1; k <= reach; k++) {
            const cy = y + k * dy, cx = x + k * dx;
            const inside = cy >= 0 && cy < ny && cx >= 0 && cx < nx;
            const column = (cy * nx + cx);
            const depth = inside ? run[z * layer + column] : 0;
            const limit = limits[d][k - 1];
            if (depth > limit) steep = Math.max(steep, (limit + 1) / (k * steps[d]));
            clear = clear && inside && open(z * layer + column);
            if (landing < 0 && clear && open((z - 1) * layer + column)) landing = k;
          }
          steepness[d] = landing >= 0 ? steep : -1;
          landings[d] = landing;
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
