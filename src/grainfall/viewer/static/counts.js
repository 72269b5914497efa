// Cells of each material, by name, as the server's stats count them (grainfall.Simulation.counts).
import { MATERIAL_MASK } from "./contract.js";

// cells: Uint8Array of cells (tags ignored); materials: [{id, name}, ...].
export function materialCounts(cells, materials) {
  const tally = new Float64Array(8);
  for (let i = 0; i < cells.length; i++) tally[cells[i] & MATERIAL_MASK] += 1;
  return Object.fromEntries(materials.map((m) => [m.name, tally[m.id]]));
}
