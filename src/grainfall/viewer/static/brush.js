// The brush: the JavaScript twin of grainfall/viewer/brush.py's brush_region and paint, so a
// stroke painted on the page changes the cells a stroke sent to the server would.
import { MATERIAL_MASK } from "./contract.js";

// The region [[z0, z1], [y0, y1], [x0, x1]] of a grid of dims [nx, ny, nz] around centre
// [x, y, z], and a function telling whether a cell (z, y, x) of it is within radius.
export function brushRegion(dims, centre, radius) {
  const [x, y, z] = centre;
  const [nx, ny, nz] = dims;
  const span = (c, n) => [Math.max(0, c - radius), Math.min(n, c + radius + 1)];
  const region = [span(z, nz), span(y, ny), span(x, nx)];
  const inside = (cz, cy, cx) => (cx - x) ** 2 + (cy - y) ** 2 + (cz - z) ** 2 <= radius * radius;
  return { region, inside };
}

// Apply a stroke to `block` (the cells of the region, C order) in place; the count changed.
// pour fills void cells with material, solid fills them with solid, erase voids all; ids:
// the void and solid ids of the bundle's contract.
export function paint(block, region, inside, tool, material, ids) {
  const [[z0, z1], [y0, y1], [x0, x1]] = region;
  let changed = 0, i = 0;
  for (let z = z0; z < z1; z++) {
    for (let y = y0; y < y1; y++) {
      for (let x = x0; x < x1; x++, i++) {
        if (!inside(z, y, x)) continue;
        const isVoid = (block[i] & MATERIAL_MASK) === ids.void;
        if (tool === "erase" ? !isVoid : isVoid) {
          block[i] = tool === "erase" ? ids.void : tool === "pour" ? material : ids.solid;
          changed += 1;
        }
      }
    }
  }
  return changed;
}
