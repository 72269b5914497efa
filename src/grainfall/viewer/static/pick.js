// Which cell is under the pointer: the ray caster's walk through the grid, on the CPU.

// {cell: [x, y, z], normal} of the first non-void cell along the ray through (clientX,
// clientY), the floor under the grid (z = -1) where the ray meets nothing, or null.
export function pick(frame, rect, cells, dims, clientX, clientY) {
  const x = (clientX - rect.left) / rect.width, y = (clientY - rect.top) / rect.height;
  const aspect = rect.width / rect.height;
  const u = (2 * x - 1) * frame.tanHalf * aspect, v = (1 - 2 * y) * frame.tanHalf;
  let d = frame.forward.map((fw, i) => fw + frame.right[i] * u + frame.up[i] * v);
  const len = Math.hypot(...d);
  d = d.map((c) => c / len);
  const eye = frame.eye;
  const [nx, ny, nz] = dims;
  let tIn = 0, tOut = Infinity, axisIn = -1;
  for (let a = 0; a < 3; a++) {
    if (Math.abs(d[a]) < 1e-12) { if (eye[a] < 0 || eye[a] > dims[a]) return null; continue; }
    let ta = (0 - eye[a]) / d[a], tb = (dims[a] - eye[a]) / d[a];
    if (ta > tb) [ta, tb] = [tb, ta];
    if (ta > tIn) { tIn = ta; axisIn = a; }
    tOut = Math.min(tOut, tb);
  }
  if (tIn < tOut) {
    const p = eye.map((e, i) => e + d[i] * (tIn + 1e-4));
    const c = p.map((q, i) => Math.min(dims[i] - 1, Math.max(0, Math.floor(q))));
    const stp = d.map((q) => (q > 0 ? 1 : -1));
    const tm = c.map((ci, i) => (Math.abs(d[i]) < 1e-12 ? Infinity : (ci + (d[i] > 0 ? 1 : 0) - eye[i]) / d[i]));
    const delta = d.map((q) => (Math.abs(q) < 1e-12 ? Infinity : Math.abs(1 / q)));
    let normal = [0, 0, 0];
    if (axisIn >= 0) normal[axisIn] = -stp[axisIn];
    for (let i = 0; i < nx + ny + nz + 3; i++) {
      if ((cells[(c[2] * ny + c[1]) * nx + c[0]] & 7) !== 0) return { cell: c, normal };
      let a = 0;
      if (tm[1] < tm[a]) a = 1;
      if (tm[2] < tm[a]) a = 2;
      tm[a] += delta[a];
      c[a] += stp[a];
      normal = [0, 0, 0];
      normal[a] = -stp[a];
      if (c[a] < 0 || c[a] >= dims[a]) break;
    }
  }
  if (d[2] < 0) { // the floor of the box
    const t = -eye[2] / d[2];
    const fx = Math.floor(eye[0] + d[0] * t), fy = Math.floor(eye[1] + d[1] * t);
    if (fx >= 0 && fx < nx && fy >= 0 && fy < ny) return { cell: [fx, fy, -1], normal: [0, 0, 1] };
  }
  return null;
}

// The cell a stroke at `hit` (from pick) is centred on: the cell beside the one hit for pour
// and solid, the cell hit for erase; null where that lies off the grid.
export function strokeCentre(hit, tool, dims) {
  if (!hit) return null;
  const centre = hit.cell.map((c, i) => (tool === "erase" ? c : c + hit.normal[i]));
  return centre.some((c, i) => c < 0 || c >= dims[i]) ? null : centre;
}
