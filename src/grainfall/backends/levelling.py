"""The levelling pass in numba, for the backends that run it on the host (the cpu backend,
and a GPU backend whose grid is too large for its device passes).

It computes exactly what :func:`grainfall.backends.reference.level_fluid` specifies, in time that
grows with the fluid's runs and surfaces rather than with the grid:

1. two parallel scans find, per row ``(z, y)``, the runs along x of the fluid and of the
   cells it displaces (*open* runs);
2. fluid runs are joined into bodies with union-find (a body's root is its first run in C
   order, which is the reference's numbering), row by row against the rows at ``y - 1`` and
   ``z - 1``; whether a body rests, its highest source and whether it can move at all come
   from cutting each run with the runs of the rows under and over it;
3. per row in parallel, its open runs cut with the fluid runs beside them give the exits
   (below their body's highest source), and its fluid runs cut with the open runs over them
   the sources (above their body's lowest exit), in C order; only those can move, so only
   those are put in order (:func:`_by_owner`) and paired.
"""

from __future__ import annotations

import numba
import numpy as np

from .hashing import cell_hash as _cell_hash
from .hashing import class_key, mix32, permute

_NONE = np.int64(1) << 62


@numba.njit(cache=True, parallel=True)
def _count_rows(view, material, displaces, counts):
    """Per row ``r = z * ny + y``: the runs along x of the fluid (``counts[0, r]``) and of the
    cells it displaces (``counts[1, r]``)."""
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        row = view[r // ny, r % ny]
        runs, opens, last = 0, 0, -1  # last: 0 fluid, 1 displaced, -1 neither
        for x in range(nx):
            m = row[x] & 7
            kind = 0 if m == material else (1 if displaces[m] else -1)
            if kind != last:
                if kind == 0:
                    runs += 1
                elif kind == 1:
                    opens += 1
                last = kind
        counts[0, r] = runs
        counts[1, r] = opens


@numba.njit(cache=True, parallel=True)
def _fill_runs(view, material, displaces, first, x0, x1):
    """The runs ``[x0, x1)`` of every row, from ``first[kind, r]``: kind 0 the fluid's, kind 1
    the displaced cells'."""
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        row = view[r // ny, r % ny]
        at_fluid, at_open = first[0, r], first[1, r]
        last = -1
        for x in range(nx + 1):
            kind = -1
            if x < nx:
                m = row[x] & 7
                kind = 0 if m == material else (1 if displaces[m] else -1)
            if kind == last:
                continue
            if last == 0:
                x1[0, at_fluid - 1] = x
            elif last == 1:
                x1[1, at_open - 1] = x
            if kind == 0:
                x0[0, at_fluid] = x
                at_fluid += 1
            elif kind == 1:
                x0[1, at_open] = x
                at_open += 1
            last = kind


@numba.njit(cache=True)
def _grow(a, size):
    out = np.empty(size, dtype=a.dtype)
    out[: a.size] = a
    return out


@numba.njit(cache=True, inline="always")
def find_root(parent, a):
    """The root of ``a`` in the union-find forest ``parent`` (int64), halving the path."""
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@numba.njit(cache=True)
def _join_rows(parent, first, x0, x1, ra, rb):
    """Union the overlapping fluid runs of rows ``ra`` and ``rb`` (each sorted along x)."""
    i, i_end = first[0, ra], first[0, ra + 1]
    j, j_end = first[0, rb], first[0, rb + 1]
    while i < i_end and j < j_end:
        if x0[0, i] < x1[0, j] and x0[0, j] < x1[0, i]:
            a, b = find_root(parent, i), find_root(parent, j)
            if a < b:
                parent[b] = a
            elif b < a:
                parent[a] = b
        if x1[0, i] <= x1[0, j]:
            i += 1
        else:
            j += 1


@numba.njit(cache=True, inline="always")
def _covered(first, x0, x1, r, kind, j, a, b):
    """Cells of row ``r``'s runs of ``kind`` in ``[a, b)``, looking from run ``j`` on (the
    runs before it end at or before ``a``); returns ``(cells, the first run that may reach
    past a later a)``."""
    end = first[kind, r + 1]
    while j < end and x1[kind, j] <= a:
        j += 1
    n = 0
    k = j
    while k < end and x0[kind, k] < b:
        n += min(b, x1[kind, k]) - max(a, x0[kind, k])
        k += 1
    return n, j


@numba.njit(cache=True)
def _bodies(nz, ny, first, x0, x1):
    """Per fluid run, its body's root (the body's first run in C order, the reference's
    numbering); per root, its body's highest source, or -1 where the body cannot move (it
    does not rest, or it is one cell thick and has no opening under it)."""
    rows = nz * ny
    n = first[0, rows]
    run_row = np.empty(n, dtype=np.int64)
    for r in range(rows):
        for i in range(first[0, r], first[0, r + 1]):
            run_row[i] = r
    parent = np.arange(n)
    for r in range(rows):
        if first[0, r] == first[0, r + 1]:
            continue
        if r % ny > 0:
            _join_rows(parent, first, x0, x1, r, r - 1)
        if r >= ny:
            _join_rows(parent, first, x0, x1, r, r - ny)
    for i in range(n):
        parent[i] = find_root(parent, i)
    resting = np.zeros(n, dtype=np.bool_)
    holed = np.zeros(n, dtype=np.bool_)
    top = np.full(n, -1, dtype=np.int64)
    deepest = np.zeros(n, dtype=np.int64)
    for r in range(rows):
        z = r // ny
        # the runs of the rows under and over this one, each walked once along x
        under_open = under_fluid = over_open = 0
        if z > 0:
            under_open, under_fluid = first[1, r - ny], first[0, r - ny]
        if z + 1 < nz:
            over_open = first[1, r + ny]
        for i in range(first[0, r], first[0, r + 1]):
            root = parent[i]
            a, b = x0[0, i], x1[0, i]
            deepest[root] = z  # runs come in C order: the last one is the highest
            if z == 0:
                resting[root] = True
            else:  # what lies under the run: the fluid, displaced cells, or what it rests on
                opening, under_open = _covered(first, x0, x1, r - ny, 1, under_open, a, b)
                fluid, under_fluid = _covered(first, x0, x1, r - ny, 0, under_fluid, a, b)
                holed[root] |= opening > 0
                resting[root] |= opening + fluid < b - a
            if z + 1 < nz:
                sources, over_open = _covered(first, x0, x1, r + ny, 1, over_open, a, b)
                if sources > 0:
                    top[root] = max(top[root], z)
    for root in range(n):
        if parent[root] == root:
            z_first = run_row[root] // ny
            if not (resting[root] and (deepest[root] > z_first or holed[root])):
                top[root] = -1
    return parent, top


@numba.njit(cache=True, inline="always")
def _nearer(owner_at, first, x0, x1, parent, r, rr, grow):
    """For each displaced cell of row ``r`` beside a fluid run of row ``rr`` (the same row:
    ``grow`` 1, the cells before and after its runs), the lower of its owner so far and the
    run's root (in ``owner_at``, by x)."""
    j, j_end = first[1, r], first[1, r + 1]
    for i in range(first[0, rr], first[0, rr + 1]):
        a, b = x0[0, i] - grow, x1[0, i] + grow
        while j < j_end and x1[1, j] <= a:
            j += 1
        k = j
        while k < j_end and x0[1, k] < b:
            for x in range(max(a, x0[1, k]), min(b, x1[1, k])):
                owner_at[x] = min(owner_at[x], parent[i])
            k += 1


@numba.njit(cache=True, parallel=True)
def _row_exits(first, x0, x1, parent, top, nz, ny, nx, offsets, flat, owner, counts):
    """Per row: the number of its exits that can take a source into ``counts``, or with
    ``offsets`` not empty, the exits themselves, in order along x, from ``offsets[r]`` on in
    ``flat`` (C-order index) and ``owner`` (the body's root).

    An exit is a displaced cell beside the fluid; its owner is the lowest root among the
    bodies beside it (of every body beside it, resting or not), and it counts when that body
    can move and its highest source lies above the exit. The displaced runs of the row are
    cut with the fluid runs beside them (the row's own, one cell on, and those of the rows
    beside it and above and below it)."""
    fill = offsets.size > 0
    for r in numba.prange(nz * ny):
        if first[1, r] == first[1, r + 1] or (fill and counts[r] == 0):
            counts[r] = 0
            continue
        z, y = r // ny, r % ny
        owner_at = np.full(nx, _NONE, dtype=np.int64)
        _nearer(owner_at, first, x0, x1, parent, r, r, 1)
        if y > 0:
            _nearer(owner_at, first, x0, x1, parent, r, r - 1, 0)
        if y + 1 < ny:
            _nearer(owner_at, first, x0, x1, parent, r, r + 1, 0)
        if z > 0:
            _nearer(owner_at, first, x0, x1, parent, r, r - ny, 0)
        if z + 1 < nz:
            _nearer(owner_at, first, x0, x1, parent, r, r + ny, 0)
        n = 0
        for j in range(first[1, r], first[1, r + 1]):
            for x in range(x0[1, j], x1[1, j]):
                best = owner_at[x]
                if best != _NONE and z < top[best]:
                    if fill:
                        flat[offsets[r] + n] = r * nx + x
                        owner[offsets[r] + n] = best
                    n += 1
        counts[r] = n


@numba.njit(cache=True, parallel=True)
def _row_sources(first, x0, x1, parent, top, lowest, nz, ny, nx, offsets, flat, owner, counts):
    """Per row: the sources that can move (cells of a body that can move, under a displaced
    cell, above the body's lowest exit), counted or written as :func:`_row_exits` does."""
    fill = offsets.size > 0
    for r in numba.prange(nz * ny):
        z = r // ny
        if z + 1 >= nz or first[1, r + ny] == first[1, r + ny + 1] or (fill and counts[r] == 0):
            counts[r] = 0
            continue
        n = 0
        for i in range(first[0, r], first[0, r + 1]):
            root = parent[i]
            if top[root] < 0 or z <= lowest[root]:
                continue
            a, b = x0[0, i], x1[0, i]
            j = first[1, r + ny]
            while j < first[1, r + ny + 1] and x0[1, j] < b:
                for x in range(max(a, x0[1, j]), min(b, x1[1, j])):
                    if fill:
                        flat[offsets[r] + n] = r * nx + x
                        owner[offsets[r] + n] = root
                    n += 1
                j += 1
        counts[r] = n


@numba.njit(cache=True)
def _offsets(counts):
    """Where each row's entries start when they are packed in row order, and their total."""
    offsets = np.empty(counts.size, dtype=np.int64)
    total = 0
    for r in range(counts.size):
        offsets[r] = total
        total += counts[r]
    return offsets, total


@numba.njit(cache=True)
def level_fluid(view, material, displaces, key, jet_accept):
    """Level one fluid's bodies in ``view`` (uint8, (nz, ny, nx)) in place.

    Returns ``(live, moved)``: ``live`` when some body had a source above an exit (the pass
    can then move cells, for some key), and the flat indices of the cells it swapped (int64).
    """
    nz, ny, nx = view.shape
    rows = nz * ny
    none = np.empty(0, dtype=np.int64)
    counts = np.empty((2, rows), dtype=np.int64)
    _count_rows(view, material, displaces, counts)
    first = np.zeros((2, rows + 1), dtype=np.int64)
    for kind in range(2):
        for r in range(rows):
            first[kind, r + 1] = first[kind, r] + counts[kind, r]
    n_runs = max(first[0, rows], first[1, rows])
    if first[0, rows] == 0 or first[1, rows] == 0:
        return False, none
    x0 = np.empty((2, n_runs), dtype=np.int64)
    x1 = np.empty((2, n_runs), dtype=np.int64)
    _fill_runs(view, material, displaces, first, x0, x1)
    parent, top = _bodies(nz, ny, first, x0, x1)

    # the exits below their body's highest source, the lowest exit of each body, and the
    # sources above it; each in C order (counted per row, then written where they go)
    per_row = np.empty(rows, dtype=np.int64)
    _row_exits(first, x0, x1, parent, top, nz, ny, nx, none, none, none, per_row)
    offsets, n_exits = _offsets(per_row)
    if n_exits == 0:
        return False, none
    exit_flat, exit_owner = np.empty(n_exits, dtype=np.int64), np.empty(n_exits, dtype=np.int64)
    _row_exits(first, x0, x1, parent, top, nz, ny, nx, offsets, exit_flat, exit_owner, per_row)
    lowest = np.full(parent.size, nz, dtype=np.int64)
    for k in range(n_exits):
        lowest[exit_owner[k]] = min(lowest[exit_owner[k]], exit_flat[k] // (ny * nx))
    _row_sources(first, x0, x1, parent, top, lowest, nz, ny, nx, none, none, none, per_row)
    offsets, n_src = _offsets(per_row)
    if n_src == 0:
        return False, none
    src_flat, src_owner = np.empty(n_src, dtype=np.int64), np.empty(n_src, dtype=np.int64)
    _row_sources(first, x0, x1, parent, top, lowest, nz, ny, nx, offsets, src_flat, src_owner,
                 per_row)  # fmt: skip

    src = _by_owner(src_flat, src_owner, ny, nx, nz, key, True)
    ext = _by_owner(exit_flat, exit_owner, ny, nx, nz, key, False)
    return _pair_and_swap(view, displaces, key, jet_accept, src_flat, src_owner, src,
                          exit_flat, exit_owner, ext)  # fmt: skip


@numba.njit(cache=True)
def _pair_and_swap(view, displaces, key, jet_accept, src_flat, src_owner, src, exit_flat,
                   exit_owner, ext):  # fmt: skip
    """Pair the k-th source of each body (``src``: their order) with its k-th exit while the
    source lies higher, decide every move on the grid as the pass found it, then swap."""
    _, ny, nx = view.shape
    n_src, n_exits = src.size, ext.size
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
