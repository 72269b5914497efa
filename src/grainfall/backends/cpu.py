"""The multi-core CPU backend: numba, parallel over rows of blocks.

The grid is kept padded: one layer of solid cells on every side (what the closed-box boundary
looks like to the rules) and x rounded up to a multiple of 8. Every block is then an interior
block with no bounds checks, and each row can be read as 64-bit words: a word whose 8 cells
are the same in all 4 rows of a block row covers up to 4 blocks that need no hash and no table
look-up, which is most of the grid in settled or empty regions. The rules never move solid
cells, so the padding is never changed.
"""

from __future__ import annotations

import numba
import numpy as np

from ..core import (
    FALL_AGE_MAX,
    FALL_AGES,
    FALL_GAIN,
    HEAT_DEAD,
    HEAT_SALT,
    IDENTITY,
    OFFSETS,
    REACTION_EDGES,
    REACTION_SALT,
    SOLID_ID,
    SYMMETRIES,
    TAG_MASK,
    THRESHOLD_SHIFT,
    padded_shape,
    split,
    widen,
)
from ..rules import Momentum, Rules
from . import cores, host_passes
from .base import Backend, block_layer_origin, region_corners
from .bricks import BRICK, BRICK_SHIFT, CALM_STEPS, brick_counts, bricks_box, bricks_of
from .hashing import mix32 as _mix32
from .hashing import step_key as _step_key

_OFFSETS = np.array(OFFSETS, dtype=np.int64)
_EDGES = np.array(REACTION_EDGES, dtype=np.int64)
_REPEAT_BYTE = 0x0101010101010101
ALL_AWAKE = 2  # a row of bricks along x with every brick awake (1: some)


