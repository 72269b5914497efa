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

from ..core import IDENTITY, OFFSETS, SOLID_ID, SYMMETRIES, THRESHOLD_SHIFT, padded_shape
from ..rules import Rules
from . import cores, host_passes
from .base import Backend, block_layer_origin, region_corners
from .bricks import BRICK, BRICK_SHIFT, CALM_STEPS, brick_counts, bricks_box, bricks_of
from .hashing import mix32 as _mix32
from .hashing import step_key as _step_key

_OFFSETS = np.array(OFFSETS, dtype=np.int64)
_REPEAT_BYTE = 0x0101010101010101
ALL_AWAKE = 2  # a row of bricks along x with every brick awake (1: some)


@numba.njit(cache=True, inline="always")
def _step_blocks(
    rows, words, x_first, jx_lo, jx_hi, ky, v, table, symmetries, weights, marks, x_last
):
    """Step blocks ``jx_lo .. jx_hi - 1`` of one block row.

    ``rows`` and ``words`` are the row's 4 grid rows ``(z, y), (z, y+1), (z+1, y),
    (z+1, y+1)`` as uint8 cells and as int64 words; ``v`` is scratch for 8 cells. Where
    ``marks`` (uint8, one per brick along x) is not empty, a block that changes marks the
    bricks along x that its cells lie in (``x_last``: the grid's nx).
    """
    row0, row1, row2, row3 = rows
    word0, word1, word2, word3 = words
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
        if uniform_word:
            if x <= 8 * w + 6:
                jx = (8 * w + 8 - x_first) // 2  # first block that reaches the next word
                continue
            b = row0[x]
            if row0[x + 1] == b and row1[x + 1] == b and row2[x + 1] == b and row3[x + 1] == b:
                jx += 1
                continue
        v[0], v[1], v[2], v[3] = row0[x], row0[x + 1], row1[x], row1[x + 1]
        v[4], v[5], v[6], v[7] = row2[x], row2[x + 1], row3[x], row3[x + 1]
        b = v[0]
        if (
            v[1] == b
            and v[2] == b
            and v[3] == b
            and v[4] == b
            and v[5] == b
            and v[6] == b
            and v[7] == b
        ):
            jx += 1
            continue
        h = _mix32(ky ^ jx)
        s = h & 7
        index = 0
        for p in range(8):
            index += (v[p] & 7) * weights[s, p]
        entry = np.int64(table[index])
        if entry != IDENTITY and ((h >> 8) & 0xFF) >= (entry >> THRESHOLD_SHIFT):
            sym = symmetries[s]
            o0 = v[sym[(entry >> 0) & 7]]
            o1 = v[sym[(entry >> 3) & 7]]
            o2 = v[sym[(entry >> 6) & 7]]
            o3 = v[sym[(entry >> 9) & 7]]
            o4 = v[sym[(entry >> 12) & 7]]
            o5 = v[sym[(entry >> 15) & 7]]
            o6 = v[sym[(entry >> 18) & 7]]
            o7 = v[sym[(entry >> 21) & 7]]
            # logical cell c goes to physical cell sym[c]
            v[sym[0]], v[sym[1]], v[sym[2]], v[sym[3]] = o0, o1, o2, o3
            v[sym[4]], v[sym[5]], v[sym[6]], v[sym[7]] = o4, o5, o6, o7
            row0[x], row0[x + 1], row1[x], row1[x + 1] = v[0], v[1], v[2], v[3]
            row2[x], row2[x + 1], row3[x], row3[x + 1] = v[4], v[5], v[6], v[7]
            if marks.size:  # the bricks of its cells: interior x - 1 and x
                marks[max(x - 1, 0) >> BRICK_SHIFT] = 1
                marks[min(x, x_last - 1) >> BRICK_SHIFT] = 1
        jx += 1


@numba.njit(cache=True, parallel=True, nogil=True)
def _run(grid, words, shape, jz_origin, t0, n, seed, table, symmetries, weights, offsets):
    """Advance the padded ``grid`` (uint8, (nz+2, ny+2, nxp)) by ``n`` steps from ``t0``,
    stepping every block.

    ``jz_origin``: the block layer, in the whole grid, of block layer 0 here (a part of a
    distributed run). ``words`` is the same memory viewed as int64 rows (int64, not uint64:
    numba turns mixed int64/uint64 arithmetic into floats); ``weights[s, p]`` is the
    base-radix weight of physical cell ``p`` under symmetry ``s``.
    """
    nz, ny, nx = shape[0], shape[1], shape[2]
    no_marks = np.empty(0, dtype=np.uint8)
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
            _step_blocks(
                rows, row_words, 1 - ox, 0, nbx, ky, v, table, symmetries, weights, no_marks, nx
            )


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
                _step_awake_runs(rows, row_words, ox, nbx, ky, v, table, symmetries, weights,
                                 row_marks, nx, awake, row_awake, bricks_rows)  # fmt: skip
                _mark_bricks(marks, row_marked, row_marks, bricks_rows)
        n_awake = 0
        changed_here = 0
        for r in numba.prange(nbrz * nbry):
            bz, by = r // nbry, r % nbry
            if row_awake[bz, by] | row_marked[bz, by]:
                row_marked[bz, by] = 0
                woken, row_any = _settle_brick_row(grid, shape, bz, by, bricks, quiet, weights[0])
                row_awake[bz, by] = ALL_AWAKE if row_any == nbrx else min(row_any, 1)
                n_awake += row_any
                changed_here += woken
        if changed_here:
            any_change = True
    return n_awake, any_change


