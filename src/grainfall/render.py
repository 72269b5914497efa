"""Pictures of grids: a shaded perspective view, written as PNG images and MP4 videos.

The renderer is a voxel ray caster written here in numba rather than a rendering library:
the libraries that draw voxels well (pyrender, moderngl, VTK, pygfx) need an OpenGL or GPU
context, which headless CI machines lack, and their images change with the driver. A ray
caster on the CPU runs anywhere and gives the same image for the same input, so images can
be tested against golden files.

Each pixel's ray walks the grid cell by cell (3D DDA), jumping over empty 4x4x4 bricks. Opaque
materials stop it and are lit by a directional light with a shadow ray and an ambient term;
translucent ones (colour alpha below 255: water, gas) tint what lies behind them; the floor
below the grid takes shadows too. A cell's colour is looked up by its whole byte (a palette of
256: the material in the low 3 bits), so that the same kernel draws a cell's material or, with
momentum, its speed (:func:`image`'s ``speed``), or with heat its temperature.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numba
import numpy as np

from .core import FALL_AGE_MAX, MATERIAL_MASK, fall_state
from .errors import InputError
from .materials import MaterialTable, default
from .rules import heat_of

BRICK = 4
_LIGHT = np.array([0.55, -0.35, 0.76])  # toward the light: from the front right, above
_LIGHT = _LIGHT / np.linalg.norm(_LIGHT)
_SKY_TOP = np.array([0.70, 0.80, 0.92])
_SKY_BOTTOM = np.array([0.95, 0.96, 0.97])
#: A cell falling at the lattice's top speed (one cell per step) is drawn in this colour; one
#: slower in a blend of it and its material's colour, by its speed.
FAST = (0.93, 0.16, 0.10)
#: Speeds are drawn in this many shades (the high 5 bits of a cell's palette index).
_SHADES = 32
#: Temperatures are drawn from :data:`COLD` at the first of these (degrees Celsius) through
#: :data:`MILD` at the second to :data:`HOT` at the third, in 32 shades, over a quarter of
#: the material's own colour.
TEMPERATURE_SCALE = (-40.0, 20.0, 240.0)
COLD, MILD, HOT = (0.15, 0.35, 0.95), (0.92, 0.92, 0.88), (0.95, 0.20, 0.05)


@dataclass(frozen=True)
class Camera:
    """An orbit camera looking at ``target`` (the grid's centre if None).

    Attributes:
        azimuth: degrees around the vertical axis, 0 looking along +y.
        elevation: degrees above the horizontal.
        distance: from the target in cells; None frames the whole grid.
        fov: vertical field of view in degrees.
        target: ``(x, y, z)`` in cells.
    """

    azimuth: float = 35.0
    elevation: float = 28.0
    distance: float | None = None
    fov: float = 40.0
    target: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        numbers = [self.azimuth, self.elevation, self.fov]
        numbers += [self.distance or 1.0, *(self.target or ())]
        if not all(math.isfinite(v) for v in numbers):
            raise InputError(f"camera values must be finite numbers, got {self}")
        if not 1.0 <= self.fov <= 170.0:
            raise InputError(f"camera fov must be in [1, 170] degrees, got {self.fov}")
        if not -89.9 <= self.elevation <= 89.9:
            raise InputError(f"camera elevation must be in [-89.9, 89.9], got {self.elevation}")
        if self.distance is not None and self.distance <= 0:
            raise InputError(f"camera distance must be > 0, got {self.distance}")

    def frame(self, shape: tuple[int, int, int], aspect: float):
        """``(eye, forward, right, up)`` for a grid of ``shape`` (nz, ny, nx), as float64."""
        nz, ny, nx = shape
        target = np.array(self.target if self.target else (nx / 2, ny / 2, nz / 2), float)
        az, el = math.radians(self.azimuth), math.radians(self.elevation)
        back = np.array([-math.sin(az) * math.cos(el), -math.cos(az) * math.cos(el), math.sin(el)])
        distance = self.distance
        if distance is None:  # fit the grid's bounding sphere in the narrower field of view
            radius = 0.5 * math.sqrt(nx * nx + ny * ny + nz * nz)
            half = math.radians(self.fov) / 2
            half = min(half, math.atan(math.tan(half) * aspect))
            distance = 1.05 * radius / math.sin(half)
        eye = target + distance * back
        forward = -back
        right = np.cross(forward, [0.0, 0.0, 1.0])
        right /= np.linalg.norm(right)
        up = np.cross(right, forward)
        return eye, forward, right, up


def image(
    cells: np.ndarray,
    materials: MaterialTable | None = None,
    camera: Camera | None = None,
    size: tuple[int, int] = (640, 480),
    speed: np.ndarray | None = None,
    temperature: np.ndarray | None = None,
) -> np.ndarray:
    """Render ``cells`` (``uint8``, ``(nz, ny, nx)``): an ``(H, W, 3)`` uint8 image of ``size``
    ``(W, H)``, each material in its colour.

    ``speed``: the cells' aux bytes (a table with momentum: ``Simulation.aux``, ``Run.aux``;
    ``uint8``, the cells' shape); each cell is then drawn by its fall's speed, from its
    material's colour at rest to :data:`FAST` at one cell per step (in 32 shades).
    ``temperature``: the cells' temperatures in degrees Celsius (a table with heat:
    ``Simulation.temperature``, ``Heat.degrees``; ``float``, the cells' shape, NaN where a cell
    has none); each cell that has one is then drawn by it (:data:`TEMPERATURE_SCALE`).
    """
    table = default() if materials is None else materials
    camera = Camera() if camera is None else camera
    width, height = size
    if width < 1 or height < 1:
        raise InputError(f"image size must be positive, got {size}")
    cells = np.ascontiguousarray(cells)
    if speed is not None and not (
        isinstance(speed, np.ndarray) and speed.dtype == np.uint8 and speed.shape == cells.shape
    ):
        raise InputError(
            f"speed must be the cells' aux bytes, uint8 of shape {cells.shape}, got "
            f"{getattr(speed, 'dtype', type(speed).__name__)} {getattr(speed, 'shape', '')}"
        )
    if temperature is not None and not (
        isinstance(temperature, np.ndarray)
        and temperature.dtype.kind == "f"
        and temperature.shape == cells.shape
    ):
        raise InputError(
            f"temperature must be the cells' degrees, floats of shape {cells.shape}, got "
            f"{getattr(temperature, 'dtype', type(temperature).__name__)} "
            f"{getattr(temperature, 'shape', '')}"
        )
    if speed is not None and temperature is not None:
        raise InputError("a picture is coloured by speed or by temperature, not both")
    by = "speed" if speed is not None else "temperature" if temperature is not None else None
    rgba = palette(table, by)
    if speed is not None:
        cells = ((cells & MATERIAL_MASK) | (speed_shades(speed) << 3)).astype(np.uint8)
    if temperature is not None:
        cells = ((cells & MATERIAL_MASK) | (temperature_shades(temperature) << 3)).astype(np.uint8)
    eye, forward, right, up = camera.frame(cells.shape, width / height)
    bricks = occupied_bricks(cells)
    out = np.empty((height, width, 3), dtype=np.uint8)
    tan_half = math.tan(math.radians(camera.fov) / 2)
    _render(cells, bricks, rgba, eye, forward, right, up, tan_half, _LIGHT, _SKY_TOP,
            _SKY_BOTTOM, out)  # fmt: skip
    return out


#: What a picture or the viewer may colour cells by: their material, their fall's speed (a
#: table with momentum) or their temperature (a table with heat).
COLOURINGS = ("material", "speed", "temperature")


def colourings(materials: MaterialTable) -> tuple[str, ...]:
    """The :data:`COLOURINGS` that ``materials`` can show."""
    return tuple(
        by for by in COLOURINGS
        if by == "material" or (by == "speed" and materials.momentum)
        or (by == "temperature" and materials.has_heat)
    )  # fmt: skip


def palette(materials: MaterialTable, by: str | None = None) -> np.ndarray:
    """The colour of a cell by its whole byte: ``float64``, ``(256, 4)`` RGBA in 0..1, its
    material in the low 3 bits; ``by`` "speed" or "temperature": a shade of it (0..31) in the
    high 5 bits, blended over the material's colour (a translucent material that holds heat
    drawn more opaque); None or "material": the material's colour whatever the high bits."""
    colours = np.zeros((8, 4), dtype=np.float64)
    for i, m in enumerate(materials):
        colours[i] = np.array(m.color, float) / 255.0
    colours[0, 3] = 0.0  # the void is never drawn
    byte = np.arange(256)
    rgba = colours[byte & MATERIAL_MASK]  # tags drawn as their cell
    if by == "speed":
        shade = (byte >> 3) / (_SHADES - 1)
        rgba[:, :3] += shade[:, None] * (np.array(FAST) - rgba[:, :3])
    elif by == "temperature":
        heated = np.array([m.has_heat for m in materials] + [False] * (8 - len(materials)))
        hot = heated[byte & MATERIAL_MASK]
        own, scale = rgba[:, :3].copy(), temperature_colours()[byte >> 3]
        rgba[:, :3] = np.where(hot[:, None], 0.25 * own + 0.75 * scale, own)
        opaque = hot & (byte & MATERIAL_MASK != 0)
        rgba[:, 3] = np.where(opaque, np.maximum(rgba[:, 3], 0.75), rgba[:, 3])
    return rgba


