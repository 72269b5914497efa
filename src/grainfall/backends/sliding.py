"""The sliding pass: granular materials that stand at their own angle of repose.

A granular material with ``Material.repose`` never topples in the block rules (it falls and
sinks only). After every step ``t`` with ``levels_after(t)``, after the levelling pass, this
pass moves it instead, for each material of ``rules.sliding`` in turn (by id), on the grid as
the one before left it. :func:`slide` (numpy, written to be read) is the specification and
the reference backend's; the other backends run :func:`fast_slide` on the host (numba finds
the moves, then the same resolution), which equals it bit for bit:

1. a *resting grain* is a cell of the material over a cell it may not enter (``enters``:
   void, and liquids and gases lighter than it); the cells it may enter are *open*. A grain
   over an open cell falls in the block steps instead. Cells beyond the grid's sides and
   under its floor are not open.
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
4. Each unstable resting grain that can slide would go toward its steepest such direction;
   of ``n`` equally steep ones (in the order of ``SLIDE_DIRECTIONS``) it takes the ``h %
   n``-th, where ``h = cell_hash(z, y, x, slide_key(t, seed))``, so no direction is
   preferred.
5. A grain waits when the grain under it would slide too (of a stack of sliding grains,
   only the lowest slides: the rest would lose their footing, and a stream landing on a heap
   spreads where it lands) or when its target rests on one (it would land on a grain that
   leaves). Of the others, where several have one target, the one with the lowest cell hash
   (then the first in C order) moves. Each moving grain swaps with its target cell, tags
   included; it falls on from there in the next block steps.

A heap therefore comes to rest when no slope across ``SLIDE_REACH`` columns is steeper than
the angle (to half a cell over that reach: within 1.5 degrees from 25 to 60 measured), in all 8
directions alike, so it stays round; a heap steeper than 45 degrees stands because nothing
else moves the material sideways. Counts are conserved: the pass only swaps cells.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from ..core import MATERIAL_MASK, SLIDE_DIRECTIONS, SLIDE_REACH, cell_hash, slide_key
from ..rules import Rules, Sliding
from .bricks import BRICK, brick_counts, bricks_of
from .hashing import cell_hash as _cell_hash

#: Open cells below a cell are counted up to this (the limits are far smaller).
RUN_CAP = 255


def slide(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """The sliding pass after step ``t`` on ``cells`` (``uint8``, ``(nz, ny, nx)``), in place;
    returns the cells it changed (``int64``, ``(k, 3)``, (z, y, x))."""
    key = slide_key(t, seed)
    moved = [slide_material(cells, sliding, key) for sliding in rules.sliding]
    return np.concatenate(moved) if moved else np.empty((0, 3), np.int64)


def fast_slide(
    cells: np.ndarray,
    rules: Rules,
    t: int,
    seed: int,
    awake: np.ndarray | None = None,
    aux: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`slide`, with the moves found by a numba kernel; ``cells`` may be a strided view
    (a padded grid's interior). Returns ``(moved, waiting)``: the cells changed (as
    :func:`slide` gives them) and the grains that would slide but waited or lost their
    target (``(k, 3)`` int64, (z, y, x)).

    ``awake`` (``uint8``, one per brick of ``BRICK**3`` cells, (z, y, x)): the bricks whose
    cells changed lately, at least since the last passes (a sparse backend's map, with the
    bricks of the levelling pass's moves set) and those of the grains that waited at the last
    pass, or None to look at every grain. A grain whose neighbourhood (:func:`reach`) holds
    no such brick was stable at the last pass (it would not slide) and nothing it reads
    changed since, so it is not looked at; the result is the same. A grain that waited must
    be looked at again even where nothing near it changed: only the lowest grain of a stack
    of sliding grains moves, and the stack above it may rest unchanged for many steps. So the
    backend keeps the bricks of ``waiting`` awake. ``awake`` is updated with the bricks of
    each material's moves, for the next material. ``aux``: the cells' aux bytes (``cells``'
    shape), which the moves carry with their grains, or None.
    """
    key = slide_key(t, seed)
    floor = np.zeros(cells.shape[1:], dtype=np.uint8)
    moved, waiting = [], []
    for sliding in rules.sliding:
        near = None
        if awake is not None:
            below, beside = reach(sliding)
            near = _near(awake, -(-below // BRICK), -(-beside // BRICK))
        grains, targets, hashes = moves(cells, floor, sliding, key, 0, 0, near)
        moving = winners(grains, targets, hashes, cells.shape[1] * cells.shape[2], fast=True)
        if aux is not None:
            swap_pairs(aux, grains[moving], targets[moving])
        changed = swap_pairs(cells, grains[moving], targets[moving])
        if awake is not None and changed.size:  # the next material looks beside these moves
            awake[bricks_of(changed)] = 1
        moved.append(changed)
        stayed = np.delete(grains, moving)
        waiting.append(np.stack(np.unravel_index(stayed, cells.shape), axis=1))
    none = np.empty((0, 3), np.int64)
    return tuple(np.concatenate(c).astype(np.int64) if c else none for c in (moved, waiting))


def reach(sliding: Sliding) -> tuple[int, int]:
    """How far a grain's move reads: ``(down, across)`` cells from it (the grains whose moves
    make it wait lie within that too)."""
    return int(sliding.limits.max()) + 1, SLIDE_REACH


def moves(
    cells: np.ndarray,
    base: np.ndarray,
    sliding: Sliding,
    key: int,
    first: int,
    z_origin: int,
    near: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 1-4 of the pass for one material on layers of a grid (numba): ``(grains,
    targets, hashes)`` of the grains that would move (flat C-order indices into ``cells``,
    int64) and their cell hashes; :func:`winners` says which do.

    ``cells`` (``uint8``, ``(m, ny, nx)``) are grid layers ``z_origin .. z_origin + m - 1``;
    ``base`` (``uint8``, ``(ny, nx)``): per column, the run of open cells down from the layer
    under them (zeros on the floor, at most :data:`RUN_CAP`). Grains are looked for in layers
    ``first .. m - 1``, in the bricks of ``BRICK**3`` cells that ``near`` (``uint8``, one per
    brick) sets, or in all.
    """
    if near is None:
        near = np.ones(brick_counts(cells.shape), dtype=np.uint8)
    return _moves(
        cells, base, np.int64(sliding.material), sliding.enters, sliding.limits,
        _by_steepness(sliding), _DY, _DX, _STEPS, np.int64(key), np.int64(first),
        np.int64(z_origin), near, np.int64(BRICK),
    )  # fmt: skip


def _by_steepness(sliding: Sliding) -> np.ndarray:
    """Per direction, the distances ``k - 1`` from the steepest instability to the least (by
    the very floats the pass compares, ties in distance order): ``int64``, ``(directions,
    SLIDE_REACH)``."""
    k = np.arange(1, SLIDE_REACH + 1)
    ratios = (sliding.limits + 1) / (k[None, :] * _STEPS[:, None])
    return np.argsort(-ratios, axis=1, kind="stable").astype(np.int64)


def slide_material(cells: np.ndarray, sliding: Sliding, key: int) -> np.ndarray:
    """Slide the resting grains of one material (module docstring), in place; the cells
    changed (``(k, 3)``, (z, y, x))."""
    nz, ny, nx = cells.shape
    ids = cells & MATERIAL_MASK
    open_ = sliding.enters[ids]
    resting = np.zeros(cells.shape, dtype=bool)
    resting[1:] = (ids[1:] == sliding.material) & ~open_[:-1]
    z, y, x = np.nonzero(resting)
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
    under = z - 1  # resting grains lie over a layer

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
            drops = clear & ~found & padded[under, cy, cx]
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


def winners(
    grains: np.ndarray,
    targets: np.ndarray,
    hashes: np.ndarray,
    layer: int,
    leaving: np.ndarray | None = None,
    fast: bool = False,
) -> np.ndarray:
    """Step 5: which of the moves ``grains -> targets`` (flat C-order indices of one grid,
    int64, a layer ``layer`` cells apart) happen, as indices into them.

    A move waits when its grain or its target rests on a grain that would move too (one of
    ``grains``, or of ``leaving``: more grains that would, beyond these); of the rest, the
    move of each target with the lowest hash, then the first grain, happens. ``fast``: in
    numba (the same moves, in another order) instead of numpy.
    """
    movers = grains if leaving is None else np.concatenate([grains, leaving])
    if fast:
        return _winners(grains, targets, hashes, np.int64(layer), movers.astype(np.int64))
    waits = np.isin(targets - layer, movers) | np.isin(grains - layer, movers)
    order = np.flatnonzero(~waits)
    order = order[np.lexsort((grains[order], hashes[order], targets[order]))]
    first = np.r_[True, targets[order][1:] != targets[order][:-1]]
    return order[first[: order.size]]


@numba.njit(cache=True)
def _winners(grains, targets, hashes, layer, movers):
    """:func:`winners` in numba: the ``movers`` (``grains`` and those leaving) marked in a
    bitmap over the cells they span for the waits, then the moves sorted by target for the
    contests."""
    standing = np.empty(grains.size, dtype=np.int64)
    if grains.size == 0:
        return standing
    lo = min(movers.min(), targets.min() - layer)
    hi = max(movers.max(), targets.max() - layer)
    marks = np.zeros((hi - lo) // 8 + 1, dtype=np.uint8)
    for c in movers:
        marks[(c - lo) >> 3] |= np.uint8(1 << ((c - lo) & 7))
    n = 0
    for i in range(grains.size):
        under_target, under_grain = targets[i] - layer - lo, grains[i] - layer - lo
        if under_target >= 0 and marks[under_target >> 3] & (1 << (under_target & 7)):
            continue  # it would land on a grain that leaves
        if under_grain >= 0 and marks[under_grain >> 3] & (1 << (under_grain & 7)):
            continue  # it rests on a grain that leaves
        standing[n] = i
        n += 1
    standing = standing[:n]
    by_target = standing[np.argsort(targets[standing])]  # ties: the lowest hash, then grain
    out = np.empty(n, dtype=np.int64)
    won = 0
    i = 0
    while i < n:
        best = by_target[i]
        j = i + 1
        while j < n and targets[by_target[j]] == targets[best]:
            other = by_target[j]
            if hashes[other] < hashes[best] or (
                hashes[other] == hashes[best] and grains[other] < grains[best]
            ):
                best = other
            j += 1
        out[won] = best
        won += 1
        i = j
    return out[:won]


def swap_winners(cells, grains, targets, hashes) -> np.ndarray:
    """Swap the :func:`winners` of the moves ``grains -> targets`` (flat C-order indices into
    ``cells``, int64) with their targets; the cells changed, ``(k, 3)``."""
    moving = winners(grains, targets, hashes, cells.shape[1] * cells.shape[2])
    a = np.unravel_index(grains[moving], cells.shape)
    b = np.unravel_index(targets[moving], cells.shape)
    cells[a], cells[b] = cells[b], cells[a]
    return np.concatenate([np.stack(a, axis=1), np.stack(b, axis=1)]).astype(np.int64)


@numba.njit(cache=True)
def swap_pairs(cells, grains, targets):
    """Swap each of ``grains`` with its target (flat C-order indices into ``cells``, which may
    be a strided view); the cells changed, ``(2k, 3)`` (z, y, x): the grains', then the
    targets'."""
    _, ny, nx = cells.shape
    changed = np.empty((2 * grains.size, 3), dtype=np.int64)
    for i in range(grains.size):
        a, b = grains[i], targets[i]
        za, ya, xa = a // (ny * nx), (a // nx) % ny, a % nx
        zb, yb, xb = b // (ny * nx), (b // nx) % ny, b % nx
        cells[za, ya, xa], cells[zb, yb, xb] = cells[zb, yb, xb], cells[za, ya, xa]
        changed[i, 0], changed[i, 1], changed[i, 2] = za, ya, xa
        k = grains.size + i
        changed[k, 0], changed[k, 1], changed[k, 2] = zb, yb, xb
    return changed


_DY = np.array([d[0] for d in SLIDE_DIRECTIONS], dtype=np.int64)
_DX = np.array([d[1] for d in SLIDE_DIRECTIONS], dtype=np.int64)
_STEPS = np.array([math.hypot(dy, dx) for dy, dx in SLIDE_DIRECTIONS])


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


@numba.njit(cache=True, parallel=True)
def _near(awake, below, beside):
    """The bricks level with an awake brick or within ``below`` bricks over it, and within
    ``beside`` beside it: those whose grains may read one (uint8, the shape of ``awake``)."""
    nbz, nby, nbx = awake.shape
    near = np.zeros_like(awake)
    for bz in numba.prange(nbz):
        for by in range(nby):
            for bx in range(nbx):
                found = False
                for z in range(max(bz - below, 0), bz + 1):
                    for y in range(max(by - beside, 0), min(by + beside, nby - 1) + 1):
                        for x in range(max(bx - beside, 0), min(bx + beside, nbx - 1) + 1):
                            if awake[z, y, x]:
                                found = True
                                break
                        if found:
                            break
                    if found:
                        break
                near[bz, by, bx] = found
    return near


@numba.njit(cache=True, inline="always")
def _deeper(cells, base, enters, z, y, x, limit):
    """Whether column ``(y, x)`` is open from layer ``z`` down through more than ``limit``
    cells (below layer 0, ``base`` counts them)."""
    for i in range(limit + 1):
        if z - i < 0:
            return i + base[y, x] > limit
        if not enters[cells[z - i, y, x] & 7]:
            return False
    return True


@numba.njit(cache=True, inline="always")
def _move_of(cells, base, enters, limits, by_steepness, dys, dxs, steps, key, z_origin, z, y, x,
             steepness, landings):  # fmt: skip
    """Steps 2-4 for the resting grain ``(z, y, x)`` (``0 < z``): ``(target,
    hash)``, the flat index of its target, or ``-1`` where it does not move; ``steepness``
    and ``landings`` are scratch, one per direction."""
    ny, nx = cells.shape[1], cells.shape[2]
    n_dirs, reach = limits.shape
    best = -1.0
    for d in range(n_dirs):
        steepness[d], landings[d] = -1.0, -1
        k = by_steepness[d, 0] + 1
        if (limits[d, k - 1] + 1) / (k * steps[d]) < best:
            continue  # not even its steepest distance ties the best direction so far
        # where it would land, first: most directions end there
        for k in range(1, reach + 1):
            cy, cx = y + k * dys[d], x + k * dxs[d]
            if not (0 <= cy < ny and 0 <= cx < nx) or not enters[cells[z, cy, cx] & 7]:
                break
            if enters[cells[z - 1, cy, cx] & 7]:
                landings[d] = k
                break
        if landings[d] < 0:
            continue
        # the steepest unstable distance: the first one in steepest order, of those that
        # would tie the best direction so far at least (a less steep one cannot matter)
        for j in range(reach):
            k = by_steepness[d, j] + 1
            limit = limits[d, k - 1]
            ratio = (limit + 1) / (k * steps[d])
            if ratio < best:
                break
            cy, cx = y + k * dys[d], x + k * dxs[d]
            if 0 <= cy < ny and 0 <= cx < nx and _deeper(cells, base, enters, z, cy, cx, limit):
                steepness[d] = ratio
                break
        best = max(best, steepness[d])
    if best < 0:
        return -1, 0
    tied = 0
    for d in range(n_dirs):
        tied += steepness[d] == best
    h = _cell_hash(z_origin + z, y, x, key)
    pick = h % tied
    for d in range(n_dirs):
        if steepness[d] == best:
            if pick == 0:
                ty, tx = y + landings[d] * dys[d], x + landings[d] * dxs[d]
                return ((z - 1) * ny + ty) * nx + tx, h
            pick -= 1
    return -1, 0


@numba.njit(cache=True, parallel=True)
def _scan_moves(cells, base, material, enters, limits, by_steepness, dys, dxs, steps, key, first,
                z_origin, scan, brick, offsets, grains, targets, hashes, counts):  # fmt: skip
    """Per row of bricks (of ``brick**3`` cells; ``scan`` sets those to look in), the moves
    of its resting grains with an open neighbour, written from ``offsets[row]`` on (room
    for every cell of its bricks), their number into ``counts[row]``.

    A brick's layer is looked at through a bitmask of the open cells around it (``brick +
    2`` rows of ``brick + 2`` bits), so a grain's eight neighbours cost a few bit operations
    and a layer without a grain of the material costs one read per cell."""
    nz, ny, nx = cells.shape
    n_dirs = limits.shape[0]
    nbz, nby, nbx = scan.shape
    for row in numba.prange(nbz * nby):
        bz, by = row // nby, row % nby
        steepness = np.empty(n_dirs)
        landings = np.empty(n_dirs, dtype=np.int64)
        around = np.empty(brick + 2, dtype=np.int64)  # bit j of row i: (y0 - 1 + i, x0 - 1 + j)
        i = offsets[row]
        y0 = by * brick
        for bx in range(nbx):
            if not scan[bz, by, bx]:
                continue
            x0 = bx * brick
            y_end, x_end = min(ny, y0 + brick), min(nx, x0 + brick)
            for z in range(max(first, bz * brick, 1), min(nz, (bz + 1) * brick)):
                grains_here = False
                for y in range(y0, y_end):
                    for x in range(x0, x_end):
                        grains_here |= cells[z, y, x] & 7 == material
                if not grains_here:
                    continue
                any_open = 0
                for r in range(brick + 2):
                    y = y0 - 1 + r
                    bits = 0
                    if 0 <= y < ny:
                        for c in range(brick + 2):
                            x = x0 - 1 + c
                            if 0 <= x < nx and enters[cells[z, y, x] & 7]:
                                bits |= 1 << c
                    around[r] = bits
                    any_open |= bits
                if any_open == 0:
                    continue  # no grain of this layer has an open neighbour
                for y in range(y0, y_end):
                    r = y - y0 + 1
                    for x in range(x0, x_end):
                        if cells[z, y, x] & 7 != material or enters[cells[z - 1, y, x] & 7]:
                            continue  # not a resting grain
                        c = x - x0  # bits c .. c + 2 of rows r - 1 .. r + 1: the 3x3 around
                        ring = ((around[r - 1] | around[r + 1]) >> c) & 7
                        ring |= (around[r] >> c) & 5
                        if ring == 0:
                            continue  # a grain slides only past an open neighbour
                        target, h = _move_of(
                            cells, base, enters, limits, by_steepness, dys, dxs, steps, key,
                            z_origin, z, y, x, steepness, landings,
                        )  # fmt: skip
                        if target >= 0:
                            grains[i] = (z * ny + y) * nx + x
                            targets[i] = target
                            hashes[i] = h
                            i += 1
        counts[row] = i - offsets[row]


@numba.njit(cache=True)
def _compact(grains, targets, hashes, offsets, counts):
    """The moves written row by row at ``offsets`` (``counts`` in each), packed together."""
    total = counts.sum()
    out = (np.empty(total, np.int64), np.empty(total, np.int64), np.empty(total, np.int64))
    n = 0
    for row in range(counts.size):
        for i in range(offsets[row], offsets[row] + counts[row]):
            out[0][n], out[1][n], out[2][n] = grains[i], targets[i], hashes[i]
            n += 1
    return out


def _moves(cells, base, material, enters, limits, by_steepness, dys, dxs, steps, key, first,
           z_origin, scan, brick):  # fmt: skip
    """:func:`moves`, for the grains in the bricks of ``brick**3`` cells that ``scan`` sets
    (``by_steepness[d]``: the distances ``k - 1`` by falling ``(limits[d, k - 1] + 1) / k``),
    in parallel per row of bricks, each into room for all its cells (untouched room costs
    no memory), then packed."""
    room = scan.reshape(scan.shape[0] * scan.shape[1], -1).sum(axis=1).astype(np.int64)
    room *= brick**3
    offsets = np.cumsum(room) - room
    counts = np.zeros(room.size, dtype=np.int64)
    grains, targets, hashes = (np.empty(int(room.sum()), dtype=np.int64) for _ in range(3))
    _scan_moves(cells, base, material, enters, limits, by_steepness, dys, dxs, steps, key, first,
                z_origin, scan, brick, offsets, grains, targets, hashes, counts)  # fmt: skip
    return _compact(grains, targets, hashes, offsets, counts)