@numba.njit(cache=True, inline="always")
def _step_blocks(
    rows, words, x_first, jx_lo, jx_hi, ky, v, table, symmetries, weights, marks, x_last, fall,
    falling, reactions, heating,
):  # fmt: skip
    """Step blocks ``jx_lo .. jx_hi - 1`` of one block row.

    ``rows`` and ``words`` are the row's 4 grid rows ``(z, y), (z, y+1), (z+1, y),
    (z+1, y+1)`` as uint8 cells and as int64 words; ``v`` is scratch for 8 cells. Where
    ``marks`` (uint8, one per brick along x) is not empty, a block that changes marks the
    bricks along x that its cells lie in (``x_last``: the grid's nx). ``fall``
    (:func:`_fall_rows`): the same rows of the aux bytes and what momentum needs, or empty
    rows for a table without aux bytes; ``falling``: 1 with momentum, None without (numba
    compiles a kernel for each, and prunes the branches on it: the kernel without momentum
    has no fall in it); ``reactions``: ``Rules.reactions``, or None (no reaction compiled in);
    ``heating``: 1 with heat, None without (:func:`_conduct`, pruned alike).
    """
    row0, row1, row2, row3 = rows
    word0, word1, word2, word3 = words
    aux_rows, aux_words, va, fa, fb, scratch, momentum, heat = fall
    movers = momentum[0]
    conducts = heat[1]
    aux0, aux1, aux2, aux3 = aux_rows
    jx = jx_lo
    checked_word, uniform_word = -1, False
    while jx < jx_hi:
        x = x_first + 2 * jx
        w = x >> 3
        if w != checked_word:
            checked_word = w
            a = word0[w]
            uniform_word = (
                a == word1[w] and a == word2[w] and a == word3[w] and a == (a & 0xFF) * _REPEAT_BYTE
            )
            if falling is not None and uniform_word and movers[a & 7]:  # no fall may end
                uniform_word = (
                    aux_words[0][w] | aux_words[1][w] | aux_words[2][w] | aux_words[3][w]
                ) == 0
            if heating is not None and uniform_word and conducts[a & 7]:  # one temperature
                e = aux_words[0][w]
                uniform_word = (
                    e == aux_words[1][w] and e == aux_words[2][w] and e == aux_words[3][w]
                    and e == (e & 0xFF) * _REPEAT_BYTE
                )  # fmt: skip
        if uniform_word:
            if x <= 8 * w + 6:
                jx = (8 * w + 8 - x_first) // 2  # first block that reaches the next word
                continue
            b = row0[x]
            if row0[x + 1] == b and row1[x + 1] == b and row2[x + 1] == b and row3[x + 1] == b:
                no_fall = falling is None or not movers[b & 7]
                no_heat = heating is None or not conducts[b & 7]
                if no_heat and (
                    no_fall or (aux0[x + 1] | aux1[x + 1] | aux2[x + 1] | aux3[x + 1]) == 0
                ):
                    jx += 1
                    continue
        v[0], v[1], v[2], v[3] = row0[x], row0[x + 1], row1[x], row1[x + 1]
        v[4], v[5], v[6], v[7] = row2[x], row2[x + 1], row3[x], row3[x + 1]
        b = v[0]
        same = (
            v[1] == b
            and v[2] == b
            and v[3] == b
            and v[4] == b
            and v[5] == b
            and v[6] == b
            and v[7] == b
        )
        if (
            same
            and not (falling is not None and movers[b & 7])  # movers may end their falls
            and not (heating is not None and conducts[b & 7] and not _even(aux_rows, x))
        ):
            jx += 1
            continue
        h = _mix32(ky ^ jx)
        s = h & 7
        held = 0
        if falling is not None or heating is not None:
            va[0], va[1], va[2], va[3] = aux0[x], aux0[x + 1], aux1[x], aux1[x + 1]
            va[4], va[5], va[6], va[7] = aux2[x], aux2[x + 1], aux3[x], aux3[x + 1]
        if falling is not None:
            held = _age_falls(v, va, fa, fb, momentum)
        entry = np.int64(IDENTITY)  # a block of one state moves nothing (and holds no fall)
        if not same:
            index = 0
            for p in range(8):
                index += (v[p] & 7) * weights[s, p]
            if held:  # the look-up sees held cells as solids
                for p in range(4, 8):
                    if (held >> p) & 1:
                        index += (SOLID_ID - (v[p] & 7)) * weights[s, p]
            entry = np.int64(table[index])
        moved = entry != IDENTITY and ((h >> 8) & 0xFF) >= (entry >> THRESHOLD_SHIFT)
        if moved:
            sym = symmetries[s]
            o0 = v[sym[(entry >> 0) & 7]]
            o1 = v[sym[(entry >> 3) & 7]]
            o2 = v[sym[(entry >> 6) & 7]]
            o3 = v[sym[(entry >> 9) & 7]]
            o4 = v[sym[(entry >> 12) & 7]]
            o5 = v[sym[(entry >> 15) & 7]]
            o6 = v[sym[(entry >> 18) & 7]]
            o7 = v[sym[(entry >> 21) & 7]]
            if falling is not None:
                _permute_falls(fa, fb, entry, sym, scratch)
            if falling is not None or heating is not None:
                _permute_cells(va, entry, sym)
            # logical cell c goes to physical cell sym[c]
            v[sym[0]], v[sym[1]], v[sym[2]], v[sym[3]] = o0, o1, o2, o3
            v[sym[4]], v[sym[5]], v[sym[6]], v[sym[7]] = o4, o5, o6, o7
        if falling is not None:
            _store_falls(v, va, fa, fb, movers)
        if reactions is not None and _react(v, va, _mix32(h ^ REACTION_SALT), reactions, heat):
            moved = True
        warmed = False  # with heat: whether an energy changed (its aux bytes are then stored)
        if heating is not None:
            flows = _conduct(v, va, h, _mix32(h ^ HEAT_SALT), heat)
            warmed = flows != 0
            if flows == 2:
                moved = True
        if moved:
            row0[x], row0[x + 1], row1[x], row1[x + 1] = v[0], v[1], v[2], v[3]
            row2[x], row2[x + 1], row3[x], row3[x + 1] = v[4], v[5], v[6], v[7]
            if marks.size:  # the bricks of its cells: interior x - 1 and x
                marks[max(x - 1, 0) >> BRICK_SHIFT] = 1
                marks[min(x, x_last - 1) >> BRICK_SHIFT] = 1
        if falling is not None or (heating is not None and (moved or warmed)):
            if marks.size and (
                aux0[x] != va[0] or aux0[x + 1] != va[1] or aux1[x] != va[2]
                or aux1[x + 1] != va[3] or aux2[x] != va[4] or aux2[x + 1] != va[5]
                or aux3[x] != va[6] or aux3[x + 1] != va[7]
            ):  # fmt: skip
                marks[max(x - 1, 0) >> BRICK_SHIFT] = 1  # an aux byte changed: bricks stay awake
                marks[min(x, x_last - 1) >> BRICK_SHIFT] = 1
            aux0[x], aux0[x + 1], aux1[x], aux1[x + 1] = va[0], va[1], va[2], va[3]
            aux2[x], aux2[x + 1], aux3[x], aux3[x + 1] = va[4], va[5], va[6], va[7]
        jx += 1