def speed_shades(aux: np.ndarray) -> np.ndarray:
    """The shade (``uint8``, 0..31, ``aux``'s shape) of each fall in ``aux`` (aux bytes of a
    table with momentum): its age, from at rest to :data:`~grainfall.core.FALL_AGE_MAX`."""
    age, _ = fall_state(np.asarray(aux).astype(np.int64))
    return ((age * (_SHADES - 1) + FALL_AGE_MAX // 2) // FALL_AGE_MAX).astype(np.uint8)


def temperature_shades(degrees: np.ndarray) -> np.ndarray:
    """The shade (``uint8``, 0..31, ``degrees``' shape) of each temperature in degrees Celsius
    on :data:`TEMPERATURE_SCALE` (NaN, no temperature: the coldest)."""
    cold, _, hot = TEMPERATURE_SCALE
    level = np.clip((np.nan_to_num(degrees, nan=cold) - cold) / (hot - cold), 0, 1)
    return np.round(level * (_SHADES - 1)).astype(np.uint8)


def shade_table(materials: MaterialTable, by: str) -> np.ndarray:
    """The shade of a cell of material ``m`` with aux byte ``e`` coloured ``by`` "speed" or
    "temperature": ``uint8``, ``(8, 256)`` (what the viewer's page looks shades up in)."""
    e = np.broadcast_to(np.arange(256, dtype=np.uint8), (8, 256))
    if by == "speed":
        return speed_shades(e)
    heat = heat_of(materials)
    m = np.broadcast_to(np.arange(8, dtype=np.uint8)[:, None], (8, 256))
    return temperature_shades(heat.degrees(m, e))


def temperature_colours() -> np.ndarray:
    """The colour of each of the 32 shades of temperature: ``float64``, ``(32, 3)``."""
    cold, mild, hot = TEMPERATURE_SCALE
    degrees = cold + (hot - cold) * np.arange(_SHADES) / (_SHADES - 1)
    below = np.clip((degrees - cold) / (mild - cold), 0, 1)[:, None]
    above = np.clip((degrees - mild) / (hot - mild), 0, 1)[:, None]
    warm = np.array(MILD) + above * (np.array(HOT) - np.array(MILD))
    return np.where(degrees[:, None] <= mild, np.array(COLD) + below * (np.array(MILD) -
                    np.array(COLD)), warm)  # fmt: skip


def occupied_bricks(cells: np.ndarray) -> np.ndarray:
    """``bool`` array: whether each 4x4x4 brick holds any non-void cell."""
    pad = [(0, -n % BRICK) for n in cells.shape]
    solid = np.pad((cells & MATERIAL_MASK) != 0, pad)
    bz, by, bx = (s // BRICK for s in solid.shape)
    return solid.reshape(bz, BRICK, by, BRICK, bx, BRICK).any(axis=(1, 3, 5))


@numba.njit(cache=True, inline="always")
def _box_hit(o0, o1, o2, d0, d1, d2, nx, ny, nz):
    """Entry and exit distances of a ray through the box [0, n] (entry > exit: a miss)."""
    t_in, t_out = -1e30, 1e30
    for a in range(3):
        o = o0 if a == 0 else (o1 if a == 1 else o2)
        d = d0 if a == 0 else (d1 if a == 1 else d2)
        n = nx if a == 0 else (ny if a == 1 else nz)
        if abs(d) < 1e-12:
            if o < 0.0 or o > n:
                return 1.0, 0.0
            continue
        ta, tb = (0.0 - o) / d, (n - o) / d
        if ta > tb:
            ta, tb = tb, ta
        t_in = max(t_in, ta)
        t_out = min(t_out, tb)
    return t_in, t_out


@numba.njit(cache=True)
def _march(cells, bricks, rgba, o0, o1, o2, d0, d1, d2, shadow):
    """Walk the ray ``o + t d`` from ``t = 0``.

    For a primary ray returns ``(r, g, b, transmittance, t_hit, axis, cell)`` with the
    colour gathered from translucent cells; it stops at the first opaque cell (``cell`` >= 0,
    its byte, the index of its colour in ``rgba``, entered through a face across ``axis``) or
    when it leaves the grid (``cell`` -1). For a shadow ray only the transmittance matters.
    """
    nz, ny, nx = cells.shape
    t_in, t_out = _box_hit(o0, o1, o2, d0, d1, d2, nx, ny, nz)
    r = g = b = 0.0
    trans = 1.0
    if t_in > t_out or t_out <= 0.0:
        return r, g, b, trans, 0.0, -1, -1
    t = max(t_in, 0.0)
    axis = -1
    if t_in > 0.0:  # entering the box: through the face of the largest entry distance
        best = -1e30
        for a in range(3):
            d = d0 if a == 0 else (d1 if a == 1 else d2)
            o = o0 if a == 0 else (o1 if a == 1 else o2)
            n = nx if a == 0 else (ny if a == 1 else nz)
            if abs(d) > 1e-12:
                ta = ((0.0 if d > 0 else n) - o) / d
                if ta > best:
                    best, axis = ta, a
    s0, s1, s2 = (1 if d0 > 0 else -1), (1 if d1 > 0 else -1), (1 if d2 > 0 else -1)
    td0 = abs(1.0 / d0) if abs(d0) > 1e-12 else 1e30
    td1 = abs(1.0 / d1) if abs(d1) > 1e-12 else 1e30
    td2 = abs(1.0 / d2) if abs(d2) > 1e-12 else 1e30
    previous = 0
    while t < t_out - 1e-9:
        # the cell the ray is in just past t
        e = t + 1e-7
        c0 = min(max(math.floor(o0 + d0 * e), 0), nx - 1)
        c1 = min(max(math.floor(o1 + d1 * e), 0), ny - 1)
        c2 = min(max(math.floor(o2 + d2 * e), 0), nz - 1)
        b0, b1, b2 = c0 // BRICK, c1 // BRICK, c2 // BRICK
        if not bricks[b2, b1, b0]:  # jump to where the ray leaves this empty brick
            t_next, axis = 1e30, 0
            for a in range(3):
                d = d0 if a == 0 else (d1 if a == 1 else d2)
                o = o0 if a == 0 else (o1 if a == 1 else o2)
                lo = (b0 if a == 0 else (b1 if a == 1 else b2)) * BRICK
                if d > 1e-12:
                    ta = (lo + BRICK - o) / d
                elif d < -1e-12:
                    ta = (lo - o) / d
                else:
                    continue
                if ta < t_next:
                    t_next, axis = ta, a
            t = max(t_next, t + 1e-7)
            previous = 0
            continue
        # a DDA over the cells of this brick
        tm0 = ((c0 + (1 if d0 > 0 else 0)) - o0) / d0 if abs(d0) > 1e-12 else 1e30
        tm1 = ((c1 + (1 if d1 > 0 else 0)) - o1) / d1 if abs(d1) > 1e-12 else 1e30
        tm2 = ((c2 + (1 if d2 > 0 else 0)) - o2) / d2 if abs(d2) > 1e-12 else 1e30
        while True:
            c = cells[c2, c1, c0]  # the palette index; its material in the low 3 bits
            m = c & 7
            alpha = rgba[c, 3]
            if alpha >= 0.999:
                return r, g, b, trans, t, axis, c
            if alpha > 0.0:
                # a translucent surface tints strongly, its inside a little per cell
                weight = alpha * (0.55 if m != previous else 0.07)
                if not shadow:
                    r += trans * weight * rgba[c, 0]
                    g += trans * weight * rgba[c, 1]
                    b += trans * weight * rgba[c, 2]
                trans *= 1.0 - weight
                if trans < 0.02:
                    return r, g, b, trans, t, axis, -1
            previous = m
            if tm0 <= tm1 and tm0 <= tm2:
                t, axis = tm0, 0
                tm0 += td0
                c0 += s0
                if c0 < 0 or c0 >= nx:
                    return r, g, b, trans, t, axis, -1
            elif tm1 <= tm2:
                t, axis = tm1, 1
                tm1 += td1
                c1 += s1
                if c1 < 0 or c1 >= ny:
                    return r, g, b, trans, t, axis, -1
            else:
                t, axis = tm2, 2
                tm2 += td2
                c2 += s2
                if c2 < 0 or c2 >= nz:
                    return r, g, b, trans, t, axis, -1
            if c0 // BRICK != b0 or c1 // BRICK != b1 or c2 // BRICK != b2:
                break  # back to the brick level
    return r, g, b, trans, t, axis, -1


@numba.njit(cache=True)
def _shade(cells, bricks, rgba, o0, o1, o2, d0, d1, d2, light, sky_top, sky_bottom):
    """Colour ``(r, g, b)`` in [0, 1] seen along the ray ``o + t d``."""
    ny, nx = cells.shape[1], cells.shape[2]
    r, g, b, trans, t, axis, c = _march(cells, bricks, rgba, o0, o1, o2, d0, d1, d2, False)
    n0 = n1 = n2 = 0.0
    if c >= 0:
        base0, base1, base2 = rgba[c, 0], rgba[c, 1], rgba[c, 2]
        d = d0 if axis == 0 else (d1 if axis == 1 else d2)
        sign = -1.0 if d > 0 else 1.0
        if axis == 0:
            n0 = sign
        elif axis == 1:
            n1 = sign
        else:
            n2 = sign
    elif d2 < -1e-9 and trans > 0.02:  # the floor, z = 0, darker under the grid
        t = -o2 / d2
        fx, fy = o0 + d0 * t, o1 + d1 * t
        grey = 0.72 if 0.0 <= fx <= nx and 0.0 <= fy <= ny else 0.86
        base0, base1, base2 = grey, grey * 0.99, grey * 0.97
        n2 = 1.0
    else:
        v = 0.5 * (d2 + 1.0)
        return (
            r + trans * (sky_bottom[0] + (sky_top[0] - sky_bottom[0]) * v),
            g + trans * (sky_bottom[1] + (sky_top[1] - sky_bottom[1]) * v),
            b + trans * (sky_bottom[2] + (sky_top[2] - sky_bottom[2]) * v),
        )
    lambert = max(0.0, n0 * light[0] + n1 * light[1] + n2 * light[2])
    lit = 0.0
    if lambert > 0.0:
        p0, p1, p2 = o0 + d0 * t + n0 * 1e-4, o1 + d1 * t + n1 * 1e-4, o2 + d2 * t + n2 * 1e-4
        shadow = _march(cells, bricks, rgba, p0, p1, p2, light[0], light[1], light[2], True)
        lit = shadow[3] * lambert
    shade = 0.38 + 0.62 * lit + 0.06 * n2
    return r + trans * base0 * shade, g + trans * base1 * shade, b + trans * base2 * shade


@numba.njit(cache=True, parallel=True)
def _render(cells, bricks, rgba, eye, forward, right, up, tan_half, light, sky_top,
            sky_bottom, out):  # fmt: skip
    height, width = out.shape[0], out.shape[1]
    aspect = width / height
    for py in numba.prange(height):
        v = (1.0 - 2.0 * (py + 0.5) / height) * tan_half
        for px in range(width):
            u = (2.0 * (px + 0.5) / width - 1.0) * tan_half * aspect
            d0 = forward[0] + right[0] * u + up[0] * v
            d1 = forward[1] + right[1] * u + up[1] * v
            d2 = forward[2] + right[2] * u + up[2] * v
            norm = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            r, g, b = _shade(cells, bricks, rgba, eye[0], eye[1], eye[2], d0 / norm,
                             d1 / norm, d2 / norm, light, sky_top, sky_bottom)  # fmt: skip
            out[py, px, 0] = min(255, max(0, int(r * 255.0 + 0.5)))
            out[py, px, 1] = min(255, max(0, int(g * 255.0 + 0.5)))
            out[py, px, 2] = min(255, max(0, int(b * 255.0 + 0.5)))


def save_png(pixels: np.ndarray, path: str | Path) -> None:
    """Write an (H, W, 3) uint8 image as PNG (a temporary file, then a rename)."""
    import imageio.v3 as iio

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    try:
        iio.imwrite(tmp, pixels, extension=".png")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)


def save_video(frames, path: str | Path, fps: int = 24, total: int | None = None) -> int:
    """Encode an iterable of (H, W, 3) uint8 images as H.264 MP4; returns the frame count.

    Frames are encoded as they come (the encoder runs in its own process, beside the
    renderer); the file appears only when complete. H.264 needs even sides: a frame of odd
    width or height gets its last column or row once more.
    """
    import imageio.v2 as imageio
    from tqdm import tqdm

    path = Path(path)
    tmp = path.with_name(f".{path.stem}.partial{path.suffix}")
    count = 0
    try:
        writer = imageio.get_writer(
            tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", quality=7,
            macro_block_size=1, ffmpeg_log_level="error",
        )  # fmt: skip
        with writer:
            for frame in tqdm(frames, total=total, unit="frame", desc=path.name, disable=None):
                h, w = frame.shape[:2]
                writer.append_data(np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge"))
                count += 1
        if count == 0:
            raise InputError(f"{path}: no frames to encode")
        if tmp.stat().st_size == 0:
            raise InputError(f"{path}: the video encoder wrote nothing")
        tmp.replace(path)
    finally:
        tmp.unlink(missing_ok=True)
    return count
