"""Bricks: the cubes of cells in which sparse backends (cpu, wgpu) track what changed."""

from __future__ import annotations

import numpy as np

#: Sparse stepping (cpu, wgpu) tracks the grid in bricks of ``BRICK**3`` cells.
BRICK_SHIFT = 3
BRICK = 1 << BRICK_SHIFT
#: An awake brick unchanged for this many steps is checked, and sleeps if it is quiet.
CALM_STEPS = 16


def brick_counts(shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """Bricks ``(nbrz, nbry, nbrx)`` that cover a grid of ``shape`` (``BRICK`` cells a side)."""
    return tuple(-(-int(n) // BRICK) for n in shape)


def bricks_of(cells: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The brick of each of ``cells`` (int, ``(k, 3)``, (z, y, x)), as an index into an array
    of ``brick_counts``."""
    return tuple(cells.T >> BRICK_SHIFT)


def bricks_box(lo: tuple[int, int, int], hi: tuple[int, int, int]) -> tuple[slice, slice, slice]:
    """The bricks of the cells ``lo .. hi`` (inclusive corners, (z, y, x)), as slices."""
    return tuple(
        slice(a >> BRICK_SHIFT, (b >> BRICK_SHIFT) + 1) for a, b in zip(lo, hi, strict=True)
    )
