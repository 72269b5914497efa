"""The levelling pass in numba, for the backends that run it on the host (the cpu backend,
and a GPU backend whose grid is too large for its device passes).

It computes exactly what :func:`grainfall.backends.reference.level_fluid` specifies, in time that
grows with the fluid's runs and surfaces rather than with the grid:

1. two parallel scans find, per row ``(z, y)``, the runs along x of the fluid and of the
   cells it displaces (*open* runs: :func:`runs`);
2. fluid runs are joined into bodies with union-find (a body's root is its first run in C
   order, which is the reference's numbering), row by row against the rows at ``y - 1`` and
   ``z - 1`` (:func:`join_runs`); whether a body rests, its highest source and whether it
   can move at all come from cutting each run with the runs of the rows under and over it,
   in parallel over rows (:func:`body_facts`);
3. per row in parallel, its open runs cut with the fluid runs beside them give the exits
   (below their body's highest source: :func:`exits`), and its fluid runs cut with the open
   runs over them the sources (above their body's lowest exit: :func:`sources`), in C order;
   only those can move, so only those are put in order (a counting sort by body) and
   paired, and the pairs' moves decided (:func:`moves`), then swapped.

The stages take a range of layers and labels per run, so a distributed run applies them to
a stretch of layers with the layers beside it, its bodies named across processes
(:mod:`grainfall.distributed.levelling`).
"""

from __future__ import annotations

import numba
import numpy as np

from .bricks import BRICK_SHIFT
from .hashing import cell_hash as _cell_hash
from .hashing import class_key, jet_pushed, permute

_NONE = np.int64(1) << 62
#: Rows one thread takes at a time in the scans that need room for a row.
_ROWS_AT_ONCE = 16


_FLUID, _OPEN, _OTHER = 0, 1, 2


