"""The sliding pass: granular materials that stand at their own angle of repose.

A granular material with ``Material.repose`` never topples in the block rules (it falls and
sinks only). After every step ``t`` with ``levels_after(t)``, after the levelling pass, this
pass moves it instead, for each material of ``rules.sliding`` in turn (by id), on the grid as
the one before left it. :func:`slide` (numpy, written to be read) is the specification and
the reference backend's; the other backends run :func:`fast_slide` on the host (numba finds
the moves, then the same resolution), which equals it bit for bit:

1. a *surface grain* is a cell of the material under a cell it may enter (``enters``: void,
   and liquids and gases lighter than it); the cells it may enter are *open*. Cells beyond
   the grid's sides and under its floor are not open.
2. Toward each direction ``d`` of :data:`~grainfall.core.SLIDE_DIRECTIONS`, the grain is
   *unstable* when, for some ``k`` in ``1 .. SLIDE_REACH``, the ``k``-th column along ``d``
   is open from the grain's height down through more than ``limits[d, k - 1]`` cells
   (:func:`grainfall.rules.sliding_of`: the rise of the angle over that distance, to the
   nearest cell at the full reach and with a cell of roughness allowed at shorter range).
   Its *steepness* toward ``d`` is the largest ``(limits[d, k - 1] + 1) / (k |d|)`` over
   those ``k``.
3. It *can slide* toward ``d`` when, for the first ``k*`` in ``1 .. SLIDE_REACH`` whose column
   is open one cell below the grain's height, the cells at the grain's height in columns
   ``1 .. k*`` are all open; its target is that open cell under column ``k*``'s.
4. Each unstable grain that can slide goes toward its steepest such direction; of ``n``
   equally steep ones (in the order of ``SLIDE_DIRECTIONS``) it takes the ``h % n``-th, where
   ``h = cell_hash(z, y, x, slide_key(t, seed))``, so no direction is preferred.
5. Where several grains have one target, the one with the lowest cell hash (then the first
   in C order) moves. Each moving grain swaps with its target cell, tags included; it falls
   on from there in the next block steps.

A heap therefore comes to rest when no slope across ``SLIDE_REACH`` columns is steeper than
the angle (to half a cell over that reach: within 2 degrees from 25 to 60 measured), in all 8
directions alike, so it stays round; a heap steeper than 45 degrees stands because nothing
else moves the material sideways. Counts are conserved: the pass only swaps cells.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..core import MATERIAL_MASK, SLIDE_DIRECTIONS, SLIDE_REACH, cell_hash, slide_key
from ..rules import Rules, Sliding
from .hashing import cell_hash as _cell_hash

#: Open cells below a cell are counted up to this (the limits are far smaller).
RUN_CAP = 255


def slide(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """The sliding pass after step ``t`` on ``cells`` (``uint8``, ``(nz, ny, nx)``), in place;
    returns the cells it changed (``int64``, ``(k, 3)``, (z, y, x))."""
    key = slide_key(t, seed)
    moved = [slide_material(cells, sliding, key) for sliding in rules.sliding]
    return np.concatenate(moved) if moved else np.empty((0, 3), np.int64)


def fast_slide(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """:func:`slide`, with the moves found by a numba kernel; ``cells`` may be a strided view
    (a padded grid's interior)."""
    key = slide_key(t, seed)
    floor = np.zeros(cells.shape[1:], dtype=np.uint8)
    moved = []
    for sliding in rules.sliding:
        run = open_runs(cells, sliding, floor)
        grains, targets, hashes = moves(cells, run, sliding, key, first=0, z_origin=0)
        moved.append(swap_winners(cells, grains, targets, hashes))
    return np.concatenate(moved) if moved else np.empty((0, 3), np.int64)


def open_runs(cells: np.ndarray, sliding: Sliding, base: np.ndarray) -> np.ndarray:
    """Per cell of ``cells`` (``uint8``, ``(m, ny, nx)``, layers of a grid), the run of cells
    open to ``sliding``'s material from it down, at most :data:`RUN_CAP`: ``uint8``, the same
    shape; ``base`` (``uint8``, ``(ny, nx)``) is that run for the layer under them (zeros on
    the floor)."""
    return _open_runs(cells, sliding.enters, RUN_CAP, base)


def moves(
    cells: np.ndarray, run: np.ndarray, sliding: Sliding, key: int, first: int, z_origin: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-4 of the pass for one material on layers of a grid (numba): ``(grains,
    targets, hashes)`` of the moving grains (flat C-order indices into ``cells``, int64, in C
    order of the grains) and their cell hashes.

    ``cells`` (``uint8``, ``(m, ny, nx)``) are grid layers ``z_origin .. z_origin + m - 1``,
    ``run`` their :func:`open_runs`; grains are looked for in layers ``first .. m - 2`` (the
    top layer is read only as the cells over the grains under it).
    """
    return _moves(
        cells, run, np.int64(sliding.material), sliding.enters, sliding.limits, _DY, _DX,
        _STEPS, np.int64(key), np.int64(first), np.int64(z_origin),
    )  # fmt: skip


def slide_material(cells: np.ndarray, sliding: Sliding, key: int) -> np.ndarray:
    """Slide the surface grains of one material (module docstring), in place; the cells
    changed (``(k, 3)``, (z, y, x))."""
    nz, ny, nx = cells.shape
    ids = cells & MATERIAL_MASK
    open_ = sliding.enters[ids]
    surface = np.zeros(cells.shape, dtype=bool)
    surface[:-1] = (ids[:-1] == sliding.material) & open_[1:]
    z, y, x = np.nonzero(surface)
    if not z.size:
        return np.empty((0, 3), np.int64)
    reach = SLIDE_REACH
    # open cells, and the run of open cells from each cell down, padded by the reach on
    # every side with cells that are not open (beyond the grid) so columns index freely
    padded = np.zeros((nz, ny + 2 * reach, nx + 2 * reach), dtype=bool)
    padded[:, reach:-reach, reach:-reach] = open_
    run = np.zeros(padded.shape, dtype=np.uint8)
    below = np.zeros(padded.shape[1:], dtype=np.uint8)
    for layer in range(nz):
        below = np.where(padded[layer], np.minimum(below, RUN_CAP - 1) + 1, 0).astype(np.uint8)
        run[layer] = below
    py, px = y + reach, x + reach
    under = np.maximum(z - 1, 0)

    steepness = np.full((len(SLIDE_DIRECTIONS), z.size), -1.0)
    targets = np.zeros((len(SLIDE_DIRECTIONS), z.size, 3), dtype=np.int64)
    for d, (dy, dx) in enumerate(SLIDE_DIRECTIONS):
        step = math.hypot(dy, dx)
        steep = np.full(z.size, -1.0)
        clear = np.ones(z.size, dtype=bool)
        found = np.zeros(z.size, dtype=bool)
        landing = np.zeros(z.size, dtype=np.int64)
        for k in range(1, reach + 1):
            cy, cx = py + k * dy, px + k * dx
            depth = run[z, cy, cx]
            limit = sliding.limits[d, k - 1]
            steep = np.where(depth > limit, np.maximum(steep, (limit + 1) / (k * step)), steep)
            clear &= padded[z, cy, cx]
            drops = clear & ~found & (z > 0) & padded[under, cy, cx]
            landing[drops] = k
            found |= drops
        go = (steep >= 0) & found
        steepness[d, go] = steep[go]
        targets[d, :, 0] = z - 1
        targets[d, :, 1] = y + landing * dy
        targets[d, :, 2] = x + landing * dx

    h = cell_hash(z, y, x, key).astype(np.int64)
    # the steepest direction; of n equally steep ones, the (h % n)-th
    steepest = steepness.max(axis=0)
    tied = (steepness == steepest) & (steepness >= 0)
    pick = h % np.maximum(tied.sum(axis=0), 1)
    best = np.argmax(tied & (np.cumsum(tied, axis=0) - 1 == pick), axis=0)
    movers = np.flatnonzero(steepest >= 0)
    grains = np.ravel_multi_index((z[movers], y[movers], x[movers]), cells.shape)
    target = targets[best[movers], movers]
    targets_flat = np.ravel_multi_index(tuple(target.T), cells.shape) if movers.size else grains
    return swap_winners(cells, grains, targets_flat, h[movers])


def swap_winners(cells, grains, targets, hashes) -> np.ndarray:
    """Of the moves ``grains -> targets`` (flat C-order indices, int64), the winner of each
    target (the lowest hash, then the first grain) swaps; the cells changed, ``(k, 3)``."""
    if not grains.size:
        return np.empty((0, 3), np.int64)
    order = np.lexsort((grains, hashes, targets))
    first = np.r_[True, targets[order][1:] != targets[order][:-1]]
    winners = order[first]
    a = np.unravel_index(grains[winners], cells.shape)
    b = np.unravel_index(targets[winners], cells.shape)
    cells[a], cells[b] = cells[b], cells[a]
    return np.concatenate([np.stack(a, axis=1), np.stack(b, axis=1)]).astype(np.int64)


_DY = np.array([d[0] for d in SLIDE_DIRECTIONS], dtype=np.int64)
_DX = np.array([d[1] for d in SLIDE_DIRECTIONS], dtype=np.int64)
_STEPS = np.array([math.hypot(dy, dx) for dy, dx in SLIDE_DIRECTIONS])


@numba.njit(cache=True, parallel=True)
def _open_runs(cells, enters, cap, base):
    """Per cell, the run of open cells from it down (at most ``cap``), uint8; ``base``: the
    run under the first layer."""
    nz, ny, nx = cells.shape
    run = np.zeros((nz, ny, nx), dtype=np.uint8)
    for r in numba.prange(ny * nx):
        y, x = r // nx, r % nx
        below = np.int64(base[y, x])
        for z in range(nz):
            below = min(below + 1, cap) if enters[cells[z, y, x] & 7] else 0
            run[z, y, x] = below
    return run


@numba.njit(cache=True, parallel=True)
def open_run_down(cells, enters, cap, run, through):
    """Extend, per column, a run of open cells counted from above down through ``cells``
    (``uint8``, ``(m, ny, nx)``, top layer last): ``run`` (int64, ``(ny, nx)``, at most
    ``cap``) grows where ``through`` (bool, ``(ny, nx)``) still holds, which each cell that is
    not open clears; in place."""
    nz, ny, nx = cells.shape
    for r in numba.prange(ny * nx):
        y, x = r // nx, r % nx
        if not through[y, x]:
            continue
        for z in range(nz - 1, -1, -1):
            if not enters[cells[z, y, x] & 7]:
                through[y, x] = False
                break
            run[y, x] = min(run[y, x] + 1, cap)


@numba.njit(cache=True)
def _moves(cells, run, material, enters, limits, dys, dxs, steps, key, first, z_origin):
    """:func:`moves`, given the runs of open cells ``run``."""
    nz, ny, nx = cells.shape
    n_dirs, reach = limits.shape
    steepness = np.empty(n_dirs)
    landings = np.empty(n_dirs, dtype=np.int64)
    grains, targets, hashes = [], [], []
    for z in range(first, nz - 1):
        for y in range(ny):
            for x in range(nx):
                if cells[z, y, x] & 7 != material or not enters[cells[z + 1, y, x] & 7]:
                    continue
                best_steep = -1.0
                for d in range(n_dirs):
                    steep, clear, landing = -1.0, True, -1
                    for k in range(1, reach + 1):
                        cy, cx = y + k * dys[d], x + k * dxs[d]
                        inside = 0 <= cy < ny and 0 <= cx < nx
                        depth = run[z, cy, cx] if inside else 0
                        limit = limits[d, k - 1]
                        if depth > limit:
                            steep = max(steep, (limit + 1) / (k * steps[d]))
                        clear = clear and inside and enters[cells[z, cy, cx] & 7]
                        if landing < 0 and clear and z > 0 and enters[cells[z - 1, cy, cx] & 7]:
                            landing = k
                    steepness[d] = steep if landing >= 0 else -1.0
                    landings[d] = landing
                    best_steep = max(best_steep, steepness[d])
                if best_steep < 0:
                    continue
                tied = 0
                for d in range(n_dirs):
                    tied += steepness[d] == best_steep
                h = _cell_hash(z_origin + z, y, x, key)
                pick = h % tied
                for d in range(n_dirs):
                    if steepness[d] == best_steep:
                        if pick == 0:
                            ty, tx = y + landings[d] * dys[d], x + landings[d] * dxs[d]
                            grains.append((z * ny + y) * nx + x)
                            targets.append(((z - 1) * ny + ty) * nx + tx)
                            hashes.append(h)
                            break
                        pick -= 1
    return (
        np.array(grains, dtype=np.int64),
        np.array(targets, dtype=np.int64),
        np.array(hashes, dtype=np.int64),
    )
