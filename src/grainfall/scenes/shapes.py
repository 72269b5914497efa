"""Shapes that fill a grid with a material.

Coordinates are ``(x, y, z)`` in cell units, z up, as people write them; a cell belongs to a
shape when its centre ``(i + 0.5)`` does. Each shape computes its mask only inside its own
bounding box, so shapes in large grids cost little memory. Every shape is a frozen dataclass
that converts to and from the plain dicts of a scene file (``type`` names the shape).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import MISSING, dataclass, field, fields, replace
from functools import cached_property
from pathlib import Path
from typing import Any, ClassVar

import numpy as np

from ..core import MATERIAL_MASK, VOID_ID
from ..errors import GrainfallError

Vec = tuple[float, float, float]
Region = tuple[slice, slice, slice]
#: Random draws made at once when a mix skips the cells before a part of it.
_DRAW_BATCH = 1 << 22


def _clip_layers(region: Region, layers: tuple[int, int] | None) -> Region:
    """``region`` cut to grid layers ``lo .. hi - 1`` (unchanged without ``layers``)."""
    if layers is None:
        return region
    z = region[0]
    start = max(z.start, layers[0])
    return (slice(start, max(start, min(z.stop, layers[1]))), *region[1:])


class SceneError(GrainfallError, ValueError):
    """A scene or scene file is malformed. The message names the file, the field and the problem."""


@dataclass(frozen=True)
class Shape:
    """Base of all shapes: a material, and optionally the only material it may overwrite."""

    type: ClassVar[str]
    #: Fields a scene file must give (they place the shape; their defaults would silently put
    #: it at the origin).
    placement: ClassVar[tuple[str, ...]] = ()
    material: str
    only: str | None = field(default=None, kw_only=True)

    def bounds(self) -> tuple[Vec, Vec]:
        """Axis-aligned bounding box ``(lo, hi)`` in ``(x, y, z)``."""
        raise NotImplementedError

    def inside(self, x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Whether cell centres at broadcastable coordinates ``x, y, z`` lie in the shape."""
        raise NotImplementedError

    def mask(
        self, grid_shape: tuple[int, int, int], layers: tuple[int, int] | None = None
    ) -> tuple[Region, np.ndarray]:
        """``(region, mask)``: slices ``(z, y, x)`` of the grid and a boolean mask over them;
        with ``layers`` ``(lo, hi)``, only over grid layers ``lo .. hi - 1``."""
        lo, hi = self.bounds()
        region = _clip_layers(
            tuple(
                slice(max(0, math.floor(lo[a])), min(grid_shape[2 - a], math.ceil(hi[a])))
                for a in (2, 1, 0)
            ),
            layers,
        )
        if any(s.start >= s.stop for s in region):
            return region, np.zeros((0, 0, 0), dtype=bool)
        zc, yc, xc = (np.arange(s.start, s.stop, dtype=np.float64) + 0.5 for s in region)
        inside = self.inside(xc[None, None, :], yc[None, :, None], zc[:, None, None])
        return region, np.broadcast_to(inside, tuple(s.stop - s.start for s in region))

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"type": self.type}
        for f in fields(self):
            value = getattr(self, f.name)
            if value is None:
                continue
            out[f.name] = list(value) if isinstance(value, tuple) else value
        return out


@dataclass(frozen=True)
class Box(Shape):
    """Cells with ``lo <= centre <= hi`` on every axis."""

    placement: ClassVar[tuple[str, ...]] = ("lo", "hi")

    type: ClassVar[str] = "box"
    lo: Vec = (0.0, 0.0, 0.0)
    hi: Vec = (0.0, 0.0, 0.0)

    def bounds(self):
        return self.lo, self.hi

    def inside(self, x, y, z):
        (x0, y0, z0), (x1, y1, z1) = self.lo, self.hi
        return (x >= x0) & (x <= x1) & (y >= y0) & (y <= y1) & (z >= z0) & (z <= z1)