@numba.njit(cache=True, inline="always")
def _step_awake_runs(rows, row_words, ox, nbx, ky, v, table, symmetries, weights, row_marks,
                     nx, awake, row_awake, bricks_rows):  # fmt: skip
    """Step the blocks of one block row that have a cell in an awake brick: runs of bricks
    along x awake in the block row's brick rows ``bricks_rows`` (``(bza, bzb, bya, byb)``;
    with ``ox = 1`` blocks straddle bricks, so a run takes one more block), or the whole row
    where one of those brick rows is all awake."""
    bza, bzb, bya, byb = bricks_rows
    nbrx = awake.shape[2]
    full = row_awake[bza, bya] == ALL_AWAKE or row_awake[bza, byb] == ALL_AWAKE
    full |= row_awake[bzb, bya] == ALL_AWAKE or row_awake[bzb, byb] == ALL_AWAKE
    if full:
        _step_blocks(rows, row_words, 1 - ox, 0, nbx, ky, v, table, symmetries, weights,
                     row_marks, nx)  # fmt: skip
        return
    bx = 0
    while bx < nbrx:
        if not (awake[bza, bya, bx] | awake[bza, byb, bx] | awake[bzb, bya, bx]
                | awake[bzb, byb, bx]):  # fmt: skip
            bx += 1
            continue
        end = bx + 1
        while end < nbrx and (awake[bza, bya, end] | awake[bza, byb, end]
                              | awake[bzb, bya, end] | awake[bzb, byb, end]):  # fmt: skip
            end += 1
        lo, hi = bx * (BRICK // 2), min(nbx, end * (BRICK // 2) + ox)
        _step_blocks(rows, row_words, 1 - ox, lo, hi, ky, v, table, symmetries, weights,
                     row_marks, nx)  # fmt: skip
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


@numba.njit(cache=True)
def _settle_brick_row(grid, shape, bz, by, bricks, quiet, quiet_weight):
    """After a step, the bricks of brick row ``(bz, by)``: a marked brick wakes, an awake one
    unmarked for ``CALM_STEPS`` steps is checked and sleeps if quiet. Returns ``(woken, awake)``:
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
            if calm[bz, by, bx] >= CALM_STEPS:
                if _brick_is_quiet(grid, shape, bz, by, bx, quiet, quiet_weight):
                    awake[bz, by, bx] = 0
                else:
                    calm[bz, by, bx] = 0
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


@numba.njit(cache=True, parallel=True, nogil=True)
def _copy_interior(grid, out):
    """``out[:] = grid[1:-1, 1:-1, 1:nx+1]``, on the worker threads that just stepped (a numpy
    copy on the main thread would compete with them while they wait for the next step)."""
    nz, ny, nx = out.shape
    for z in numba.prange(nz):
        for y in range(ny):
            out[z, y, :] = grid[z + 1, y + 1, 1 : nx + 1]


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
        self.sparse = sparse
        if sparse:
            self._quiet = rules.quiet
            self._bricks = np.zeros((3, *brick_counts(cells.shape)), dtype=np.uint8)
            self._awake = 0
            # the last levelling pass found nothing that can move, and no cell changed since
            self._pass_settled = False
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
        args += (self._rules.table, SYMMETRIES, self._weights, _OFFSETS)
        if not self.sparse:
            _run(*args)
            return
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
        result = host_passes.run(self._interior(), self._rules, t, seed, awake, self.pass_materials)
        if self.sparse:
            if result.moved.size:
                self._wake(bricks_of(result.moved))
            self._pass_settled = result.settled

    def _interior(self) -> np.ndarray:
        nz, ny, nx = self._shape
        return self._grid[1 : nz + 1, 1 : ny + 1, 1 : nx + 1]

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
        self._interior()[...] = cells
        self._note_written(cells, whole=True)
        if self.sparse:
            self._wake(...)  # every brick

    def get_region(self, region):
        return self._interior()[region].copy()

    def set_region(self, region, values):
        self._interior()[region] = values
        self._note_written(np.asarray(values), whole=False)
        corners = region_corners(self._shape, region)
        if self.sparse and corners:
            self._wake(bricks_box(*corners))
