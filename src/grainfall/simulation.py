"""The one object users hold: cells, step counter, seed, materials and backend together."""

from __future__ import annotations

import numpy as np

from . import backends, rules
from .core import MATERIAL_MASK, check_grid
from .materials import MaterialTable, default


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
        seed: seeds the counter-based hash behind every random choice.
        t: the step counter to start from (to continue a saved run).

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
    ) -> None:
        self.materials = default() if materials is None else materials
        if not isinstance(self.materials, MaterialTable):
            raise TypeError(
                f"materials must be a MaterialTable, got {type(self.materials).__name__}"
            )
        cells = check_grid(cells, len(self.materials))
        if not isinstance(seed, int | np.integer) or isinstance(seed, bool):
            raise TypeError(f"seed must be an integer, got {seed!r}")
        _check_count("t", t)
        self.seed = int(seed)
        self.t = int(t)
        self.rules = rules.compile(self.materials)
        backend_class = backends.resolve(backend)
        self.backend_name = backend_class.name
        self._backend = backend_class(cells, self.rules)
        self.shape: tuple[int, int, int] = cells.shape

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps (``n >= 0``)."""
        _check_count("n", n)
        if n:
            self._backend.run(self.t, int(n), self.seed)
            self.t += int(n)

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
    tally = np.bincount((cells & MATERIAL_MASK).ravel(), minlength=len(materials))
    return {m.name: int(tally[i]) for i, m in enumerate(materials)}


def _check_count(name: str, value: object) -> None:
    if isinstance(value, bool) or not isinstance(value, int | np.integer):
        raise TypeError(f"{name} must be an integer, got {value!r}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
