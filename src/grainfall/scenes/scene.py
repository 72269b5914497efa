"""A scene: grid size, material table, shapes, emitters and drains; in Python or a TOML file.

A scene file::

    [grid]
    size = [64, 64, 64]            # x, y, z (cells)

    [physics]                      # optional
    momentum = true                # falling grains and liquids accelerate (default false)

    [[materials]]                  # optional: the default table when absent
    name = "void"
    kind = "void"
    density = 1.2
    ...

    [[reactions]]                  # optional: touching materials that turn into others
    reactants = ["lava", "water"]
    products = ["stone", "steam"]
    probability = 1.0              # per step a touching pair reacts with probability / 24
    # heat = 20                    # with heat: energy units each product gains (-255..255)

    [[phase_changes]]              # optional: materials with heat (a conductivity) that melt,
    low = "ice"                    # freeze, boil, condense
    high = "water"
    temperature = 0.0              # degrees Celsius
    latent = 40                    # energy units

    [[shapes]]                     # later shapes are drawn over earlier ones
    type = "box"
    material = "sand"
    lo = [0, 0, 32]
    hi = [64, 64, 64]

    [[emitters]]                   # drains look the same
    material = "sand"
    every = 1
    shape = { type = "sphere", center = [32, 32, 60], radius = 2 }
    # temperature = 90.0           # an emitter of a material with heat: pours it this warm

Shape types and their fields are those of :mod:`grainfall.scenes.shapes`.
"""

from __future__ import annotations

import os
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..core import MATERIAL_MASK, MAX_STEP, stretches
from ..files import write_atomic
from ..materials import MaterialTable, default
from ..simulation import Simulation
from ..sources import Source
from .shapes import Array, Mix, SceneError, Shape, Vox, shape_from_dict


@dataclass(frozen=True)
class Flow:
    """An emitter (adds ``material`` to the void cells of ``shape``) or a drain (removes it);
    an emitter of a material with heat pours it at ``temperature`` (degrees Celsius; None: the
    material's own)."""

    shape: Shape
    material: str
    every: int = 1
    temperature: float | None = None

    def to_dict(self) -> dict[str, Any]:
        shape = self.shape.to_dict()
        shape.pop("material", None)  # the flow's material, given once
        out = {"material": self.material, "every": self.every}
        if self.temperature is not None:
            out["temperature"] = self.temperature
        return {**out, "shape": shape}


