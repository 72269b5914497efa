"""The one object users hold: cells, step counter, seed, materials and backend together."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from . import backends, rules
from .backends.base import check_region
from .core import AUX_DTYPE, MATERIAL_MASK, MAX_STEP, check_grid, material_counts, stretch_end
from .errors import InputError
from .materials import MaterialTable, default
from .sources import Source


class Simulation:
    """A grid of cells stepped by a backend.

    A run is fully determined by ``(cells, materials, seed, t)``: every backend gives the same
    cells, bit for bit.

    Args:
        cells: ``uint8`` array of shape ``(nz, ny, nx)``, z up; low 3 bits are material ids,
            high 5 bits are per-cell tags that travel with their cell.
        materials: a :class:`~grainfall.materials.MaterialTable`; the default table if None.
        backend: a name from :func:`grainfall.backends.available`, or ``"auto"`` for the
            fastest one here.
        seed: in ``0 .. 2**32 - 1``; seeds the counter-based hash behind every random choice.
        t: the step counter to start from (to continue a saved run).
        sources: emitters and drains (:class:`~grainfall.sources.Source`) applied after
            each step; :attr:`source_totals` counts what they changed.
        sparse: let settled regions sleep: bricks of ``8**3`` cells in which no block can
            change are skipped until a cell near them changes or is written (the cpu
            backend; the others step every block). The result is the same either way;
            ``False`` steps every block, for comparison.
        aux: with a table with aux bytes (``MaterialTable.has_aux``), the cells' aux bytes
            (``uint8``, the grid's shape) to start from, as a saved run holds them: with
            momentum each falling cell's fall (:mod:`grainfall.backends.reference`; zeros,
            every cell at rest, if None), with heat each cell's energy (every cell at its
            material's temperature if None). A table without either has none.

    >>> import grainfall
    >>> sim = grainfall.Simulation(grainfall.scenes.bowl(16), backend="cpu")
    >>> sim.step(8)
    >>> sim.t
    8
    """

    def __init__(
        self,
        cells: np.ndarray,
        materials: MaterialTable | None = None,
        backend: str = "auto",
        seed: int = 0,
        t: int = 0,
        sources: tuple[Source, ...] | list[Source] = (),
        sparse: bool = True,
        aux: np.ndarray | None = None,
    ) -> None:
        self.materials = default() if materials is None else materials
        if not isinstance(self.materials, MaterialTable):
            raise TypeError(
                f"materials must be a MaterialTable, got {type(self.materials).__name__}"
            )
        cells = check_grid(cells, len(self.materials))
        check_seed(seed)
        check_count("t", t)
        self.seed = int(seed)
        self.t = int(t)
        self.rules = rules.compile(self.materials)
        has_aux = self.materials.has_aux
        if aux is not None:
            aux = check_aux(aux, cells.shape, has_aux, cells, self.rules)
        elif self.rules.heat is not None:
            aux = self.rules.fresh_aux[cells & MATERIAL_MASK]
        backend_class = backends.resolve(backend)
        self.backend_name = backend_class.name
        self._backend = backend_class(cells, self.rules, sparse=bool(sparse))
        if aux is not None:
            self._backend.set_aux(aux)
        self.shape: tuple[int, int, int] = cells.shape
        self.sources = tuple(sources)
        for source in self.sources:
            if not 0 <= source.material < len(self.materials):
                raise ValueError(f"source material id {source.material} is not in the table")
        #: Net cells each material gained (emitters) or lost (drains, negative) so far.
        self.source_totals: dict[str, int] = {m.name: 0 for m in self.materials}
        self._watchers: list[Callable[[Simulation], None]] = []
        self._view = None  # its notebook view, made at the first show (grainfall.notebook)

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps (``n >= 0``)."""
        check_count("n", n)
        check_count("the step after it", self.t + int(n))
        n = int(n)
        self._advance(n)
        if n:
            self._changed()

    def _advance(self, n: int) -> None:
        if not self.sources:
            if n:
                self._backend.run(self.t, n, self.seed)
                self.t += n
            return
        end = self.t + n
        periods = [s.every for s in self.sources]
        while self.t < end:
            # run to the next step after which a source acts, then apply those that do
            stop = stretch_end(self.t, end, periods)
            # a source that acts next reads its region, which waits for the steps anyway
            acts = any(stop % p == 0 for p in periods)
            self._backend.run(self.t, stop - self.t, self.seed, wait=not acts)
            self.t = stop
            for source in self.sources:
                if self.t % source.every == 0:
                    self._apply(source)

    def _apply(self, source: Source) -> None:
        changed = self._backend.edit_region(source.region, source.apply, source.energy)
        if changed:
            name = self.materials[source.material].name
            self.source_totals[name] += changed if source.action == "emit" else -changed

    @property
    def cells(self) -> np.ndarray:
        """A copy of the grid: ``uint8``, shape ``(nz, ny, nx)``."""
        return self._backend.get_cells()

    @cells.setter
    def cells(self, cells: np.ndarray) -> None:
        cells = check_grid(cells, len(self.materials))
        if cells.shape != self.shape:
            raise ValueError(f"cells must keep the shape {self.shape}, got {cells.shape}")
        self._backend.set_cells(cells)
        self._changed()

    @property
    def aux(self) -> np.ndarray | None:
        """A copy of the cells' aux bytes (``uint8``, ``(nz, ny, nx)``: with momentum, each
        cell's fall; with heat, its energy), or None for a table without them. A cell written
        anew (by :attr:`cells`, :meth:`set_region` or a source) starts at rest, at its
        material's temperature (``Rules.fresh_aux``)."""
        return self._backend.get_aux() if self.materials.has_aux else None

    @aux.setter
    def aux(self, aux: np.ndarray) -> None:
        self._backend.set_aux(
            check_aux(aux, self.shape, self.materials.has_aux, self.cells, self.rules)
        )
        self._changed()

    @property
    def temperature(self) -> np.ndarray | None:
        """Each cell's temperature in degrees Celsius (``float64``, ``(nz, ny, nx)``; NaN
        where its material holds no heat), or None for a table without heat."""
        heat = self.rules.heat
        return None if heat is None else heat.degrees(self.cells, self._backend.get_aux())

    @property
    def energy(self) -> int | None:
        """The heat in the grid in energy units (``Rules.heat.energy``), or None for a table
        without heat: constant but for what materials of fixed temperature give or take and
        what cells sources and reactions make or remove."""
        heat = self.rules.heat
        return None if heat is None else heat.energy(self.cells, self._backend.get_aux())

    def get_region(self, region: tuple[slice, slice, slice]) -> np.ndarray:
        """A copy of the cells over ``(z, y, x)`` slices (steps of 1)."""
        check_region(region)
        return self._backend.get_region(region)

    def set_region(self, region: tuple[slice, slice, slice], values: np.ndarray) -> None:
        """Write ``values`` (``uint8``, the region's shape) over ``(z, y, x)`` slices."""
        check_region(region)
        values = np.asarray(values)
        if values.dtype != np.uint8:
            raise TypeError(f"region values must have dtype uint8, got {values.dtype}")
        if values.size and int((values & MATERIAL_MASK).max()) >= len(self.materials):
            raise ValueError("region values hold a material id beyond the table")
        self._backend.set_region(region, values)
        self._changed()

    def watch(self, callback: Callable[[Simulation], None]) -> Callable[[], None]:
        """Call ``callback(self)`` after every change of the cells from here on (steps, and
        writes of cells or regions), as a notebook view does; returns a function that stops
        it."""
        self._watchers.append(callback)
        return lambda: self._watchers.remove(callback) if callback in self._watchers else None

    def _changed(self) -> None:
        for callback in list(self._watchers):
            callback(self)

    def _repr_mimebundle_(self, **kwargs) -> dict | tuple:
        """In a notebook, a simulation shown as a cell's value is its live view
        (:func:`grainfall.show`), where anywidget is installed; its text elsewhere."""
        try:
            from .notebook import show
        except ImportError:  # anywidget missing: the text
            return {"text/plain": repr(self)}
        return show(self)._repr_mimebundle_(**kwargs)

    @property
    def awake_fraction(self) -> float:
        """The share of the grid that the next step reads: 1.0 while everything moves (or
        without ``sparse``), 0.0 once every region has settled."""
        return self._backend.awake_fraction

    @property
    def traffic(self) -> backends.Traffic:
        """Bytes moved between the host and the backend's device so far: ``cells`` (grid
        layers: writes, reads, sources' regions) and ``control`` (parameters, status); zero on
        a backend whose grid lives on the host."""
        return self._backend.traffic

    def close(self) -> None:
        """Release what the backend holds on its device (GPU memory); the simulation is not
        used afterwards. ``with Simulation(...) as sim:`` closes it at the end."""
        self._backend.close()

    def __enter__(self) -> Simulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def counts(self) -> dict[str, int]:
        """Number of cells of each material, by name (every material of the table)."""
        return counts(self.cells, self.materials)

    def __repr__(self) -> str:
        nz, ny, nx = self.shape
        return (
            f"Simulation({nz}x{ny}x{nx}, t={self.t}, seed={self.seed}, "
            f"backend={self.backend_name!r}, materials={self.materials.names})"
        )


