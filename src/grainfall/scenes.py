"""Built-in scenes: functions that return a grid (``uint8``, shape ``(nz, ny, nx)``, z up)."""

from __future__ import annotations

import numpy as np

from .core import MATERIAL_MASK
from .materials import MaterialTable, default

# Outer radius and thickness of the bowl as fractions of n, and the height of its rim: chosen
# so that the bowl has exactly the paper's 863 solid cells at n = 35.
_BOWL_RADIUS = 0.24
_BOWL_THICKNESS = 0.072
_BOWL_RIM = 0.45


def bowl_mask(n: int) -> np.ndarray:
    """Boolean ``(n, n, n)`` mask of a hemispherical solid bowl floating in the lower half."""
    centre, rim, r_out = n / 2, _BOWL_RIM * n, _BOWL_RADIUS * n
    r_in = r_out - _BOWL_THICKNESS * n
    # Only the bowl's bounding box is evaluated, so large grids need little extra memory.
    lo_xy, hi_xy = max(0, int(centre - r_out) - 1), min(n, int(centre + r_out) + 2)
    lo_z, hi_z = max(0, int(rim - r_out) - 1), min(n, int(rim) + 1)
    z, y, x = np.ogrid[lo_z:hi_z, lo_xy:hi_xy, lo_xy:hi_xy]
    d2 = (x + 0.5 - centre) ** 2 + (y + 0.5 - centre) ** 2 + (z + 0.5 - rim) ** 2
    mask = np.zeros((n, n, n), dtype=bool)
    mask[lo_z:hi_z, lo_xy:hi_xy, lo_xy:hi_xy] = (
        (d2 <= r_out**2) & (d2 >= r_in**2) & (z + 0.5 <= rim)
    )
    return mask


def bowl(n: int = 64, materials: MaterialTable | None = None) -> np.ndarray:
    """The paper's benchmark: an ``n x n x n/2`` block of sand filling the upper half of an
    ``n^3`` grid, above a floating solid bowl (863 cells at ``n = 35``, scaled with ``n``)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 4:
        raise ValueError(f"bowl size n must be an integer >= 4, got {n!r}")
    table = default() if materials is None else materials
    cells = np.full((n, n, n), table.id("void"), dtype=np.uint8)
    cells[n - n // 2 :] = table.id("sand")
    cells[bowl_mask(n)] = table.id("solid")
    return cells


def random_fill(
    shape: tuple[int, int, int], materials: MaterialTable | None = None, seed: int = 0
) -> np.ndarray:
    """Every cell an independent uniformly random material of the table, with random tags in
    the high 5 bits: the worst case for a backend (almost every block moves)."""
    table = default() if materials is None else materials
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, len(table), size=shape, dtype=np.uint8)
    tags = rng.integers(0, 256, size=shape, dtype=np.uint8) & ~np.uint8(MATERIAL_MASK)
    return ids | tags