@dataclass
class Scene:
    """Everything needed to build the initial grid of a run and the sources that feed it.

    Attributes:
        size: ``(nx, ny, nz)`` in cells.
        materials: the material table (default table if not given).
        shapes: drawn in order, later over earlier.
        emitters, drains: :class:`Flow` regions acting after every ``every``-th step.
        name: for messages and file names.
        base_dir: the folder that file paths of ``array`` and ``vox`` shapes are relative to
            (the scene file's folder).
    """

    size: tuple[int, int, int]
    materials: MaterialTable = field(default_factory=default)
    shapes: list[Shape] = field(default_factory=list)
    emitters: list[Flow] = field(default_factory=list)
    drains: list[Flow] = field(default_factory=list)
    name: str = "scene"
    base_dir: Path = field(default=Path("."), compare=False, kw_only=True)

    def __post_init__(self) -> None:
        self.size = _check_size(self.size, f"{self.name}: grid.size")
        self.shapes = [s.bind(self.materials) if isinstance(s, Vox) else s for s in self.shapes]
        self.validate()

    @property
    def grid_shape(self) -> tuple[int, int, int]:
        """``(nz, ny, nx)``: the shape of the grid array."""
        nx, ny, nz = self.size
        return nz, ny, nx

    def validate(self) -> None:
        """Check every material name and that every shape covers cells of the grid."""
        for where, shape in self._all_shapes():
            names = shape.materials if isinstance(shape, Mix) else (shape.material,)
            for name in (*names, shape.only):
                if name and name not in self.materials.names:
                    raise SceneError(
                        f"{where}: unknown material {name!r} "
                        f"(this scene's table has: {', '.join(self.materials.names)})"
                    )
            if not self._covers(shape):
                lo, hi = shape.bounds()
                raise SceneError(
                    f"{where}: the {shape.type} (from {list(lo)} to {list(hi)}) lies outside "
                    f"the {'x'.join(map(str, self.size))} grid"
                )

    def _covers(self, shape: Shape) -> bool:
        """Whether ``shape`` holds a cell of the grid: its cells are looked at where the
        grid is small enough to build here, its bounds only where it is not (a grid for
        many processes)."""
        region, _ = shape.mask(self.grid_shape, (0, 0))  # its rows and columns, no layer
        if any(r.start >= r.stop for r in region[1:]):
            return False
        nz, ny, nx = self.grid_shape
        if nz * ny * nx > _CHECKED_CELLS:
            lo, hi = shape.bounds()
            return hi[2] > 0 and lo[2] < nz
        return any(
            shape.mask(self.grid_shape, stretch)[1].any() for stretch in stretches(0, nz, ny * nx)
        )

    def _all_shapes(self):
        for i, s in enumerate(self.shapes):
            yield f"{self.name}: shapes[{i}]", s
        for kind, flows in (("emitters", self.emitters), ("drains", self.drains)):
            for i, f in enumerate(flows):
                if f.material not in self.materials.names:
                    raise SceneError(
                        f"{self.name}: {kind}[{i}].material: unknown material {f.material!r} "
                        f"(this scene's table has: {', '.join(self.materials.names)})"
                    )
                if f.temperature is not None:
                    if kind == "drains":
                        raise SceneError(
                            f"{self.name}: drains[{i}].temperature: a drain makes void, which "
                            "has no temperature"
                        )
                    try:
                        self.materials.energy(f.material, f.temperature)
                    except ValueError as exc:
                        raise SceneError(f"{self.name}: {kind}[{i}].temperature: {exc}") from None
                yield f"{self.name}: {kind}[{i}].shape", f.shape

    def cells(self, layers: tuple[int, int] | None = None) -> np.ndarray:
        """The initial grid: ``uint8``, shape ``(nz, ny, nx)``; with ``layers`` ``(lo, hi)``,
        only grid layers ``lo .. hi - 1`` (``(hi - lo, ny, nx)``), built without the rest, so
        that each process of a distributed run builds only its own part."""
        nz, ny, nx = self.grid_shape
        lo, hi = (0, nz) if layers is None else layers
        if not 0 <= lo < hi <= nz:
            raise ValueError(f"layers must lie in 0..{nz} with lo < hi, got {layers}")
        _check_fits_in_memory((nx, ny, hi - lo), self.name)
        cells = np.zeros((hi - lo, ny, nx), dtype=np.uint8)
        for shape in self.shapes:
            drawn = 0  # cells of a mix before this stretch of layers, in C order
            if isinstance(shape, Mix):  # those below the part are only counted
                ids = np.array([self.materials.id(m) for m in shape.materials], np.uint8)
                for stretch in stretches(0, lo, ny * nx):
                    drawn += int(np.count_nonzero(shape.mask(self.grid_shape, stretch)[1]))
            for a, b in stretches(lo, hi, ny * nx):
                region, mask = shape.mask(self.grid_shape, (a, b))
                if region[0].start >= region[0].stop:
                    continue
                count = int(np.count_nonzero(mask)) if isinstance(shape, Mix) else 0
                view = cells[(slice(region[0].start - lo, region[0].stop - lo), *region[1:])]
                shape_mask = mask
                if shape.only is not None:
                    mask = mask & ((view & MATERIAL_MASK) == self.materials.id(shape.only))
                if isinstance(shape, Mix):
                    chosen = ids[shape.choices(count, skip=drawn)]
                    drawn += count
                    view[mask] = chosen[mask[shape_mask]]
                elif isinstance(shape, Array) and not shape.material:
                    values = shape.values(region)
                    if (values & MATERIAL_MASK).max() >= len(self.materials):
                        raise SceneError(
                            f"{self.name}: array {shape.path} holds material ids beyond the "
                            f"table (0..{len(self.materials) - 1})"
                        )
                    view[mask] = values[mask]
                else:
                    view[mask] = self.materials.id(shape.material)
        return cells

    def sources(self, layers: tuple[int, int] | None = None) -> list[Source]:
        """The emitters and drains as :class:`~grainfall.sources.Source` objects; with
        ``layers`` ``(lo, hi)``, their parts within grid layers ``lo .. hi - 1``, with regions
        relative to layer ``lo`` (those with no cell there are left out)."""
        lo = 0 if layers is None else layers[0]
        out = []
        for action, flows in (("emit", self.emitters), ("drain", self.drains)):
            for flow in flows:
                region, mask = flow.shape.mask(self.grid_shape, layers)
                if layers is not None and not mask.any():
                    continue
                region = (slice(region[0].start - lo, region[0].stop - lo), *region[1:])
                energy = None
                if flow.temperature is not None:
                    energy = self.materials.energy(flow.material, flow.temperature)
                m = self.materials.id(flow.material)
                out.append(Source(action, m, region, mask, flow.every, energy))
        return out

    def simulation(self, backend: str = "auto", seed: int = 0, sparse: bool = True) -> Simulation:
        """A :class:`~grainfall.Simulation` of this scene, with its emitters and drains."""
        return Simulation(
            self.cells(),
            self.materials,
            backend=backend,
            seed=seed,
            sources=self.sources(),
            sparse=sparse,
        )

    # --- files -----------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {"grid": {"size": list(self.size)}}
        if self.materials.momentum:
            out["physics"] = {"momentum": True}
        table = self.materials.to_dict()
        if MaterialTable(self.materials.materials) != default():
            out["materials"] = table["materials"]
        for key in ("reactions", "phase_changes"):
            if key in table:
                out[key] = table[key]
        out["shapes"] = [s.to_dict() for s in self.shapes]
        if self.emitters:
            out["emitters"] = [f.to_dict() for f in self.emitters]
        if self.drains:
            out["drains"] = [f.to_dict() for f in self.drains]
        return out

    def to_toml(self, header: str = "") -> str:
        """The scene file text (readable back with :meth:`load`), after ``header`` as comments."""
        data = self.to_dict()
        lines = [f"# {line}".rstrip() for line in header.splitlines()]
        lines += ["[grid]", f"size = {_toml_value(data['grid']['size'])}"]
        if "physics" in data:
            lines += ["", "[physics]"]
            lines += [f"{k} = {_toml_value(v)}" for k, v in data["physics"].items()]
        for key in ("materials", "reactions", "phase_changes", "shapes", "emitters", "drains"):
            for table in data.get(key, []):
                lines += ["", f"[[{key}]]"]
                lines += [f"{k} = {_toml_value(v)}" for k, v in table.items()]
        return "\n".join(lines) + "\n"

    def save(self, path: str | Path, header: str = "") -> None:
        """Write the scene as TOML (atomically: a temporary file, then a rename)."""
        write_atomic(path, self.to_toml(header))

    @classmethod
    def from_dict(cls, data: Mapping, name: str = "scene", base_dir: str | Path = ".") -> Scene:
        """Build from a scene file's tables; messages start with ``name`` (the file)."""
        base_dir = Path(base_dir)
        if not isinstance(data, Mapping):
            raise SceneError(f"{name}: expected a table at the top level")
        sections = {"grid", "physics", "materials", "reactions", "phase_changes", "shapes",
                    "emitters", "drains"}  # fmt: skip
        unknown = sorted(set(data) - sections)
        if unknown:
            raise SceneError(f"{name}: unknown section(s) {', '.join(unknown)}")
        grid = data.get("grid")
        if not isinstance(grid, Mapping) or "size" not in grid:
            raise SceneError(f"{name}: grid.size is missing (expected [x, y, z] cells)")
        extra = sorted(set(grid) - {"size"})
        if extra:
            raise SceneError(f"{name}: unknown field(s) in [grid]: {', '.join(extra)}")
        size = _check_size(grid["size"], f"{name}: grid.size")
        materials = default()
        if {"materials", "reactions", "phase_changes"} & set(data):
            table = {"materials": data.get("materials", default().to_dict()["materials"])}
            for key in ("reactions", "phase_changes"):
                if key in data:
                    table[key] = data[key]
            try:
                materials = MaterialTable.from_dict(table)
            except (ValueError, TypeError) as exc:
                raise SceneError(f"{name}: {exc}") from None
        physics = data.get("physics", {})
        if not isinstance(physics, Mapping):
            raise SceneError(f"{name}: [physics] must be a table, got {physics!r}")
        extra = sorted(set(physics) - {"momentum"})
        if extra:
            raise SceneError(f"{name}: unknown field(s) in [physics]: {', '.join(extra)}")
        momentum = physics.get("momentum", False)
        if not isinstance(momentum, bool):
            raise SceneError(f"{name}: physics.momentum must be true or false, got {momentum!r}")
        if momentum and materials.has_heat:
            raise SceneError(
                f"{name}: physics.momentum: a material table has momentum or heat, not both (a "
                "cell's one aux byte holds its fall or its energy)"
            )
        if momentum:
            materials = materials.with_momentum()
        shapes = [
            shape_from_dict(s, f"{name}: shapes[{i}]", base_dir)
            for i, s in enumerate(_list(data, "shapes", name))
        ]
        flows = {
            kind: [
                _flow_from_dict(f, f"{name}: {kind}[{i}]", base_dir)
                for i, f in enumerate(_list(data, kind, name))
            ]
            for kind in ("emitters", "drains")
        }
        return cls(
            size, materials, shapes, flows["emitters"], flows["drains"], name=name,
            base_dir=base_dir,
        )  # fmt: skip

    @classmethod
    def load(cls, path: str | Path) -> Scene:
        """Read a TOML scene file."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise SceneError(f"{path}: cannot read the scene file: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            bad = exc.object[exc.start]
            raise SceneError(
                f"{path}: not a text file in UTF-8 (byte {exc.start} is {bad:#04x})"
            ) from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise SceneError(f"{path}: not valid TOML: {exc}") from None
        except RecursionError:
            raise SceneError(f"{path}: arrays or tables nested deeper than a scene file "
                             "needs (the parser gives up)") from None  # fmt: skip
        return cls.from_dict(data, name=str(path), base_dir=path.parent)


#: Grids up to this many cells have every shape checked cell by cell for a cell inside.
_CHECKED_CELLS = 1 << 28
#: Bytes a simulation needs per cell at least: the grid, the backend's padded copy, a frame.
BYTES_PER_CELL = 3


def _check_fits_in_memory(size: tuple[int, int, int], name: str) -> None:
    """Refuse, before any allocation, a grid this machine cannot hold."""
    try:
        memory = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    except (ValueError, OSError, AttributeError):  # not a POSIX system: let numpy decide
        return
    cells = size[0] * size[1] * size[2]
    if cells * BYTES_PER_CELL > memory:
        nx, ny, nz = size
        raise SceneError(
            f"{name}: a {nx}x{ny}x{nz} grid ({cells:,} cells) needs about "
            f"{cells * BYTES_PER_CELL / 2**30:,.0f} GiB; this machine has "
            f"{memory / 2**30:,.0f} GiB (not enough memory: try a smaller --size)"
        )


def _toml_value(value: object) -> str:
    """A scalar, list or inline table in TOML syntax (what scene files hold)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{ " + ", ".join(f"{k} = {_toml_value(v)}" for k, v in value.items()) + " }"
    raise TypeError(f"cannot write {value!r} to a scene file")


