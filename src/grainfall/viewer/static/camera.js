// The orbiting camera: azimuth and elevation in degrees about a target (the grid's centre
// unless panned), at a distance that first frames the whole grid.

const HALF_FOV = 20 * Math.PI / 180;

export class Camera {
  constructor() {
    this.azimuth = 35;
    this.elevation = 28;
    this.distance = null;
    this.target = null;
  }

  // {eye, forward, right, up, tanHalf} for a grid of dims [nx, ny, nz] on `canvas`.
  frame(dims, canvas) {
    const [nx, ny, nz] = dims;
    const target = this.target || [nx / 2, ny / 2, nz / 2];
    const az = this.azimuth * Math.PI / 180, el = this.elevation * Math.PI / 180;
    const back = [-Math.sin(az) * Math.cos(el), -Math.cos(az) * Math.cos(el), Math.sin(el)];
    if (this.distance === null) {
      const radius = 0.5 * Math.hypot(nx, ny, nz);
      const half = Math.min(HALF_FOV, Math.atan(Math.tan(HALF_FOV) * canvas.clientWidth / Math.max(1, canvas.clientHeight)));
      this.distance = 1.05 * radius / Math.sin(half);
    }
    const eye = target.map((t, i) => t + this.distance * back[i]);
    const forward = back.map((b) => -b);
    let right = [forward[1], -forward[0], 0];
    const len = Math.hypot(...right) || 1;
    right = right.map((r) => r / len);
    const up = [right[1] * forward[2] - right[2] * forward[1], right[2] * forward[0] - right[0] * forward[2],
      right[0] * forward[1] - right[1] * forward[0]];
    return { eye, forward, right, up, tanHalf: Math.tan(HALF_FOV) };
  }

  orbit(dx, dy) {
    this.azimuth += dx * 0.4;
    this.elevation = Math.max(-85, Math.min(85, this.elevation + dy * 0.4));
  }

  pan(dx, dy, dims, canvas) {
    const f = this.frame(dims, canvas);
    const k = this.distance * 0.0015;
    const [nx, ny, nz] = dims;
    const t = this.target || [nx / 2, ny / 2, nz / 2];
    this.target = t.map((c, i) => c - f.right[i] * dx * k + f.up[i] * dy * k);
  }

  zoom(delta) {
    this.distance *= Math.exp(delta * 0.001);
  }
}
