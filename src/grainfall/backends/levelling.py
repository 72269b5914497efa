"""The levelling pass in numba, for the backends that run it on the host (cpu, wgpu).

It computes exactly what :func:`grainfall.backends.reference.level` specifies, in time and
memory that grow with the fluid's runs and surfaces rather than with the grid:

1. one parallel scan counts, for every row ``(z, y)``, the runs of the fluid along x and the
   cells it displaces, and a second one records the runs;
2. runs are joined into bodies with union-find (a body's root is its first run in C order,
   which is the reference's numbering), row by row against the rows at ``y - 1`` and ``z - 1``;
3. rows without displaceable cells hold no exit and lie under no source, so they are skipped;
   of the rest, only exits below their body's highest source and sources above their body's
   lowest exit can move, and only those are collected and sorted.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from dataclasses import dataclass

import numba
import numpy as np

from ..core import JET_ACCEPT, level_key, material_counts
from ..rules import Rules
from . import sliding
from .bricks import bricks_of
from .hashing import cell_hash as _cell_hash
from .hashing import class_key, mix32, permute

_NONE = np.int64(1) << 62


@numba.njit(cache=True, parallel=True)
def _count_rows(view, material, displaces, runs, opens):
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        z, y = r // ny, r % ny
        row = view[z, y]
        n_runs, n_open, inside = 0, 0, False
        for x in range(nx):
            m = row[x] & 7
            is_body = m == material
            if is_body and not inside:
                n_runs += 1
            inside = is_body
            if displaces[m]:
                n_open += 1
        runs[r] = n_runs
        opens[r] = n_open


@numba.njit(cache=True, parallel=True)
def _fill_runs(view, material, row_first, x0, x1):
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        i = row_first[r]
        if i == row_first[r + 1]:
            continue
        z, y = r // ny, r % ny
        row = view[z, y]
        inside = False
        for x in range(nx):
            is_body = (row[x] & 7) == material
            if is_body and not inside:
                x0[i] = x
            if inside and not is_body:
                x1[i] = x
                i += 1
            inside = is_body
        if inside:
            x1[i] = nx


@numba.njit(cache=True, inline="always")
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True)
def _join_rows(parent, row_first, x0, x1, ra, rb):
    """Union the overlapping runs of rows ``ra`` and ``rb`` (each sorted along x)."""
    i, i_end = row_first[ra], row_first[ra + 1]
    j, j_end = row_first[rb], row_first[rb + 1]
    while i < i_end and j < j_end:
        if x0[i] < x1[j] and x0[j] < x1[i]:
            a, b = _find(parent, i), _find(parent, j)
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
        if x1[i] <= x1[j]:
            i += 1
        else:
            j += 1


@numba.njit(cache=True)
def _level(view, material, displaces, key, jet_accept):
    """Level one fluid's bodies in ``view`` (uint8, (nz, ny, nx)) in place.

    Returns ``(live, moved)``: ``live`` when some body had a source above an exit (the pass
    can then move cells, for some key), and the flat indices of the cells it swapped (int64).
    """
    nz, ny, nx = view.shape
    rows = nz * ny
    run_count = np.empty(rows, dtype=np.int64)
    opens = np.empty(rows, dtype=np.int64)
    _count_rows(view, material, displaces, run_count, opens)
    row_first = np.zeros(rows + 1, dtype=np.int64)
    for r in range(rows):
        row_first[r + 1] = row_first[r] + run_count[r]
    n = row_first[rows]
    none = np.empty(0, dtype=np.int64)
    if n == 0:
        return False, none
    x0 = np.empty(n, dtype=np.int64)
    x1 = np.empty(n, dtype=np.int64)
    _fill_runs(view, material, row_first, x0, x1)
    run_row = np.empty(n, dtype=np.int64)
    for r in range(rows):
        for i in range(row_first[r], row_first[r + 1]):
            run_row[i] = r

    parent = np.arange(n)
    for r in range(rows):
        if row_first[r] == row_first[r + 1]:
            continue
        if r % ny > 0:
            _join_rows(parent, row_first, x0, x1, r, r - 1)
        if r >= ny:
            _join_rows(parent, row_first, x0, x1, r, r - ny)
    for i in range(n):
        parent[i] = _find(parent, i)  # the root: the body's first run

    # which bodies rest on something, their highest source, and whether they can move at all:
    # a body one cell thick moves only into an opening under it
    resting = np.zeros(n, dtype=np.bool_)
    holed = np.zeros(n, dtype=np.bool_)
    top = np.full(n, -1, dtype=np.int64)
    deepest = np.zeros(n, dtype=np.int64)
    for i in range(n):
        root = parent[i]
        r = run_row[i]
        z, y = r // ny, r % ny
        deepest[root] = z  # runs come in C order: the last one is the highest
        if z == 0:
            resting[root] = True
        elif not (resting[root] and holed[root]):
            below = view[z - 1, y]
            for x in range(x0[i], x1[i]):
                m = below[x] & 7
                if displaces[m]:
                    holed[root] = True
                elif m != material:
                    resting[root] = True
        if z + 1 < nz and opens[r + ny] > 0 and z > top[root]:
            above = view[z + 1, y]
            for x in range(x0[i], x1[i]):
                if displaces[above[x] & 7]:
                    top[root] = z
                    break
    # per run, the highest source of its body where that body can move (else -1)
    run_top = np.empty(n, dtype=np.int64)
    row_top = np.full(rows, -1, dtype=np.int64)
    for i in range(n):
        root = parent[i]
        z_first = run_row[root] // ny
        movable = resting[root] and (deepest[root] > z_first or holed[root])
        run_top[i] = top[root] if movable else -1
        r = run_row[i]
        if run_top[i] > row_top[r]:
            row_top[r] = run_top[i]

    # exits below their body's highest source; the lowest exit of each body
    scratch = np.full(nx, _NONE, dtype=np.int64)
    scratch_top = np.empty(nx, dtype=np.int64)
    lowest = np.full(n, nz, dtype=np.int64)
    exit_cap = 1024
    exit_flat = np.empty(exit_cap, dtype=np.int64)
    exit_owner = np.empty(exit_cap, dtype=np.int64)
    n_exits = 0
    for r in range(rows):
        if opens[r] == 0:
            continue
        z, y = r // ny, r % ny
        # an exit needs a movable body beside it whose highest source lies above this row
        best = row_top[r]
        if y > 0:
            best = max(best, row_top[r - 1])
        if y + 1 < ny:
            best = max(best, row_top[r + 1])
        if z > 0:
            best = max(best, row_top[r - ny])
        if z + 1 < nz:
            best = max(best, row_top[r + ny])
        if best <= z:
            continue
        lo, hi = nx, 0
        for k in range(5):
            zz = z + (-1 if k == 3 else 1 if k == 4 else 0)
            yy = y + (-1 if k == 1 else 1 if k == 2 else 0)
            if zz < 0 or zz >= nz or yy < 0 or yy >= ny:
                continue
            rr = zz * ny + yy
            grow = 1 if k == 0 else 0
            for i in range(row_first[rr], row_first[rr + 1]):
                owner = parent[i]
                a, b = max(0, x0[i] - grow), min(nx, x1[i] + grow)
                lo, hi = min(lo, a), max(hi, b)
                for x in range(a, b):
                    if owner < scratch[x]:
                        scratch[x] = owner
                        scratch_top[x] = run_top[i]
        row = view[z, y]
        for x in range(lo, hi):
            owner = scratch[x]
            if owner == _NONE:
                continue
            scratch[x] = _NONE
            if z < scratch_top[x] and displaces[row[x] & 7]:
                if n_exits == exit_cap:
                    exit_cap *= 2
                    exit_flat = _grow(exit_flat, exit_cap)
                    exit_owner = _grow(exit_owner, exit_cap)
                exit_flat[n_exits] = r * nx + x
                exit_owner[n_exits] = owner
                n_exits += 1
                if z < lowest[owner]:
                    lowest[owner] = z
    if n_exits == 0:
        return False, none

    # sources above their body's lowest exit
    src_flat = np.empty(1024, dtype=np.int64)
    src_owner = np.empty(1024, dtype=np.int64)
    n_src = 0
    for i in range(n):
        root = parent[i]
        r = run_row[i]
        z, y = r // ny, r % ny
        if run_top[i] < 0 or z + 1 >= nz or opens[r + ny] == 0 or z <= lowest[root]:
            continue
        above = view[z + 1, y]
        for x in range(x0[i], x1[i]):
            if displaces[above[x] & 7]:
                if n_src == src_flat.size:
                    src_flat = _grow(src_flat, 2 * n_src)
                    src_owner = _grow(src_owner, 2 * n_src)
                src_flat[n_src] = r * nx + x
                src_owner[n_src] = root
                n_src += 1
    if n_src == 0:
        return False, none

    src = _by_owner(src_flat[:n_src], src_owner[:n_src], ny, nx, nz, key, True)
    ext = _by_owner(exit_flat[:n_exits], exit_owner[:n_exits], ny, nx, nz, key, False)
    # decide every move on the grid as the pass found it, then swap
    move_src = np.empty(min(n_src, n_exits), dtype=np.int64)
    move_exit = np.empty(min(n_src, n_exits), dtype=np.int64)
    moves = 0
    live = False
    i = j = 0
    while i < n_src and j < n_exits:
        a, b = src_owner[src[i]], exit_owner[ext[j]]
        if a < b:
            i += 1
            continue
        if b < a:
            j += 1
            continue
        # the same body: pair in order while the source lies higher than the exit
        i_end, j_end = i, j
        while i_end < n_src and src_owner[src[i_end]] == a:
            i_end += 1
        while j_end < n_exits and exit_owner[ext[j_end]] == a:
            j_end += 1
        for k in range(min(i_end - i, j_end - j)):
            fs, fe = src_flat[src[i + k]], exit_flat[ext[j + k]]
            zs, ze = fs // (ny * nx), fe // (ny * nx)
            if zs <= ze:
                break
            live = True
            ye, xe = (fe // nx) % ny, fe % nx
            if ze > 0 and displaces[view[ze - 1, ye, xe] & 7]:  # an open exit: a jet
                bits = mix32(_cell_hash(ze, ye, xe, key)) & 0xFFFF
                if bits >= jet_accept[min(zs - ze, jet_accept.size - 1)]:
                    continue
            move_src[moves] = fs
            move_exit[moves] = fe
            moves += 1
        i, j = i_end, j_end
    moved = np.empty(2 * moves, dtype=np.int64)
    for k in range(moves):
        fs, fe = move_src[k], move_exit[k]
        zs, ys, xs = fs // (ny * nx), (fs // nx) % ny, fs % nx
        ze, ye, xe = fe // (ny * nx), (fe // nx) % ny, fe % nx
        v = view[zs, ys, xs]
        view[zs, ys, xs] = view[ze, ye, xe]
        view[ze, ye, xe] = v
        moved[2 * k], moved[2 * k + 1] = fs, fe
    return live, moved


@numba.njit(cache=True)
def _grow(a, size):
    out = np.empty(size, dtype=a.dtype)
    out[: a.size] = a
    return out


@numba.njit(cache=True)
def _by_owner(flat, owner, ny, nx, nz, key, highest_first):
    """Order of the cells ``flat`` (C order, ascending) by owner, height, then, within one
    height of one owner, :func:`~grainfall.core.permute` of their C-order numbers."""
    size = flat.size
    sort_key = np.empty(size, dtype=np.int64)
    for i in range(size):
        z = flat[i] // (ny * nx)
        sort_key[i] = owner[i] * nz + ((nz - 1 - z) if highest_first else z)
    by_key = np.argsort(sort_key, kind="mergesort")  # stable: C order within a height
    order = np.empty(size, dtype=np.int64)
    exits = 0 if highest_first else 1
    a = 0
    while a < size:
        b = a + 1
        while b < size and sort_key[by_key[b]] == sort_key[by_key[a]]:
            b += 1
        k = class_key(key, flat[by_key[a]] // (ny * nx), exits)
        for r in range(b - a):
            order[a + permute(r, b - a, k)] = by_key[a + r]
        a = b
    return order


@dataclass(frozen=True)
class PassResult:
    """What one levelling pass did.

    Attributes:
        moved: ``(k, 3)`` int64 ``(z, y, x)`` of the cells it swapped (each move is 2 cells).
        settled: no body of any fluid had a source above an exit and no grain slid, so the
            passes moved nothing and move nothing, whatever their keys, until some cell
            changes.
    """

    moved: np.ndarray
    settled: bool


def level(
    view: np.ndarray,
    rules: Rules,
    t: int,
    seed: int,
    awake: np.ndarray | None = None,
    present: Collection[int] | None = None,
) -> PassResult:
    """The levelling pass after step ``t`` on ``view`` (uint8, (nz, ny, nx)), in place, and
    the sliding pass after it (:mod:`grainfall.backends.sliding`).

    ``view`` may be a strided view (such as a padded grid's interior). ``awake``: a sparse
    backend's map of the bricks changed lately (``uint8``, :func:`~grainfall.backends.bricks.
    brick_counts` of the grid), which spares the sliding pass the grains far from them; None
    looks at every grain. ``present``: the ids of the materials the grid holds, where the
    caller knows them (a pass over a material that is absent is skipped). The result is the
    same.
    """
    if present is not None:
        rules = dataclasses.replace(
            rules,
            levelling=tuple(f for f in rules.levelling if f.material in present),
            sliding=tuple(s for s in rules.sliding if s.material in present),
        )
    key = level_key(t, seed)
    nz, ny, nx = view.shape
    settled = True
    moved = []
    for fluid in rules.levelling:
        target = view[::-1] if fluid.rises else view
        live, flat = _level(
            target, np.int64(fluid.material), fluid.displaces, np.int64(key), JET_ACCEPT
        )
        settled &= not live
        z, y, x = np.unravel_index(flat, (nz, ny, nx))
        moved.append(np.stack([nz - 1 - z if fluid.rises else z, y, x], axis=1))
    if awake is not None and rules.sliding:  # the grains beside the fluids' moves look again
        awake = awake.copy()
        for cells in moved:
            awake[bricks_of(cells)] = 1
    slid = sliding.fast_slide(view, rules, t, seed, awake)  # the grains with an angle of repose
    settled &= not slid.size
    cells = np.concatenate([*moved, slid])
    return PassResult(cells.astype(np.int64, copy=False), settled)


def pass_materials_in(cells: np.ndarray, rules: Rules) -> frozenset[int]:
    """The ids of the materials in ``cells`` that the levelling or the sliding pass moves."""
    movers = [f.material for f in rules.levelling] + [s.material for s in rules.sliding]
    if not movers:
        return frozenset()
    present = material_counts(cells)
    return frozenset(m for m in movers if present[m])