@numba.njit(cache=True, inline="always")
def _age_falls(v, va, fa, fb, momentum):
    """The fall of momentum (:mod:`grainfall.backends.reference`) in one block (cells ``v``,
    aux bytes ``va``, physical order; ``momentum``: ``Momentum.movers``, ``.sinks_into``,
    ``FALL_GAIN`` and ``Momentum.rubs``): the falls after it in ``fa`` (age) and ``fb``
    (balance); returns the held cells as a bit mask by physical cell. (It and the fall's other
    helpers are inlined into the kernels with momentum alone: :func:`_step_blocks`.)"""
    movers, sinks, gain, can_rub = momentum
    for p in range(8):
        code = min(va[p] // FALL_AGES, 2)
        fa[p], fb[p] = va[p] % FALL_AGES, -1 if code == 2 else code
    still = 0  # the upper cells at rest, as the block came in: a mover of age 0, or no mover
    for p in range(4, 8):
        if not movers[v[p] & 7] or fa[p] == 0:
            still |= 1 << p
    held = 0
    for p in range(4, 8):
        m = v[p] & 7
        if not movers[m]:
            continue
        age, under = fa[p], v[p - 4] & 7
        owed = fb[p] + gain[age]
        then = gain[min(age + 1, FALL_AGE_MAX)]
        # friction: a cell beside it at rest that it cannot sink into, or a mover at rest
        nx, ny = v[p ^ 1] & 7, v[p ^ 2] & 7
        rubs = can_rub[m] and (
            ((still >> (p ^ 1)) & 1 == 1 and (movers[nx] or not sinks[m, nx]))
            or ((still >> (p ^ 2)) & 1 == 1 and (movers[ny] or not sinks[m, ny]))
        )
        if sinks[m, under] and (owed >= 1 or (owed == 0 and then == 1)):
            fa[p], fb[p] = min(age + 1, FALL_AGE_MAX), owed  # free
        elif sinks[m, under]:
            fa[p], fb[p] = min(age + 2, FALL_AGE_MAX), owed + then
            held |= 1 << p
        elif movers[under] and fa[p - 4] > 0 and not rubs:
            fa[p - 4] = max(age, fa[p - 4])  # carried: the faster pushes the slower on
            fa[p], fb[p] = min(fa[p - 4] + 2, FALL_AGE_MAX), min(owed + then, 1)
        else:
            fa[p], fb[p] = 0, 0  # landed (or held by friction)
    return held


@numba.njit(cache=True, inline="always")
def _permute_falls(fa, fb, entry, sym, moved):
    """Move the falls ``fa``, ``fb`` of a block as ``entry`` moves its cells (logical cell
    ``c`` from ``sym[src(c)]`` to ``sym[c]``); a cell taken from the upper half of the block to
    the lower spends a cell of its balance. ``moved``: int64 scratch of 16."""
    for c in range(8):
        src = (entry >> (3 * c)) & 7
        moved[c], moved[8 + c] = fa[sym[src]], fb[sym[src]] - (c < 4 and src >= 4)
    for c in range(8):
        fa[sym[c]], fb[sym[c]] = moved[c], moved[8 + c]


@numba.njit(cache=True, inline="always")
def _permute_cells(va, entry, sym):
    """Move the aux bytes ``va`` of a block as ``entry`` moves its cells."""
    a0, a1 = va[sym[(entry >> 0) & 7]], va[sym[(entry >> 3) & 7]]
    a2, a3 = va[sym[(entry >> 6) & 7]], va[sym[(entry >> 9) & 7]]
    a4, a5 = va[sym[(entry >> 12) & 7]], va[sym[(entry >> 15) & 7]]
    a6, a7 = va[sym[(entry >> 18) & 7]], va[sym[(entry >> 21) & 7]]
    va[sym[0]], va[sym[1]], va[sym[2]], va[sym[3]] = a0, a1, a2, a3
    va[sym[4]], va[sym[5]], va[sym[6]], va[sym[7]] = a4, a5, a6, a7


@numba.njit(cache=True, inline="always")
def _store_falls(v, va, fa, fb, movers):
    """The aux bytes ``va`` of a block's cells ``v`` after its step: a mover's fall
    (:func:`grainfall.core.fall_byte`), every other cell's byte as it came."""
    for p in range(8):
        if movers[v[p] & 7]:
            b = min(max(fb[p], -1), 1)
            va[p] = fa[p] + FALL_AGES * (2 if b < 0 else b)


@numba.njit(cache=True, inline="always")
def _react(v, va, r, reactions, heat):
    """The reaction of one block (cells ``v``, aux bytes ``va``, physical order) after its
    move, ``r`` its reaction hash (:data:`grainfall.core.REACTION_EDGES`); ``heat``: the
    tables of :func:`_heat_tables`. With heat a product's energy is its cell's plus
    ``Heat.reacted``, clamped to a byte, through ``Heat.phase``; with momentum its aux byte is
    0 (at rest). Whether its cells changed. (It calls no other function: the cuda backend
    compiles the same Python.)"""
    e = (r >> 8) % _EDGES.shape[0]
    p, q = _EDGES[e, 0], _EDGES[e, 1]
    a, b = v[p] & 7, v[q] & 7
    entry = np.int64(reactions[a, b])
    if entry == 0 or (r & 0xFF) < ((entry >> 8) & 0xFF):
        return False
    v[p] = (v[p] & TAG_MASK) | (entry & 7)
    v[q] = (v[q] & TAG_MASK) | ((entry >> 3) & 7)
    phase, reacted = heat[4], heat[5]
    if reacted.size:
        for side in range(2):
            c = p if side == 0 else q
            energy = min(max(np.int64(va[c]) + reacted[a, b, side], 0), 255)
            after = np.int64(phase[v[c] & 7, energy])
            v[c] = (v[c] & TAG_MASK) | (after & 7)
            va[c] = after >> 8
    elif heat[0].size:
        va[p], va[q] = 0, 0  # momentum: a new material at rest
    return True


@numba.njit(cache=True, inline="always")
def _even(aux_rows, x):
    """Whether the aux bytes of the block at ``x`` of a block row's 4 aux rows are equal."""
    e = aux_rows[0][x]
    same = aux_rows[0][x + 1] == e
    for r in range(1, 4):
        same = same and aux_rows[r][x] == e and aux_rows[r][x + 1] == e
    return same


@numba.njit(cache=True, inline="always")
def _conduct(v, va, h, bits, heat):
    """Heat flow and phase changes in one block (cells ``v``, energies ``va``, physical order;
    ``h`` its hash, ``bits`` ``mix32(h ^ HEAT_SALT)``; ``heat``: the tables of
    :func:`_heat_tables`), as :data:`grainfall.core.HEAT_SALT`
    specifies: 0 where nothing changed, 1 where energies did, 2 where a cell changed material
    too. (It calls no other function: the cuda backend compiles the same Python.)"""
    conducts, conductance, temperature, phase = heat[1], heat[2], heat[3], heat[4]
    changes = heat[6]
    axis = (h >> 16) % 3
    changed = 0
    for k in range(4):  # the block's 4 pairs along its axis: each cell in one of them
        p, q = _EDGES[4 * axis + k, 0], _EDGES[4 * axis + k, 1]
        mp, mq = v[p] & 7, v[q] & 7
        if not (conducts[mp] and conducts[mq]):
            continue
        d = np.int64(temperature[mp, va[p]]) - np.int64(temperature[mq, va[q]])
        if abs(d) < HEAT_DEAD:
            continue
        byte = (bits >> (8 * k)) & 0xFF
        f = (np.int64(conductance[mp, mq]) * abs(d) + (byte << 8)) >> 16
        hot, cold = (p, q) if d > 0 else (q, p)
        f = min(f, np.int64(va[hot]), 255 - np.int64(va[cold]))
        if f == 0:
            continue
        va[hot] = np.int64(va[hot]) - f
        va[cold] = np.int64(va[cold]) + f
        changed = max(changed, 1)
        # a cell whose energy did not change is one it keeps (Heat.phase): only these may
        for side in range(2):
            c = p if side == 0 else q
            m = v[c] & 7
            if not changes[m]:
                continue
            after = np.int64(phase[m, va[c]])
            va[c] = after >> 8
            if (after & 7) != m:
                v[c] = (v[c] & TAG_MASK) | (after & 7)
                changed = 2
    return changed


@numba.njit(cache=True, parallel=True, nogil=True)
def _run(grid, words, shape, jz_origin, t0, n, seed, table, symmetries, weights, offsets, falls,
         falling, reactions, heating):  # fmt: skip
    """Advance the padded ``grid`` (uint8, (nz+2, ny+2, nxp)) by ``n`` steps from ``t0``,
    stepping every block.

    ``jz_origin``: the block layer, in the whole grid, of block layer 0 here (a part of a
    distributed run). ``words`` is the same memory viewed as int64 rows (int64, not uint64:
    numba turns mixed int64/uint64 arithmetic into floats); ``weights[s, p]`` is the
    base-radix weight of physical cell ``p`` under symmetry ``s``; ``falls``: the aux bytes
    and momentum's tables (:func:`_fall_rows`); ``falling``, ``reactions``: :func:`_step_blocks`'s.
    """
    nz, ny, nx = shape[0], shape[1], shape[2]
    no_marks = np.empty(0, dtype=np.uint8)
    none = _scratch(0)
    for i in range(n):
        t = t0 + i
        oz, oy, ox = offsets[t % 8, 0], offsets[t % 8, 1], offsets[t % 8, 2]
        key = _step_key(t, seed)
        nbz, nby, nbx = (nz + oz + 1) // 2, (ny + oy + 1) // 2, (nx + ox + 1) // 2
        for r in numba.prange(nbz * nby):
            jz, jy = r // nby, r % nby
            z, y = 1 - oz + 2 * jz, 1 - oy + 2 * jy
            ky = _mix32(_mix32(key ^ (jz + jz_origin)) ^ jy)
            rows = (grid[z, y], grid[z, y + 1], grid[z + 1, y], grid[z + 1, y + 1])
            row_words = (words[z, y], words[z, y + 1], words[z + 1, y], words[z + 1, y + 1])
            v = np.empty(8, dtype=np.uint8)
            fall = _fall_rows(falls, z, y, _fall_scratch(falls, none))
            _step_blocks(rows, row_words, 1 - ox, 0, nbx, ky, v, table, symmetries, weights,
                         no_marks, nx, fall, falling, reactions, heating)  # fmt: skip


@numba.njit(cache=True, inline="always")
def _fall_scratch(falls, none):
    """Scratch for the fall of one thread's blocks (:func:`_scratch`); without momentum
    ``none``, ``_scratch(0)``, the same for every thread: nothing allocated, nothing
    written."""
    return none if falls[0].size == 0 else _scratch(8)


@numba.njit(cache=True, inline="always")
def _scratch(n):
    """``(va, fa, fb, moved)``: ``n`` aux bytes, ``n`` ages, ``n`` balances, ``2 n`` int64s."""
    return (
        np.empty(n, np.uint8),
        np.empty(n, np.int64),
        np.empty(n, np.int64),
        np.empty(2 * n, np.int64),
    )


@numba.njit(cache=True, inline="always")
def _fall_rows(falls, z, y, scratch):
    """What :func:`_step_blocks` needs of momentum for the block row of padded rows ``(z,
    y)`` to ``(z + 1, y + 1)``: ``falls`` is ``(aux, aux_words, movers, sinks, gain, *heat,
    rubs)``, the padded aux bytes (uint8, the grid's shape, or empty without aux bytes) and
    their int64 view, ``Momentum.movers``, ``Momentum.sinks_into``, ``FALL_GAIN``, the 7 tables
    of heat (:func:`_heat_tables`) and ``Momentum.rubs`` (one flat tuple: a parallel loop takes
    no nested one); ``scratch``: :func:`_fall_scratch`."""
    aux, aux_words, movers, sinks, gain = falls[0], falls[1], falls[2], falls[3], falls[4]
    heat = (falls[5], falls[6], falls[7], falls[8], falls[9], falls[10], falls[11])
    rubs = falls[12]
    va, fa, fb, moved = scratch
    if aux.size == 0:
        empty, no_words = aux.ravel(), aux_words.ravel()
        no_rows = (no_words, no_words, no_words, no_words)
        no_aux = (empty, empty, empty, empty)
        return no_aux, no_rows, va, fa, fb, moved, (movers, sinks, gain, rubs), heat
    rows = (aux[z, y], aux[z, y + 1], aux[z + 1, y], aux[z + 1, y + 1])
    words = (aux_words[z, y], aux_words[z, y + 1], aux_words[z + 1, y], aux_words[z + 1, y + 1])
    return rows, words, va, fa, fb, moved, (movers, sinks, gain, rubs), heat


@numba.njit(cache=True, parallel=True, nogil=True)
def _run_sparse(
    grid,
    words,
    shape,
    jz_origin,
    t0,
    n,
    seed,
    table,
    symmetries,
    weights,
    offsets,
    falls,
    falling,
    reactions,
    heating,
    quiet,
    bricks,
    n_awake,
):
    """:func:`_run` that skips sleeping bricks; returns the bricks awake after it, and
    whether any cell changed.

    ``bricks`` is uint8, ``(3, nbrz, nbry, nbrx)``: per brick of ``BRICK**3`` cells, whether
    it is awake, its calm steps, and whether the step changed one of its cells; ``n_awake``
    counts the awake bricks.

    A block is stepped when one of its cells lies in an awake brick. A block that changes
    marks the bricks of its cells, and they wake after the step; a brick awake and unmarked
    for ``CALM_STEPS`` steps is checked (:func:`_brick_is_quiet`: every block of every offset
    that meets it) and falls asleep if it is quiet. So a block whose bricks all sleep was
    quiet when the last of them fell asleep, and its cells have not changed since (a change
    would have woken their bricks): skipping it changes nothing.
    """
    nz, ny, nx = shape[0], shape[1], shape[2]
    awake, marks = bricks[0], bricks[2]
    nbrz, nbry, nbrx = awake.shape
    row_marked = np.zeros((nbrz, nbry), dtype=np.uint8)
    row_awake = np.empty((nbrz, nbry), dtype=np.uint8)
    for bz in range(nbrz):
        for by in range(nbry):
            count = awake[bz, by].sum()
            row_awake[bz, by] = ALL_AWAKE if count == nbrx else min(count, 1)
    any_change = False
    none = _scratch(0)
    for i in range(n):
        if n_awake == 0:
            break  # every block is quiet and nothing changed: later steps change nothing
        t = t0 + i
        oz, oy, ox = offsets[t % 8, 0], offsets[t % 8, 1], offsets[t % 8, 2]
        key = _step_key(t, seed)
        nbz, nby, nbx = (nz + oz + 1) // 2, (ny + oy + 1) // 2, (nx + ox + 1) // 2
        for jz in numba.prange(nbz):  # a block layer each: allocations once per layer
            v = np.empty(8, dtype=np.uint8)
            row_marks = np.zeros(nbrx, dtype=np.uint8)
            scratch = _fall_scratch(falls, none)
            for jy in range(nby):
                z0, y0 = 2 * jz - oz, 2 * jy - oy  # the block row's lower cells (interior)
                bza, bzb = max(z0, 0) >> BRICK_SHIFT, min(z0 + 1, nz - 1) >> BRICK_SHIFT
                bya, byb = max(y0, 0) >> BRICK_SHIFT, min(y0 + 1, ny - 1) >> BRICK_SHIFT
                near = row_awake[bza, bya] | row_awake[bza, byb]
                if not (near | row_awake[bzb, bya] | row_awake[bzb, byb]):
                    continue
                ky = _mix32(_mix32(key ^ (jz + jz_origin)) ^ jy)
                z, y = z0 + 1, y0 + 1  # padded
                rows = (grid[z, y], grid[z, y + 1], grid[z + 1, y], grid[z + 1, y + 1])
                row_words = (words[z, y], words[z, y + 1], words[z + 1, y], words[z + 1, y + 1])
                bricks_rows = (bza, bzb, bya, byb)
                fall = _fall_rows(falls, z, y, scratch)
                _step_awake_runs(rows, row_words, ox, nbx, ky, v, table, symmetries, weights,
                                 row_marks, nx, awake, row_awake, bricks_rows, fall,
                                 falling, reactions, heating)  # fmt: skip
                _mark_bricks(marks, row_marked, row_marks, bricks_rows)
        n_awake = 0
        changed_here = 0
        for r in numba.prange(nbrz * nbry):
            bz, by = r // nbry, r % nbry
            if row_awake[bz, by] | row_marked[bz, by]:
                row_marked[bz, by] = 0
                woken, row_any = _settle_brick_row(grid, shape, bz, by, bricks, quiet, weights[0],
                                                   falls)  # fmt: skip
                row_awake[bz, by] = ALL_AWAKE if row_any == nbrx else min(row_any, 1)
                n_awake += row_any
                changed_here += woken
        if changed_here:
            any_change = True
    return n_awake, any_change


@numba.njit(cache=True, inline="always")
def _step_awake_runs(rows, row_words, ox, nbx, ky, v, table, symmetries, weights, row_marks,
                     nx, awake, row_awake, bricks_rows, fall, falling, reactions,
                     heating):  # fmt: skip
    """Step the blocks of one block row that have a cell in an awake brick: runs of bricks
    along x awake in the block row's brick rows ``bricks_rows`` (``(bza, bzb, bya, byb)``;
    with ``ox = 1`` blocks straddle bricks, so a run takes one more block), or the whole row
    where one of those brick rows is all awake."""
    bza, bzb, bya, byb = bricks_rows
    nbrx = awake.shape[2]
    full = row_awake[bza, bya] == ALL_AWAKE or row_awake[bza, byb] == ALL_AWAKE
    full |= row_awake[bzb, bya] == ALL_AWAKE or row_awake[bzb, byb] == ALL_AWAKE
    bx = 0
    while bx < nbrx:
        if full:
            lo, hi, end = 0, nbx, nbrx
        elif not (awake[bza, bya, bx] | awake[bza, byb, bx] | awake[bzb, bya, bx]
                  | awake[bzb, byb, bx]):  # fmt: skip
            bx += 1
            continue
        else:
            end = bx + 1
            while end < nbrx and (awake[bza, bya, end] | awake[bza, byb, end]
                                  | awake[bzb, bya, end] | awake[bzb, byb, end]):  # fmt: skip
                end += 1
            lo, hi = bx * (BRICK // 2), min(nbx, end * (BRICK // 2) + ox)
        # one call site: the block step is inlined once into the sparse kernel, which
        # halves what a machine's first run compiles of it
        _step_blocks(rows, row_words, 1 - ox, lo, hi, ky, v, table, symmetries, weights,
                     row_marks, nx, fall, falling, reactions, heating)  # fmt: skip
        bx = end


@numba.njit(cache=True)
def _mark_bricks(marks, row_marked, row_marks, bricks_rows):
    """Mark, in the brick rows ``bricks_rows``, the bricks of a block row's changed blocks
    (``row_marks``, by brick along x), then clear ``row_marks``."""
    bza, bzb, bya, byb = bricks_rows
    for bz in range(bza, bzb + 1):
        for by in range(bya, byb + 1):
            # write only what is not set yet: the other threads read these lines
            for bx in range(row_marks.size):
                if row_marks[bx] and not marks[bz, by, bx]:
                    marks[bz, by, bx] = 1
                    row_marked[bz, by] = 1
    row_marks[:] = 0


#: A brick's calm count (``bricks[1]``) past a check that found it unquiet though unchanged:
#: below it, the count is the steps since a cell of the brick changed.
_CHECKED = 128


@numba.njit(cache=True)
def _settle_brick_row(grid, shape, bz, by, bricks, quiet, quiet_weight, falls):
    """After a step, the bricks of brick row ``(bz, by)``: a marked brick wakes, an awake one
    unmarked for ``CALM_STEPS`` steps is checked and sleeps if quiet (and, with momentum, none
    of its movers keeps a fall; with heat, no heat flows near it). Returns ``(woken, awake)``:
    the bricks marked, the bricks awake after it."""
    awake, calm, marks = bricks[0], bricks[1], bricks[2]
    woken = row_any = 0
    for bx in range(awake.shape[2]):
        if marks[bz, by, bx]:
            marks[bz, by, bx] = 0
            awake[bz, by, bx] = 1
            calm[bz, by, bx] = 0
            woken += 1
        elif awake[bz, by, bx]:
            calm[bz, by, bx] += 1
            if (calm[bz, by, bx] & ~_CHECKED) >= CALM_STEPS:
                if _brick_is_quiet(grid, shape, bz, by, bx, quiet, quiet_weight) and not (
                    _brick_falls(grid, shape, bz, by, bx, falls)
                    or _brick_warms(grid, shape, bz, by, bx, falls)
                ):
                    awake[bz, by, bx] = 0
                else:  # unchanged: checked again in CALM_STEPS steps
                    calm[bz, by, bx] = _CHECKED
        row_any += awake[bz, by, bx]
    return woken, row_any


@numba.njit(cache=True)
def _brick_is_quiet(grid, shape, bz, by, bx, quiet, place):
    """Whether every block of every offset with a cell in brick ``(bz, by, bx)`` is quiet:
    its 8 cells equal, or its materials a ``quiet`` state (``place[p]``: the weight of cell
    ``p`` in that state's index)."""
    nz, ny, nx = shape[0], shape[1], shape[2]
    for o in range(8):
        oz, oy, ox = o >> 2, (o >> 1) & 1, o & 1
        # blocks j with cells 2j - o and 2j - o + 1 meeting the brick's cells
        for jz in range(bz * BRICK // 2, (min(bz * BRICK + BRICK, nz) - 1 + oz) // 2 + 1):
            z = 2 * jz - oz + 1
            for jy in range(by * BRICK // 2, (min(by * BRICK + BRICK, ny) - 1 + oy) // 2 + 1):
                y = 2 * jy - oy + 1
                for jx in range(bx * BRICK // 2, (min(bx * BRICK + BRICK, nx) - 1 + ox) // 2 + 1):
                    x = 2 * jx - ox + 1
                    first = grid[z, y, x]
                    index = 0
                    uniform = True
                    for p in range(8):
                        cell = grid[z + (p >> 2), y + ((p >> 1) & 1), x + (p & 1)]
                        uniform &= cell == first
                        index += (cell & 7) * place[p]
                    if not uniform and not quiet[index]:
                        return False
    return True


@numba.njit(cache=True)
def _brick_falls(grid, shape, bz, by, bx, falls):
    """Whether a mover in brick ``(bz, by, bx)`` keeps a fall (aux not 0): a block step may
    still change it, though no cell moves (``falls``: :func:`_fall_rows`)."""
    aux, movers = falls[0], falls[2]
    if aux.size == 0:
        return False
    for z in range(bz * BRICK + 1, min(bz * BRICK + BRICK, shape[0]) + 1):
        for y in range(by * BRICK + 1, min(by * BRICK + BRICK, shape[1]) + 1):
            for x in range(bx * BRICK + 1, min(bx * BRICK + BRICK, shape[2]) + 1):
                if aux[z, y, x] and movers[grid[z, y, x] & 7]:
                    return True
    return False


@numba.njit(cache=True)
def _brick_warms(grid, shape, bz, by, bx, falls):
    """Whether heat may flow in a block that meets brick ``(bz, by, bx)``: two touching cells
    that hold heat, within a cell of the brick, differ by at least ``HEAT_DEAD`` (``falls``:
    :func:`_fall_rows`; a cell's energy always lies within its material, so no phase changes
    where no heat flows)."""
    aux, conducts, temperature = falls[0], falls[6], falls[8]
    if aux.size == 0 or conducts.size == 0:
        return False
    lo_z, lo_y, lo_x = max(bz * BRICK, 1), max(by * BRICK, 1), max(bx * BRICK, 1)
    hi_z = min(bz * BRICK + BRICK + 1, shape[0])
    hi_y = min(by * BRICK + BRICK + 1, shape[1])
    hi_x = min(bx * BRICK + BRICK + 1, shape[2])
    for z in range(lo_z, hi_z + 1):  # padded coordinates: the brick and a cell around it
        for y in range(lo_y, hi_y + 1):
            for x in range(lo_x, hi_x + 1):
                m = grid[z, y, x] & 7
                if not conducts[m]:
                    continue
                here = np.int64(temperature[m, aux[z, y, x]])
                for dz, dy, dx in ((1, 0, 0), (0, 1, 0), (0, 0, 1)):
                    z1, y1, x1 = z + dz, y + dy, x + dx
                    if z1 > hi_z or y1 > hi_y or x1 > hi_x:
                        continue
                    n = grid[z1, y1, x1] & 7
                    if conducts[n]:
                        there = np.int64(temperature[n, aux[z1, y1, x1]])
                        if abs(here - there) >= HEAT_DEAD:
                            return True
    return False


@numba.njit(cache=True, parallel=True, nogil=True)
def _copy_interior(grid, out):
    """``out[:] = grid[1:-1, 1:-1, 1:nx+1]``, on the worker threads that just stepped (a numpy
    copy on the main thread would compete with them while they wait for the next step)."""
    nz, ny, nx = out.shape
    for z in numba.prange(nz):
        for y in range(ny):
            out[z, y, :] = grid[z + 1, y + 1, 1 : nx + 1]


def _heat_tables(rules: Rules) -> tuple:
    """``(fresh, conducts, conductance, temperature, phase, reacted, changes)``:
    ``Rules.fresh_aux`` and the arrays of ``Rules.heat`` as :func:`_conduct` and
    :func:`_react` read them (``changes``: ``Heat.changes``). Empty without heat (``fresh``
    empty without aux bytes)."""
    heat = rules.heat
    if heat is None:
        return (rules.fresh_aux if rules.has_aux else np.zeros(0, np.uint8),
                np.zeros(0, np.bool_), np.zeros((0, 0), np.uint32), np.zeros((0, 0), np.uint16),
                np.zeros((0, 0), np.uint16), np.zeros((0, 0, 0), np.int64),
                np.zeros(0, np.bool_))  # fmt: skip
    return (heat.fresh, heat.conducts, heat.conductance, heat.temperature, heat.phase,
            heat.reacted, heat.changes)  # fmt: skip


class CpuBackend(Backend):
    """numba on every core of this machine; with ``sparse``, settled regions sleep."""

    name = "cpu"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        return f"numba on the CPU ({numba.get_num_threads()} threads)"

    def __init__(
        self, cells: np.ndarray, rules: Rules, *, sparse: bool = True, z_origin: int = 0
    ) -> None:
        self._jz_origin = block_layer_origin(z_origin)
        self._shape = np.array(cells.shape, dtype=np.int64)
        self._grid = np.full(padded_shape(cells.shape), SOLID_ID, dtype=np.uint8)
        self._words = self._grid.view(np.int64)
        self._rules = rules
        self._weights = rules.weights
        # with aux bytes, they lie in a grid of their own, padded alike (0 outside)
        self._aux = np.zeros(self._grid.shape if rules.has_aux else (0, 0, 0), np.uint8)
        none = np.zeros(8, np.bool_)
        momentum = rules.momentum or Momentum(none, np.zeros((8, 8), np.bool_), none)
        self._falls = (
            self._aux,
            self._aux.view(np.int64),
            momentum.movers,
            momentum.sinks_into,
            FALL_GAIN,
            *_heat_tables(rules),
            momentum.rubs,
        )
        self.sparse = sparse
        if sparse:
            self._quiet = rules.quiet
            self._bricks = np.zeros((3, *brick_counts(cells.shape)), dtype=np.uint8)
            self._awake = 0
            # the last levelling pass found nothing that can move, and no cell changed since
            self._pass_settled = False
            # host_passes.run's record of the fluids that found no move, read against the
            # bricks changed since the last passes (a brick's calm count: the steps since)
            self._calm: dict[int, np.ndarray] = {}
            self._steps_since_passes = 0
        self.set_cells(cells)

    @property
    def awake_bricks(self) -> int:
        """Bricks that the next step reads (all of them without ``sparse``)."""
        if not self.sparse:
            return int(np.prod(brick_counts(tuple(self._shape))))
        return self._awake

    @property
    def awake_fraction(self) -> float:
        return self.awake_bricks / int(np.prod(brick_counts(tuple(self._shape))))

    @property
    def activity_bytes(self) -> int:
        """Bytes of the activity map (0 without ``sparse``)."""
        return self._bricks.nbytes if self.sparse else 0

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        numba.set_num_threads(cores.share().threads())
        args = (self._grid, self._words, self._shape, self._jz_origin, t, n, seed)
        args += (self._rules.table, SYMMETRIES, self._weights, _OFFSETS, self._falls)
        args += (1 if self._rules.momentum else None, self._rules.reactions)
        args += (1 if self._rules.heat else None,)
        if not self.sparse:
            _run(*args)
            return
        self._steps_since_passes += n
        self._awake, changed = _run_sparse(*args, self._quiet, self._bricks, self._awake)
        if changed:
            self._pass_settled = False

    def _at_rest(self) -> bool:
        # every brick asleep (quiet, unchanged since) and the passes found nothing to move
        return self.sparse and self._awake == 0 and self._pass_settled

    def passes(self, t: int, seed: int) -> None:
        if self.sparse and self._pass_settled:
            return
        numba.set_num_threads(cores.share().threads())
        awake = self._bricks[0] if self.sparse else None
        aux = self._interior(self._aux) if self._aux.size else None
        calm = None
        if self.sparse:
            since, self._steps_since_passes = self._steps_since_passes, 0
            if since > CALM_STEPS:  # a change may have slept since
                self._calm.clear()
            else:  # the bricks changed since the last passes (and those they woke)
                awake = awake & (self._bricks[1] <= since)
            calm = self._calm
        result = host_passes.run(
            self._interior(), self._rules, t, seed, awake, self.pass_materials, aux, calm
        )
        if self.sparse:
            woken = np.concatenate([result.moved, result.waiting])
            if woken.size:  # the grains that waited are looked at again at the next pass
                self._wake(bricks_of(woken))
            self._pass_settled = result.settled

    def _interior(self, grid: np.ndarray | None = None) -> np.ndarray:
        """The grid's cells (or those of ``grid``, padded alike) as a view."""
        nz, ny, nx = self._shape
        return (self._grid if grid is None else grid)[1 : nz + 1, 1 : ny + 1, 1 : nx + 1]

    def _wake(self, bricks) -> None:
        """Wake ``bricks`` (an index into the brick grid) after their cells were written."""
        self._bricks[0][bricks] = 1
        self._bricks[1][bricks] = 0
        self._awake = int(np.count_nonzero(self._bricks[0]))
        self._pass_settled = False

    def get_cells(self) -> np.ndarray:
        out = np.empty(tuple(self._shape), dtype=np.uint8)
        _copy_interior(self._grid, out)
        return out

    def set_cells(self, cells: np.ndarray) -> None:
        self._write(..., cells)
        self._note_written(cells, whole=True)
        if self.sparse:
            self._wake(...)  # every brick

    def get_aux(self) -> np.ndarray:
        if not self._aux.size:
            return super().get_aux()
        return self._interior(self._aux).copy()

    def set_aux(self, aux: np.ndarray) -> None:
        if not self._aux.size:
            super().set_aux(aux)
        self._interior(self._aux)[...] = aux
        if self.sparse:
            self._wake(...)

    def _write(self, region, values) -> None:
        """Write cells; a cell written anew gets ``Rules.fresh_aux`` of its material."""
        if self._aux.size:
            anew = self._interior()[region] != values
            fresh = self._rules.fresh_aux[np.asarray(values) & 7]
            self._interior(self._aux)[region][anew] = np.broadcast_to(fresh, anew.shape)[anew]
        self._interior()[region] = values

    def get_region(self, region):
        return self._interior()[region].copy()

    def set_region(self, region, values):
        self._write(region, values)
        self._written(region, np.asarray(values))

    def get_state(self, region):
        cells = self._interior()[region]
        return widen(cells, self._interior(self._aux)[region]) if self._aux.size else cells.copy()

    def set_state(self, region, state):
        cells = state
        if self._aux.size:
            cells, aux = split(state)
            self._interior(self._aux)[region] = aux
        self._interior()[region] = cells
        self._written(region, cells)

    def _note_written(self, values: np.ndarray, whole: bool) -> None:
        super()._note_written(values, whole)
        if self.sparse:  # a fluid written anew may lie far from where it lay
            for material in self._rules.pass_materials_in(values):
                self._calm.pop(material, None)

    def _written(self, region, values: np.ndarray) -> None:
        """Note that ``values`` were written over ``region``: wake its bricks."""
        self._note_written(values, whole=False)
        corners = region_corners(self._shape, region)
        if self.sparse and corners:
            self._wake(bricks_box(*corners))
