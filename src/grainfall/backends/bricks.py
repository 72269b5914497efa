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


#: A GPU backend's state word of a brick (``step.wgsl``, ``passes.wgsl``; the cpu backend
#: keeps the same facts in byte planes): awake; marked (a cell of it changed in this step or
#: pass, folded into awake after it); listed (in the work set of the pass running now); the
#: calm steps from :data:`CALM_SHIFT` (5 bits); from :data:`CHANGED_SHIFT`, bit ``m``: a cell
#: changed since material ``m``'s last levelling pass; from :data:`HOLDS_SHIFT`, bit ``m``: the
#: brick may hold material ``m`` (a superset, made exact when the brick falls asleep).
AWAKE = 1 << 0
MARKED = 1 << 1
LISTED = 1 << 2
CALM_SHIFT = 8
CALM_BITS = 5
CHANGED_SHIFT = 16
HOLDS_SHIFT = 24


def holds(cells: np.ndarray) -> np.ndarray:
    """What each brick of ``cells`` (``uint8``, ``(nz, ny, nx)``) holds: bit ``m`` set where a
    cell of material ``m`` lies in it. ``uint32``, :func:`brick_counts`, (z, y, x)."""
    nbz, nby, nbx = brick_counts(cells.shape)
    out = np.zeros((nbz, nby, nbx), dtype=np.uint32)
    for bz in range(nbz):  # a layer of bricks at a time: no copy of the grid
        layer = cells[bz * BRICK : (bz + 1) * BRICK] & 7
        pad = [(0, BRICK - layer.shape[0]), (0, nby * BRICK - cells.shape[1]),
               (0, nbx * BRICK - cells.shape[2])]  # fmt: skip
        # padding repeats a cell of the brick beside it: it adds no material the brick lacks
        blocks = np.pad(layer, pad, mode="edge").reshape(BRICK, nby, BRICK, nbx, BRICK)
        for m in np.unique(layer):
            present = (blocks == m).any(axis=(0, 2, 4))
            out[bz] |= present.astype(np.uint32) << np.uint32(m)
    return out