@dataclass(frozen=True)
class Sphere(Shape):
    type: ClassVar[str] = "sphere"
    placement: ClassVar[tuple[str, ...]] = ("center",)
    center: Vec = (0.0, 0.0, 0.0)
    radius: float = 1.0

    def bounds(self):
        return _around(self.center, self.radius, self.radius)

    def inside(self, x, y, z):
        cx, cy, cz = self.center
        return (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2 <= self.radius**2


@dataclass(frozen=True)
class _Upright(Shape):
    """A vertical solid of revolution on a disc of ``radius`` centred on ``base``, ``height``
    tall (a negative height extends it downwards)."""

    placement: ClassVar[tuple[str, ...]] = ("base",)

    base: Vec = (0.0, 0.0, 0.0)
    radius: float = 1.0
    height: float = 1.0

    def bounds(self):
        (x, y, z), r = self.base, self.radius
        return (x - r, y - r, min(z, z + self.height)), (x + r, y + r, max(z, z + self.height))


@dataclass(frozen=True)
class Cylinder(_Upright):
    """A vertical cylinder standing on ``base`` (the centre of its bottom face)."""

    type: ClassVar[str] = "cylinder"

    def inside(self, x, y, z):
        bx, by, bz = self.base
        lo, hi = sorted((bz, bz + self.height))
        return ((x - bx) ** 2 + (y - by) ** 2 <= self.radius**2) & (z >= lo) & (z <= hi)


@dataclass(frozen=True)
class Cone(_Upright):
    """A vertical cone on a disc of ``radius`` at ``base``; a negative height points it down."""

    type: ClassVar[str] = "cone"

    def inside(self, x, y, z):
        bx, by, bz = self.base
        along = (z - bz) / self.height  # 0 at the base, 1 at the apex
        r = self.radius * (1.0 - along)
        return (along >= 0) & (along <= 1) & ((x - bx) ** 2 + (y - by) ** 2 <= r**2)


@dataclass(frozen=True)
class Bowl(Shape):
    """The lower half of a spherical shell: outer ``radius``, rim centred on ``center``."""

    placement: ClassVar[tuple[str, ...]] = ("center",)

    type: ClassVar[str] = "bowl"
    center: Vec = (0.0, 0.0, 0.0)
    radius: float = 4.0
    thickness: float = 1.0

    def bounds(self):
        (x, y, z), r = self.center, self.radius
        return (x - r, y - r, z - r), (x + r, y + r, z)

    def inside(self, x, y, z):
        cx, cy, cz = self.center
        d2 = (x - cx) ** 2 + (y - cy) ** 2 + (z - cz) ** 2
        r_in = self.radius - self.thickness
        return (d2 <= self.radius**2) & (d2 >= r_in**2) & (z <= cz)


@dataclass(frozen=True)
class Funnel(Shape):
    """A hopper: a conical wall widening from an ``outlet`` disc up to ``top_radius``."""

    placement: ClassVar[tuple[str, ...]] = ("outlet",)

    type: ClassVar[str] = "funnel"
    outlet: Vec = (0.0, 0.0, 0.0)
    outlet_radius: float = 1.0
    top_radius: float = 4.0
    height: float = 4.0
    thickness: float = 1.5

    def bounds(self):
        (x, y, z), r = self.outlet, self.top_radius + self.thickness
        return (x - r, y - r, z), (x + r, y + r, z + self.height)

    def inside(self, x, y, z):
        ox, oy, oz = self.outlet
        along = (z - oz) / self.height
        r_wall = self.outlet_radius + (self.top_radius - self.outlet_radius) * along
        d = np.sqrt((x - ox) ** 2 + (y - oy) ** 2)
        return (along >= 0) & (along <= 1) & (d >= r_wall) & (d <= r_wall + self.thickness)


@dataclass(frozen=True)
class Mix(Shape):
    """A box filled at random with ``materials`` in proportion to ``weights`` (seeded).

    Every cell of the box draws its material, in C order, whether or not ``only`` lets it be
    written: a cell's draw depends on the mix alone, so any part of the grid is built alike.

    ``material`` is unused by a mix (kept for a uniform shape interface) and names the first.
    """

    placement: ClassVar[tuple[str, ...]] = ("lo", "hi")

    type: ClassVar[str] = "mix"
    lo: Vec = (0.0, 0.0, 0.0)
    hi: Vec = (0.0, 0.0, 0.0)
    materials: tuple[str, ...] = ()
    weights: tuple[float, ...] = ()
    seed: int = 0

    def __post_init__(self) -> None:
        seed = self.seed
        if (
            not isinstance(seed, int | np.integer)
            or isinstance(seed, bool)
            or not (0 <= seed < 2**63)
        ):
            raise ValueError(f"a mix's seed must be an integer in 0..2**63-1, got {seed!r}")

    def bounds(self):
        return self.lo, self.hi

    def inside(self, x, y, z):
        return Box(self.material, lo=self.lo, hi=self.hi).inside(x, y, z)

    def choices(self, n: int, skip: int = 0) -> np.ndarray:
        """Indices into ``materials`` for ``n`` cells after the first ``skip`` of the mix (in
        C order), reproducible from ``seed``: the draws of
        ``default_rng(seed).choice(len(materials), size=skip + n, p=weights / sum)``, made
        a bounded batch at a time so that a part of a huge mix costs only its own memory."""
        p = np.asarray(self.weights, dtype=np.float64)
        cdf = np.cumsum(p / p.sum())
        cdf /= cdf[-1]
        rng = np.random.default_rng(self.seed)
        while skip:
            batch = min(skip, _DRAW_BATCH)
            rng.random(batch)
            skip -= batch
        return cdf.searchsorted(rng.random(n), side="right")


@dataclass(frozen=True)
class Array(Shape):
    """Cells from a ``.npy`` file of material ids (``uint8``, ``(nz, ny, nx)``), placed with
    its cell 0 at ``origin``. Void cells of the array leave the grid alone. With ``material``
    set (not ``""``), every non-void cell of the array becomes that material."""

    type: ClassVar[str] = "array"
    path: str = ""
    origin: tuple[int, int, int] = (0, 0, 0)
    base_dir: Path = field(default=Path("."), compare=False, repr=False, kw_only=True)

    @cached_property
    def data(self) -> np.ndarray:
        """The array, read once."""
        return self._read(self.base_dir / self.path)

    def _read(self, file: Path) -> np.ndarray:
        try:
            data = np.load(file, allow_pickle=False)
        except (OSError, ValueError) as exc:
            raise SceneError(f"{file}: cannot read a .npy array: {exc}") from None
        if data.dtype != np.uint8 or data.ndim != 3:
            raise SceneError(
                f"{file}: expected a uint8 array of 3 dimensions (nz, ny, nx), "
                f"got {data.dtype} of shape {data.shape}"
            )
        return data

    def bounds(self):
        nz, ny, nx = self.data.shape
        x, y, z = self.origin
        return (x, y, z), (x + nx, y + ny, z + nz)

    def mask(self, grid_shape, layers=None):
        data = self.data
        x, y, z = self.origin
        region = _clip_layers(
            tuple(
                slice(max(0, o), min(n, o + d))
                for o, n, d in zip((z, y, x), grid_shape, data.shape, strict=True)
            ),
            layers,
        )
        if any(s.start >= s.stop for s in region):
            return region, np.zeros((0, 0, 0), dtype=bool)
        return region, (self.values(region) & MATERIAL_MASK) != VOID_ID

    def values(self, region: Region) -> np.ndarray:
        """The array's cells over ``region`` of the grid."""
        x, y, z = self.origin
        return self.data[
            tuple(slice(s.start - o, s.stop - o) for s, o in zip(region, (z, y, x), strict=True))
        ]

    def to_dict(self):
        out = super().to_dict()
        out.pop("base_dir", None)
        out.pop("table", None)
        if not out.get("material"):
            out.pop("material", None)
        return out


@dataclass(frozen=True)
class Vox(Array):
    """Cells from a MagicaVoxel ``.vox`` file, its colours mapped to the nearest materials of
    the scene's table (which the scene binds with :meth:`bind`)."""

    type: ClassVar[str] = "vox"
    table: Any = field(default=None, compare=False, repr=False, kw_only=True)

    def bind(self, table) -> Vox:
        return replace(self, table=table)

    def _read(self, file: Path) -> np.ndarray:
        from ..io import vox

        try:
            return vox.read(file, self.table)
        except vox.VoxError as exc:
            raise SceneError(str(exc)) from None


def _around(center: Vec, rxy: float, rz: float) -> tuple[Vec, Vec]:
    x, y, z = center
    return (x - rxy, y - rxy, z - rz), (x + rxy, y + rxy, z + rz)


SHAPES: dict[str, type[Shape]] = {
    cls.type: cls for cls in (Box, Sphere, Cylinder, Cone, Bowl, Funnel, Mix, Array, Vox)
}


def shape_from_dict(data: object, where: str, base_dir: Path) -> Shape:
    """Build a shape from a scene file's table; ``where`` prefixes messages (file and field)."""
    if not isinstance(data, Mapping):
        raise SceneError(f"{where}: expected a table with a 'type', got {data!r}")
    kind = data.get("type")
    if kind not in SHAPES:
        raise SceneError(
            f"{where}.type: unknown shape {kind!r} (expected one of {', '.join(SHAPES)})"
        )
    cls = SHAPES[kind]
    spec = {f.name: f for f in fields(cls) if f.name not in ("base_dir", "table")}
    unknown = sorted(set(data) - set(spec) - {"type"})
    if unknown:
        raise SceneError(f"{where}: unknown field(s) {', '.join(unknown)} for a {kind}")
    values: dict[str, Any] = {}
    for name, f in spec.items():
        if name not in data:
            if name == "material" and kind in ("mix", "array", "vox"):
                continue
            if f.default is MISSING and f.default_factory is MISSING:
                raise SceneError(f"{where}: a {kind} needs '{name}'")
            continue
        values[name] = _coerce(data[name], f.type, f"{where}.{name}")
    if kind == "mix":
        values.setdefault("material", (values.get("materials") or ("",))[0])
        _check_mix(values, where)
    for name in cls.placement:
        if name not in data:
            raise SceneError(f"{where}: a {kind} needs '{name}'")
    if kind in ("array", "vox"):
        values.setdefault("material", "")
        values["base_dir"] = base_dir
    try:
        return cls(**values)
    except TypeError as exc:  # pragma: no cover - guarded by the checks above
        raise SceneError(f"{where}: {exc}") from None


def _check_mix(values: dict[str, Any], where: str) -> None:
    mats, weights = values.get("materials", ()), values.get("weights", ())
    if not mats:
        raise SceneError(f"{where}.materials: a mix needs at least one material")
    if len(weights) != len(mats) or any(w < 0 for w in weights) or sum(weights) <= 0:
        raise SceneError(
            f"{where}.weights: expected {len(mats)} non-negative numbers (one per material) "
            f"with a positive sum, got {list(weights)}"
        )


def _coerce(value: object, annotation: str, where: str) -> Any:
    """Check a scene file value against a field's annotation (given as a string)."""
    if annotation in ("Vec", "tuple[int, int, int]"):
        if (
            not isinstance(value, Sequence)
            or isinstance(value, str)
            or len(value) != 3
            or not all(_is_number(v) for v in value)
        ):
            raise SceneError(f"{where}: expected 3 numbers [x, y, z], got {value!r}")
        if annotation == "Vec":
            return tuple(float(v) for v in value)
        if not all(float(v).is_integer() for v in value):
            raise SceneError(f"{where}: expected 3 integers [x, y, z], got {value!r}")
        return tuple(int(v) for v in value)
    if annotation == "float":
        if not _is_number(value):
            raise SceneError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if annotation == "int":  # a mix's seed, the one integer field of a shape
        if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 2**63:
            raise SceneError(f"{where}: expected an integer in 0..2**63-1, got {value!r}")
        return value
    if annotation in ("str", "str | None"):
        if not isinstance(value, str):
            raise SceneError(f"{where}: expected a string, got {value!r}")
        return value
    if annotation == "tuple[str, ...]":
        if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
            raise SceneError(f"{where}: expected a list of material names, got {value!r}")
        return tuple(value)
    if annotation == "tuple[float, ...]":
        if not isinstance(value, list) or not all(_is_number(v) for v in value):
            raise SceneError(f"{where}: expected a list of numbers, got {value!r}")
        return tuple(float(v) for v in value)
    raise AssertionError(f"no coercion for {annotation}")  # pragma: no cover


def _is_number(value: object) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and math.isfinite(value)