def _list(data: Mapping, key: str, name: str) -> list:
    value = data.get(key, [])
    if not isinstance(value, list):
        raise SceneError(f"{name}: {key} must be a list of tables ([[{key}]]), got {value!r}")
    return value


def _flow_from_dict(data: object, where: str, base_dir: Path) -> Flow:
    if not isinstance(data, Mapping):
        raise SceneError(f"{where}: expected a table with material and shape")
    unknown = sorted(set(data) - {"material", "every", "temperature", "shape"})
    if unknown:
        raise SceneError(f"{where}: unknown field(s) {', '.join(unknown)}")
    material = data.get("material")
    if not isinstance(material, str):
        raise SceneError(f"{where}.material: expected a material name, got {material!r}")
    every = data.get("every", 1)
    if isinstance(every, bool) or not isinstance(every, int) or not 1 <= every <= MAX_STEP:
        raise SceneError(f"{where}.every: expected an integer in 1..2**62, got {every!r}")
    shape_data = data.get("shape")
    if isinstance(shape_data, Mapping):
        shape_data = {"material": material, **shape_data}
    temperature = data.get("temperature")
    if temperature is not None and (
        isinstance(temperature, bool) or not isinstance(temperature, int | float)
    ):
        raise SceneError(f"{where}.temperature: expected degrees Celsius, got {temperature!r}")
    shape = shape_from_dict(shape_data, f"{where}.shape", base_dir)
    return Flow(shape, material, every, temperature)


def _check_size(size: object, where: str) -> tuple[int, int, int]:
    if (
        not isinstance(size, list | tuple)
        or len(size) != 3
        or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 2 for v in size)
    ):
        raise SceneError(f"{where}: expected 3 integers >= 2 [x, y, z], got {size!r}")
    return tuple(int(v) for v in size)