@numba.njit(cache=True, parallel=True)
def _count_rows(view, kinds, counts):
    """Per row ``r = z * ny + y``: the runs along x of the fluid (``counts[0, r]``) and of the
    cells it displaces (``counts[1, r]``); ``kinds``: per material, :func:`_kinds`."""
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        row = view[r // ny, r % ny]
        runs, opens, last = 0, 0, _OTHER
        for x in range(nx):
            kind = kinds[row[x] & 7]
            if kind != last:
                runs += kind == _FLUID
                opens += kind == _OPEN
                last = kind
        counts[0, r] = runs
        counts[1, r] = opens


@numba.njit(cache=True, parallel=True)
def _fill_runs(view, kinds, first, x0, x1):
    """The runs ``[x0, x1)`` of every row, from ``first[kind, r]``: kind 0 the fluid's, kind 1
    the displaced cells'."""
    nz, ny, nx = view.shape
    for r in numba.prange(nz * ny):
        row = view[r // ny, r % ny]
        at_fluid, at_open = first[_FLUID, r], first[_OPEN, r]
        last = _OTHER
        for x in range(nx + 1):
            kind = kinds[row[x] & 7] if x < nx else _OTHER
            if kind == last:
                continue
            if last == _FLUID:
                x1[_FLUID, at_fluid - 1] = x
            elif last == _OPEN:
                x1[_OPEN, at_open - 1] = x
            if kind == _FLUID:
                x0[_FLUID, at_fluid] = x
                at_fluid += 1
            elif kind == _OPEN:
                x0[_OPEN, at_open] = x
                at_open += 1
            last = kind


@numba.njit(cache=True)
def _kinds(material, displaces):
    """Per material id (``int8``, 8): ``_FLUID`` for ``material``, ``_OPEN`` for one it
    ``displaces``, ``_OTHER`` for the rest."""
    kinds = np.full(8, _OTHER, dtype=np.int8)
    for m in range(8):
        if m == material:
            kinds[m] = _FLUID
        elif displaces[m]:
            kinds[m] = _OPEN
    return kinds


@numba.njit(cache=True)
def runs(view, material, displaces):
    """The runs along x of every row ``r = z * ny + y`` of ``view`` (uint8, ``(nz, ny, nx)``):
    ``(first, x0, x1)``, int64; kind 0 the fluid's, kind 1 the cells it displaces (*open*
    runs); row ``r``'s runs of a kind are ``first[kind, r] .. first[kind, r + 1] - 1``, each
    the cells ``x0[kind, i] .. x1[kind, i] - 1``, in C order."""
    nz, ny, _ = view.shape
    rows = nz * ny
    kinds = _kinds(material, displaces)
    counts = np.empty((2, rows), dtype=np.int64)
    _count_rows(view, kinds, counts)
    first = np.zeros((2, rows + 1), dtype=np.int64)
    for kind in range(2):
        for r in range(rows):
            first[kind, r + 1] = first[kind, r] + counts[kind, r]
    n_runs = max(first[0, rows], first[1, rows])
    x0 = np.empty((2, n_runs), dtype=np.int64)
    x1 = np.empty((2, n_runs), dtype=np.int64)
    _fill_runs(view, kinds, first, x0, x1)
    return first, x0, x1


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
def join_runs(ny, first, x0, x1):
    """Per fluid run (of :func:`runs`), the root of its body among the 6-connected runs of
    the view: the body's first run in C order (the reference's numbering), int64."""
    rows = first.shape[1] - 1
    n = first[0, rows]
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
    return parent


_RESTS, _HOLED, _UNDER_OPEN = 1, 2, 4


@numba.njit(cache=True, parallel=True)
def _run_facts(ny, first, x0, x1, z_lo, z_hi, facts):
    """Per fluid run of layers ``z_lo .. z_hi - 1``, in parallel over rows, the bits of
    ``facts``: ``_RESTS`` (on the view's floor, or on what is neither the fluid nor open),
    ``_HOLED`` (an open cell under it), ``_UNDER_OPEN`` (an open cell over it)."""
    nz = (first.shape[1] - 1) // ny
    for q in numba.prange((z_hi - z_lo) * ny):
        r = z_lo * ny + q
        z = r // ny
        # the runs of the rows under and over this one, each walked once along x
        under_open = under_fluid = over_open = 0
        if z > 0:
            under_open, under_fluid = first[1, r - ny], first[0, r - ny]
        if z + 1 < nz:
            over_open = first[1, r + ny]
        for i in range(first[0, r], first[0, r + 1]):
            a, b = x0[0, i], x1[0, i]
            bits = 0
            if z == 0:
                bits |= _RESTS
            else:  # what lies under the run: the fluid, displaced cells, or what it rests on
                opening, under_open = _covered(first, x0, x1, r - ny, 1, under_open, a, b)
                fluid, under_fluid = _covered(first, x0, x1, r - ny, 0, under_fluid, a, b)
                if opening > 0:
                    bits |= _HOLED
                if opening + fluid < b - a:
                    bits |= _RESTS
            if z + 1 < nz:
                sources, over_open = _covered(first, x0, x1, r + ny, 1, over_open, a, b)
                if sources > 0:
                    bits |= _UNDER_OPEN
            facts[i] = bits


@numba.njit(cache=True)
def body_facts(ny, first, x0, x1, parent, z_lo, z_hi):
    """What the runs of layers ``z_lo .. z_hi - 1`` say of their bodies, per root (the
    entries of other runs are unused): ``(resting, holed, top, deepest)``: whether a run
    rests (on the view's floor at ``z = 0``, or on what is neither the fluid nor open),
    whether an open cell lies under one, the highest layer under an open cell (-1: none) and
    the highest layer. Layers outside the range (a neighbour's, beside a stretch) are read
    only as what lies under and over these."""
    n = first[0, first.shape[1] - 1]
    facts = np.zeros(n, dtype=np.uint8)
    _run_facts(ny, first, x0, x1, z_lo, z_hi, facts)
    resting = np.zeros(n, dtype=np.bool_)
    holed = np.zeros(n, dtype=np.bool_)
    top = np.full(n, -1, dtype=np.int64)
    deepest = np.zeros(n, dtype=np.int64)
    for r in range(z_lo * ny, z_hi * ny):
        z = r // ny
        for i in range(first[0, r], first[0, r + 1]):
            root, bits = parent[i], facts[i]
            deepest[root] = max(deepest[root], z)
            resting[root] |= (bits & _RESTS) != 0
            holed[root] |= (bits & _HOLED) != 0
            if bits & _UNDER_OPEN:
                top[root] = max(top[root], z)
    return resting, holed, top, deepest


@numba.njit(cache=True)
def _bodies(ny, first, x0, x1):
    """Per fluid run, its body's root; per root, its body's highest source, or -1 where the
    body cannot move (it does not rest, or it is one cell thick and has no opening under
    it)."""
    parent = join_runs(ny, first, x0, x1)
    nz = (first.shape[1] - 1) // ny
    resting, holed, top, deepest = body_facts(ny, first, x0, x1, parent, 0, nz)
    for r in range(nz * ny):
        for root in range(first[0, r], first[0, r + 1]):
            if parent[root] == root:
                z_first = r // ny
                if not (resting[root] and (deepest[root] > z_first or holed[root])):
                    top[root] = -1
    return parent, top


@numba.njit(cache=True, inline="always")
def _nearer(owner_at, limit_at, first, x0, x1, label, under, r, rr, grow):
    """For each displaced cell of row ``r`` beside a fluid run of row ``rr`` (the same row:
    ``grow`` 1, the cells before and after its runs), the lower of its owner so far and the
    run's label (in ``owner_at``, by x), and that owner's ``under`` (in ``limit_at``)."""
    j, j_end = first[1, r], first[1, r + 1]
    for i in range(first[0, rr], first[0, rr + 1]):
        a, b = x0[0, i] - grow, x1[0, i] + grow
        while j < j_end and x1[1, j] <= a:
            j += 1
        k = j
        while k < j_end and x0[1, k] < b:
            for x in range(max(a, x0[1, k]), min(b, x1[1, k])):
                if label[i] < owner_at[x]:
                    owner_at[x], limit_at[x] = label[i], under[i]
            k += 1


@numba.njit(cache=True, parallel=True)
def _row_exits(first, x0, x1, label, under, shape, r_lo, r_hi, offsets, flat, owner, counts):
    """Per row ``r`` of ``r_lo .. r_hi - 1`` of a view of ``shape``: its exits that can take a
    source, in order along x, written from ``offsets[r]`` on in ``flat`` (C-order index) and
    ``owner`` (the body's label), and their number into ``counts[r]``.

    An exit is a displaced cell beside the fluid; its owner is the lowest label among the
    bodies beside it (of every body beside it, resting or not), and it counts when it lies
    under its owner's ``under`` (per run, the same for every run of a body). The displaced
    runs of the row are cut with the fluid runs beside them (the row's own, one cell on, and
    those of the rows beside it and above and below it)."""
    nx = shape[2]
    rows = r_hi - r_lo
    for c in numba.prange((rows + _ROWS_AT_ONCE - 1) // _ROWS_AT_ONCE):
        owner_at = np.empty(nx, dtype=np.int64)  # once per group of rows, not per row
        limit_at = np.empty(nx, dtype=np.int64)
        for q in range(c * _ROWS_AT_ONCE, min(rows, (c + 1) * _ROWS_AT_ONCE)):
            _row_exits_of(first, x0, x1, label, under, shape, r_lo + q, offsets, flat, owner,
                          counts, owner_at, limit_at)  # fmt: skip


@numba.njit(cache=True)
def _row_exits_of(first, x0, x1, label, under, shape, r, offsets, flat, owner, counts,
                  owner_at, limit_at):  # fmt: skip
    """Row ``r`` of :func:`_row_exits`, with room for a row's owners and limits."""
    nz, ny, nx = shape
    counts[r] = 0
    if first[1, r] == first[1, r + 1]:
        return
    z, y = r // ny, r % ny
    owner_at[:] = _NONE
    _nearer(owner_at, limit_at, first, x0, x1, label, under, r, r, 1)
    if y > 0:
        _nearer(owner_at, limit_at, first, x0, x1, label, under, r, r - 1, 0)
    if y + 1 < ny:
        _nearer(owner_at, limit_at, first, x0, x1, label, under, r, r + 1, 0)
    if z > 0:
        _nearer(owner_at, limit_at, first, x0, x1, label, under, r, r - ny, 0)
    if z + 1 < nz:
        _nearer(owner_at, limit_at, first, x0, x1, label, under, r, r + ny, 0)
    n = 0
    for j in range(first[1, r], first[1, r + 1]):
        for x in range(x0[1, j], x1[1, j]):
            if owner_at[x] != _NONE and z < limit_at[x]:
                flat[offsets[r] + n] = r * nx + x
                owner[offsets[r] + n] = owner_at[x]
                n += 1
    counts[r] = n


@numba.njit(cache=True, parallel=True)
def _row_sources(first, x0, x1, label, over, shape, r_lo, r_hi, offsets, flat, owner, counts):
    """Per row of ``r_lo .. r_hi - 1``: the sources that can move (cells of the fluid under a
    displaced cell, above their run's ``over``: per run, the same for every run of a body),
    written and counted as :func:`_row_exits` does."""
    nz, ny, nx = shape
    for q in numba.prange(r_hi - r_lo):
        r = r_lo + q
        z = r // ny
        counts[r] = 0
        if z + 1 >= nz or first[1, r + ny] == first[1, r + ny + 1]:
            continue
        n = 0
        for i in range(first[0, r], first[0, r + 1]):
            if z <= over[i]:
                continue
            a, b = x0[0, i], x1[0, i]
            j = first[1, r + ny]
            while j < first[1, r + ny + 1] and x0[1, j] < b:
                for x in range(max(a, x0[1, j]), min(b, x1[1, j])):
                    flat[offsets[r] + n] = r * nx + x
                    owner[offsets[r] + n] = label[i]
                    n += 1
                j += 1
        counts[r] = n


#: Entries of room a pass over rows holds at once in :func:`exits` and :func:`sources` (16
#: bytes each).
ROOM = 1 << 22


@numba.njit(cache=True)
def exits(first, x0, x1, label, under, shape, z_lo, z_hi, room=ROOM):
    """The exits of layers ``z_lo .. z_hi - 1`` of a view of ``shape`` that lie under their
    owner's ``under`` (both per fluid run: its body's label and a height), in C order:
    ``(flat, owner)``, int64 (flat: C-order index in the view; owner: the least label among
    the bodies beside the exit). ``room``: :func:`_packed`'s."""
    return _packed(True, first, x0, x1, label, under, shape, z_lo, z_hi, room)


@numba.njit(cache=True)
def sources(first, x0, x1, label, over, shape, z_lo, z_hi, room=ROOM):
    """The sources of layers ``z_lo .. z_hi - 1`` above their run's ``over``, in C order:
    ``(flat, owner)`` as :func:`exits` gives."""
    return _packed(False, first, x0, x1, label, over, shape, z_lo, z_hi, room)


@numba.njit(cache=True)
def _packed(of_exits, first, x0, x1, label, limit, shape, z_lo, z_hi, room_at_once):
    """:func:`_row_exits` (``of_exits``) or :func:`_row_sources`, in one pass over the rows:
    each row gets room for every cell that could be one (an exit is a displaced cell, a source
    a cell of the fluid), in stretches of rows of at most ``room_at_once`` such cells (or one
    row), and the entries found are packed in row order."""
    nz, ny, _ = shape
    kind = 1 if of_exits else 0
    room = np.zeros(nz * ny, dtype=np.int64)
    for r in range(z_lo * ny, z_hi * ny):
        for i in range(first[kind, r], first[kind, r + 1]):
            room[r] += x1[kind, i] - x0[kind, i]
    offsets = np.zeros(nz * ny, dtype=np.int64)
    counts = np.zeros(nz * ny, dtype=np.int64)
    flat = np.empty(1024, dtype=np.int64)
    owner = np.empty(1024, dtype=np.int64)
    n = 0
    r = z_lo * ny
    while r < z_hi * ny:
        r_end, total = r, 0
        while r_end < z_hi * ny and (r_end == r or total + room[r_end] <= room_at_once):
            offsets[r_end] = total
            total += room[r_end]
            r_end += 1
        if total:
            found_flat = np.empty(total, dtype=np.int64)
            found_owner = np.empty(total, dtype=np.int64)
            if of_exits:
                _row_exits(first, x0, x1, label, limit, shape, r, r_end, offsets, found_flat,
                           found_owner, counts)  # fmt: skip
            else:
                _row_sources(first, x0, x1, label, limit, shape, r, r_end, offsets, found_flat,
                             found_owner, counts)  # fmt: skip
            found = counts[r:r_end].sum()
            if n + found > flat.size:
                size = max(2 * flat.size, n + found)
                flat, owner = _grown(flat, n, size), _grown(owner, n, size)
            for q in range(r, r_end):
                for k in range(counts[q]):
                    flat[n], owner[n] = found_flat[offsets[q] + k], found_owner[offsets[q] + k]
                    n += 1
        r = r_end
    return flat[:n].copy(), owner[:n].copy()


@numba.njit(cache=True)
def _grown(values, n, size):
    """A new array of ``size`` with the first ``n`` of ``values``."""
    out = np.empty(size, dtype=values.dtype)
    out[:n] = values[:n]
    return out


@numba.njit(cache=True)
def level_fluid(view, material, displaces, key, holds, flipped):
    """Level one fluid's bodies in ``view`` (uint8, (nz, ny, nx)) in place.

    Returns ``(live, moved)``: ``live`` when some body had a source above an exit (the pass
    can then move cells, for some key), and the flat indices of the cells it swapped (int64).
    Where it is not live, the bricks that hold the fluid are set in ``holds`` (``uint8``, the
    view's :func:`~grainfall.backends.bricks.brick_counts`; of the view flipped back where
    ``flipped``, a gas's upside-down view; empty: not asked for).
    """
    nz, ny, nx = view.shape
    rows = nz * ny
    first, x0, x1 = runs(view, material, displaces)
    if first[0, rows] == 0 or first[1, rows] == 0:
        return _settled(first, x0, x1, ny, holds, flipped)
    parent, top = _bodies(ny, first, x0, x1)

    # the exits below their body's highest source, the lowest exit of each body, and the
    # sources above it; each in C order. No exit lies as high as the highest source of all,
    # and no source as low as the lowest exit of all: the layers beyond are not read.
    exit_flat, exit_owner = exits(first, x0, x1, parent, top[parent], view.shape, 0, top.max())
    if exit_flat.size == 0:
        return _settled(first, x0, x1, ny, holds, flipped)
    lowest = np.full(parent.size, nz, dtype=np.int64)
    for k in range(exit_flat.size):
        lowest[exit_owner[k]] = min(lowest[exit_owner[k]], exit_flat[k] // (ny * nx))
    z_lo = exit_flat[0] // (ny * nx) + 1  # C order: the first exit is the lowest
    src_flat, src_owner = sources(first, x0, x1, parent, lowest[parent], view.shape, z_lo, nz)
    if src_flat.size == 0:
        return _settled(first, x0, x1, ny, holds, flipped)
    exit_open = _open_under(view, exit_flat, displaces)
    live, move_src, move_exit = moves(src_flat, src_owner, exit_flat, exit_owner, exit_open, ny,
                                      nx, key, parent.size)  # fmt: skip
    if not live:
        _settled(first, x0, x1, ny, holds, flipped)
    return live, _swap(view, move_src, move_exit)


@numba.njit(cache=True)
def _settled(first, x0, x1, ny, holds, flipped):
    """:func:`level_fluid`'s answer where it is not live: ``(False, no moves)``, the fluid's
    bricks set in ``holds`` (unless it is empty)."""
    if holds.size:
        nz = (first.shape[1] - 1) // ny
        for r in range(nz * ny):
            z = nz - 1 - r // ny if flipped else r // ny
            bz, by = z >> BRICK_SHIFT, (r % ny) >> BRICK_SHIFT
            for i in range(first[0, r], first[0, r + 1]):
                for bx in range(x0[0, i] >> BRICK_SHIFT, ((x1[0, i] - 1) >> BRICK_SHIFT) + 1):
                    holds[bz, by, bx] = 1
    return False, np.empty(0, dtype=np.int64)


@numba.njit(cache=True)
def _open_under(view, flat, displaces):
    """Per cell ``flat`` of ``view``, whether the cell under it is one the fluid displaces
    (under the floor: no)."""
    _, ny, nx = view.shape
    out = np.zeros(flat.size, dtype=np.bool_)
    for i in range(flat.size):
        z, y, x = flat[i] // (ny * nx), (flat[i] // nx) % ny, flat[i] % nx
        out[i] = z > 0 and displaces[view[z - 1, y, x] & 7]
    return out


@numba.njit(cache=True)
def moves(src_flat, src_owner, exit_flat, exit_owner, exit_open, ny, nx, key, n_owners):
    """The moves of the sources and exits that can move (flat C-order indices, ascending, of
    a grid of rows ``(ny, nx)`` whose layers are the grid's: the keys depend on them; owners
    below ``n_owners``; ``exit_open``: whether the cell under an exit is displaced): each
    body's sources (highest first) and exits (lowest first) in order (:func:`_by_owner`),
    the k-th source paired with the k-th exit while it lies higher, and a move into an open
    exit (a jet) kept by the jet rule (:func:`~grainfall.core.jet_pushed`). Returns ``(live,
    move_src, move_exit)``: whether some source lay above its exit, and the pairs that
    move."""
    src = _by_owner(src_flat, src_owner, ny, nx, key, True, n_owners)
    ext = _by_owner(exit_flat, exit_owner, ny, nx, key, False, n_owners)
    n_src, n_exits = src.size, ext.size
    move_src = np.empty(min(n_src, n_exits), dtype=np.int64)
    move_exit = np.empty(min(n_src, n_exits), dtype=np.int64)
    moved = 0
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
            if exit_open[ext[j + k]]:  # an open exit: a jet
                ye, xe = (fe // nx) % ny, fe % nx
                if not jet_pushed(_cell_hash(ze, ye, xe, key), zs - ze):
                    continue
            move_src[moved] = fs
            move_exit[moved] = fe
            moved += 1
        i, j = i_end, j_end
    return live, move_src[:moved], move_exit[:moved]


@numba.njit(cache=True)
def _swap(view, move_src, move_exit):
    """Swap the cells of each pair in ``view``; returns their flat indices (int64)."""
    _, ny, nx = view.shape
    moved = np.empty(2 * move_src.size, dtype=np.int64)
    for k in range(move_src.size):
        fs, fe = move_src[k], move_exit[k]
        zs, ys, xs = fs // (ny * nx), (fs // nx) % ny, fs % nx
        ze, ye, xe = fe // (ny * nx), (fe // nx) % ny, fe % nx
        v = view[zs, ys, xs]
        view[zs, ys, xs] = view[ze, ye, xe]
        view[ze, ye, xe] = v
        moved[2 * k], moved[2 * k + 1] = fs, fe
    return moved


@numba.njit(cache=True)
def _by_owner(flat, owner, ny, nx, key, highest_first, n_owners):
    """Order of the cells ``flat`` (C order, ascending) by owner (below ``n_owners``),
    height (highest first, or lowest), then, within one height of one owner,
    :func:`~grainfall.core.permute` of their C-order numbers.

    The cells come in C order, so by height already: the layers are walked in the order
    asked (C order within each), and a stable counting sort by owner keeps it."""
    size, layer = flat.size, ny * nx
    by_height = np.empty(size, dtype=np.int64)
    if highest_first:
        at, b = 0, size
        while b > 0:  # the last layer's cells first
            a = b - 1
            while a > 0 and flat[a - 1] // layer == flat[b - 1] // layer:
                a -= 1
            for i in range(a, b):
                by_height[at] = i
                at += 1
            b = a
    else:
        for i in range(size):
            by_height[i] = i
    start = np.zeros(n_owners + 1, dtype=np.int64)
    for i in range(size):
        start[owner[i] + 1] += 1
    for o in range(n_owners):
        start[o + 1] += start[o]
    by_key = np.empty(size, dtype=np.int64)
    for i in by_height:
        by_key[start[owner[i]]] = i
        start[owner[i]] += 1
    order = np.empty(size, dtype=np.int64)
    exits = 0 if highest_first else 1
    a = 0
    while a < size:
        o, z = owner[by_key[a]], flat[by_key[a]] // layer
        b = a + 1
        while b < size and owner[by_key[b]] == o and flat[by_key[b]] // layer == z:
            b += 1
        k = class_key(key, z, exits)
        for r in range(b - a):
            order[a + permute(r, b - a, k)] = by_key[a + r]
        a = b
    return order