def counts(cells: np.ndarray, materials: MaterialTable) -> dict[str, int]:
    """Cells of each material of ``materials`` in ``cells``, by name."""
    tally = material_counts(cells)
    return {m.name: int(tally[i]) for i, m in enumerate(materials)}


def check_aux(
    aux: object,
    shape: tuple[int, ...],
    has_aux: bool,
    cells: np.ndarray | None = None,
    compiled: rules.Rules | None = None,
) -> np.ndarray:
    """``aux`` as aux bytes of a grid of ``shape``, or raise naming what is wrong; with
    ``cells`` and ``compiled`` rules with heat, also that each energy lies within its cell's
    material (past a phase change it would be another material's)."""
    if not has_aux:
        raise InputError(
            "this material table has no aux bytes (only a table with momentum or heat has)"
        )
    aux = np.asarray(aux)
    if aux.dtype != AUX_DTYPE or aux.shape != tuple(shape):
        raise InputError(
            f"aux must be a uint8 array of the grid's shape {tuple(shape)}, "
            f"got {aux.dtype} {aux.shape}"
        )
    heat = compiled.heat if compiled is not None else None
    if heat is not None and cells is not None:
        m = cells & MATERIAL_MASK
        state = m.astype(np.uint16) | aux.astype(np.uint16) << 8
        wrong = heat.conducts[m] & (heat.phase[m, aux] != state)
        if wrong.any():
            where = tuple(int(i) for i in np.argwhere(wrong)[0])
            name = compiled.materials[int(m[where])].name
            raise InputError(
                f"aux holds energy {int(aux[where])} at (z, y, x) = {where}, beyond what a cell "
                f"of {name!r} holds (its phase changes or its fixed temperature)"
            )
    return aux


def check_seed(seed: object) -> None:
    """Raise unless ``seed`` is an integer in ``0 .. 2**32 - 1`` (the hash takes 32 bits)."""
    if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
        raise TypeError(f"seed must be an integer, got {seed!r}")
    if not 0 <= seed < 2**32:
        raise InputError(f"seed must be in 0..2**32-1 (the hash takes 32 bits), got {seed}")


def check_count(name: str, value: object) -> None:
    """Raise unless ``value`` (a step counter or a number of steps) is an integer in
    ``0 .. MAX_STEP`` (:data:`grainfall.core.MAX_STEP`)."""
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if not 0 <= value <= MAX_STEP:
        raise InputError(f"{name} must be in 0..2**62 (a step counter's range), got {value}")
