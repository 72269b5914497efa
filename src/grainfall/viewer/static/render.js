// Draws the grid with WebGL2: raycast.frag casts a ray per pixel through a 3D texture of the
// cells (a material id in each byte's low 3 bits, maybe a shade of speed or temperature in its
// high 5) and looks each byte's colour up in a palette of 256 (grainfall.render.palette,
// sent as the info's `colourings`). The resolution adapts to keep a frame under about 24 ms.

export async function loadShaders() {
  const [vertex, fragment] = await Promise.all(["raycast.vert", "raycast.frag"].map(async (name) => {
    const response = await fetch(name);
    if (!response.ok) throw new Error(`${name}: HTTP ${response.status}`);
    return response.text();
  }));
  return { vertex, fragment };
}

const UNIFORMS = ["u_cells", "u_dims", "u_palette", "u_eye", "u_forward", "u_right", "u_up", "u_light",
  "u_tan_half", "u_resolution"];
const LIGHT = [0.55 / 1.0403, -0.35 / 1.0403, 0.76 / 1.0403];

export class Renderer {
  constructor(canvas, shaders) {
    this.canvas = canvas;
    const gl = canvas.getContext("webgl2", { preserveDrawingBuffer: true, antialias: false });
    if (!gl) throw new Error("this browser has no WebGL2");
    this.gl = gl;
    this.scale = 1.0; // render resolution relative to the canvas' CSS size
    this.dims = null;
    this.cells = null;
    this.pending = null; // "all", or the runs of layers changed since the last upload
    this.lastMs = 0;
    this.pixel = new Uint8Array(4);
    const compile = (type, source) => {
      const shader = gl.createShader(type);
      gl.shaderSource(shader, source);
      gl.compileShader(shader);
      if (!gl.getShaderParameter(shader, gl.COMPILE_STATUS)) throw new Error(gl.getShaderInfoLog(shader));
      return shader;
    };
    this.program = gl.createProgram();
    gl.attachShader(this.program, compile(gl.VERTEX_SHADER, shaders.vertex));
    gl.attachShader(this.program, compile(gl.FRAGMENT_SHADER, shaders.fragment));
    gl.linkProgram(this.program);
    if (!gl.getProgramParameter(this.program, gl.LINK_STATUS)) throw new Error(gl.getProgramInfoLog(this.program));
    this.uniforms = Object.fromEntries(UNIFORMS.map((name) => [name, gl.getUniformLocation(this.program, name)]));
    this.texture = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_3D, this.texture);
    for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_3D, p, gl.NEAREST);
    this.paletteTexture = gl.createTexture();
    gl.bindTexture(gl.TEXTURE_2D, this.paletteTexture);
    for (const p of [gl.TEXTURE_MIN_FILTER, gl.TEXTURE_MAG_FILTER]) gl.texParameteri(gl.TEXTURE_2D, p, gl.NEAREST);
    gl.bindVertexArray(gl.createVertexArray());
  }

  // palette: the RGBA (0-255) of a cell by its whole byte, 256 x 4 numbers.
  setPalette(palette) {
    const gl = this.gl;
    gl.bindTexture(gl.TEXTURE_2D, this.paletteTexture);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    gl.texImage2D(gl.TEXTURE_2D, 0, gl.RGBA8, 256, 1, 0, gl.RGBA, gl.UNSIGNED_BYTE, new Uint8Array(palette));
  }

  // cells: Uint8Array (nz, ny, nx) of material ids; only the runs of layers [lo, hi) changed
  // since the last call, when given. The texture takes them at the next draw, so frames that
  // arrive faster than the page draws cost no upload.
  setCells(cells, dims, runs = null) {
    const same = this.dims && this.dims.every((d, i) => d === dims[i]);
    if (!same || !runs || this.pending === "all") {
      this.pending = "all";
    } else {
      this.pending = this.pending || [];
      this.pending.push(...runs);
    }
    this.cells = cells;
    this.dims = [...dims];
  }

  upload() {
    const gl = this.gl;
    const [nx, ny, nz] = this.dims;
    gl.bindTexture(gl.TEXTURE_3D, this.texture);
    gl.pixelStorei(gl.UNPACK_ALIGNMENT, 1);
    if (this.pending === "all") {
      gl.texImage3D(gl.TEXTURE_3D, 0, gl.R8UI, nx, ny, nz, 0, gl.RED_INTEGER, gl.UNSIGNED_BYTE, this.cells);
    } else {
      for (const [lo, hi] of mergeRuns(this.pending)) {
        gl.texSubImage3D(gl.TEXTURE_3D, 0, 0, 0, lo, nx, ny, hi - lo, gl.RED_INTEGER, gl.UNSIGNED_BYTE,
          this.cells.subarray(lo * nx * ny, hi * nx * ny));
      }
    }
    this.pending = null;
  }

  // frame: the camera's {eye, forward, right, up, tanHalf} (camera.js).
  draw(frame) {
    if (!this.dims) return;
    const gl = this.gl, u = this.uniforms, canvas = this.canvas;
    const start = performance.now();
    const w = Math.max(1, Math.round(canvas.clientWidth * devicePixelRatio * this.scale));
    const h = Math.max(1, Math.round(canvas.clientHeight * devicePixelRatio * this.scale));
    if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
    if (this.pending) this.upload();
    gl.viewport(0, 0, w, h);
    gl.useProgram(this.program);
    gl.activeTexture(gl.TEXTURE1);
    gl.bindTexture(gl.TEXTURE_2D, this.paletteTexture);
    gl.activeTexture(gl.TEXTURE0);
    gl.bindTexture(gl.TEXTURE_3D, this.texture);
    gl.uniform1i(u.u_cells, 0);
    gl.uniform1i(u.u_palette, 1);
    gl.uniform3i(u.u_dims, ...this.dims);
    gl.uniform3fv(u.u_eye, frame.eye);
    gl.uniform3fv(u.u_forward, frame.forward);
    gl.uniform3fv(u.u_right, frame.right);
    gl.uniform3fv(u.u_up, frame.up);
    gl.uniform3fv(u.u_light, LIGHT);
    gl.uniform1f(u.u_tan_half, frame.tanHalf);
    gl.uniform2f(u.u_resolution, w, h);
    gl.drawArrays(gl.TRIANGLES, 0, 3);
    // reading a pixel waits for the drawing (gl.finish need not): the time is the real cost
    gl.readPixels(0, 0, 1, 1, gl.RGBA, gl.UNSIGNED_BYTE, this.pixel);
    const ms = performance.now() - start;
    if (ms > 24 && this.scale > 0.2) this.scale = Math.max(0.2, this.scale * 0.8);
    else if (ms < 8 && this.scale < 1.0) this.scale = Math.min(1.0, this.scale * 1.1);
    this.lastMs = ms;
  }
}

// Runs of layers [lo, hi) sorted and joined where they overlap or touch.
function mergeRuns(runs) {
  const sorted = [...runs].sort((a, b) => a[0] - b[0]);
  const out = [];
  for (const [lo, hi] of sorted) {
    if (out.length && lo <= out.at(-1)[1]) out.at(-1)[1] = Math.max(out.at(-1)[1], hi);
    else out.push([lo, hi]);
  }
  return out;
}
