#version 300 es
// One ray per pixel through the 3D texture of cells (render.js), each byte's colour from the
// palette of 256 (a material in the low 3 bits); the camera and shading of grainfall/render.py.
precision highp float;
precision highp int;
precision highp usampler3D;
uniform usampler3D u_cells;
uniform ivec3 u_dims;
uniform sampler2D u_palette;
uniform vec3 u_eye, u_forward, u_right, u_up, u_light;
uniform float u_tan_half;
uniform vec2 u_resolution;
out vec4 out_color;

vec3 sky(vec3 d) { return mix(vec3(0.95, 0.96, 0.97), vec3(0.70, 0.80, 0.92), 0.5 * (d.z + 1.0)); }

void main() {
  vec2 ndc = (2.0 * gl_FragCoord.xy / u_resolution - 1.0);
  float aspect = u_resolution.x / u_resolution.y;
  vec3 d = normalize(u_forward + u_right * ndc.x * u_tan_half * aspect + u_up * ndc.y * u_tan_half);
  vec3 dims = vec3(u_dims);
  vec3 inv = 1.0 / d;
  vec3 t0 = (vec3(0.0) - u_eye) * inv, t1 = (dims - u_eye) * inv;
  vec3 tmin = min(t0, t1), tmax = max(t0, t1);
  float t_in = max(max(tmin.x, tmin.y), max(tmin.z, 0.0));
  float t_out = min(min(tmax.x, tmax.y), tmax.z);
  vec3 colour = vec3(0.0);
  float trans = 1.0;
  vec3 normal = vec3(0.0);
  bool hit = false;
  vec3 base = vec3(0.0);
  float t_hit = 0.0;
  if (t_in < t_out) {
    vec3 p = u_eye + d * (t_in + 1e-4);
    ivec3 c = clamp(ivec3(floor(p)), ivec3(0), u_dims - 1);
    ivec3 stp = ivec3(sign(d));
    vec3 delta = abs(inv);
    vec3 tm = (vec3(c) + step(0.0, d) - u_eye) * inv;
    // the face the ray entered the box through
    if (tmin.x >= tmin.y && tmin.x >= tmin.z) normal = vec3(-sign(d.x), 0.0, 0.0);
    else if (tmin.y >= tmin.z) normal = vec3(0.0, -sign(d.y), 0.0);
    else normal = vec3(0.0, 0.0, -sign(d.z));
    uint previous = 0u;
    float t = t_in;
    int limit = u_dims.x + u_dims.y + u_dims.z + 3;
    for (int i = 0; i < 8192; i++) {
      if (i >= limit) break;
      uint cell = texelFetch(u_cells, c, 0).r;
      uint m = cell & 7u;
      vec4 pc = texelFetch(u_palette, ivec2(int(cell), 0), 0);
      if (pc.a >= 0.999) { hit = true; base = pc.rgb; t_hit = t; break; }
      if (pc.a > 0.0) {
        float w = pc.a * (m != previous ? 0.55 : 0.07);
        colour += trans * w * pc.rgb;
        trans *= 1.0 - w;
        if (trans < 0.02) break;
      }
      previous = m;
      if (tm.x <= tm.y && tm.x <= tm.z) { t = tm.x; tm.x += delta.x; c.x += stp.x; normal = vec3(-float(stp.x), 0.0, 0.0); }
      else if (tm.y <= tm.z) { t = tm.y; tm.y += delta.y; c.y += stp.y; normal = vec3(0.0, -float(stp.y), 0.0); }
      else { t = tm.z; tm.z += delta.z; c.z += stp.z; normal = vec3(0.0, 0.0, -float(stp.z)); }
      if (any(lessThan(c, ivec3(0))) || any(greaterThanEqual(c, u_dims))) break;
    }
  }
  if (!hit && d.z < -1e-6 && trans > 0.02) {
    float tf = -u_eye.z / d.z;
    vec2 f = u_eye.xy + d.xy * tf;
    bool under = all(greaterThanEqual(f, vec2(0.0))) && all(lessThanEqual(f, dims.xy));
    base = vec3(under ? 0.72 : 0.86);
    normal = vec3(0.0, 0.0, 1.0);
    hit = true;
  }
  if (hit) {
    float lambert = max(0.0, dot(normal, u_light));
    float shade = 0.38 + 0.62 * lambert + 0.06 * normal.z;
    colour += trans * base * shade;
  } else {
    colour += trans * sky(d);
  }
  out_color = vec4(colour, 1.0);
}
