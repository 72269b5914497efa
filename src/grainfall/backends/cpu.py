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

from ..core import INVERSE_SYMMETRIES, OFFSETS, SOLID_ID, SYMMETRIES
from ..rules import Rules
from . import levelling
from .base import Backend
from .levelling import mix32 as _mix32

_OFFSETS = np.array(OFFSETS, dtype=np.int64)
_REPEAT_BYTE = 0x0101010101010101


@numba.njit(cache=True, parallel=True, nogil=True)
def _run(grid, words, shape, t0, n, seed, table, symmetries, weights, offsets):
    """Advance the padded ``grid`` (uint8, (nz+2, ny+2, nxp)) by ``n`` steps from ``t0``.

    ``words`` is the same memory viewed as int64 rows (int64, not uint64: numba turns
    mixed int64/uint64 arithmetic into floats); ``weights[s, p]`` is the base-radix
    weight of physical cell ``p`` under symmetry ``s``.
    """
    nz, ny, nx = shape[0], shape[1], shape[2]
    for i in range(n):
        t = t0 + i
        oz, oy, ox = offsets[t % 8, 0], offsets[t % 8, 1], offsets[t % 8, 2]
        key = _mix32(_mix32((seed & 0xFFFFFFFF) ^ 0x9E3779B9) ^ (t & 0xFFFFFFFF))
        nbz, nby, nbx = (nz + oz + 1) // 2, (ny + oy + 1) // 2, (nx + ox + 1) // 2
        x_first = 1 - ox
        for r in numba.prange(nbz * nby):
            jz, jy = r // nby, r % nby
            z, y = 1 - oz + 2 * jz, 1 - oy + 2 * jy
            ky = _mix32(_mix32(key ^ jz) ^ jy)
            row0, row1, row2, row3 = grid[z, y], grid[z, y + 1], grid[z + 1, y], grid[z + 1, y + 1]
            word0, word1, word2, word3 = (
                words[z, y],
                words[z, y + 1],
                words[z + 1, y],
                words[z + 1, y + 1],
            )
            v = np.empty(8, dtype=np.uint8)
            jx = 0
            checked_word, uniform_word = -1, False
            while jx < nbx:
                x = x_first + 2 * jx
                w = x >> 3
                if w != checked_word:
                    checked_word = w
                    a = word0[w]
                    uniform_word = (
                        a == word1[w]
                        and a == word2[w]
                        and a == word3[w]
                        and a == (a & 0xFF) * _REPEAT_BYTE
                    )
                if uniform_word:
                    if x <= 8 * w + 6:
                        jx = (8 * w + 8 - x_first) // 2  # first block that reaches the next word
                        continue
                    b = row0[x]
                    if (
                        row0[x + 1] == b
                        and row1[x + 1] == b
                        and row2[x + 1] == b
                        and row3[x + 1] == b
                    ):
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
                if entry != 0o76543210 and ((h >> 8) & 0xFF) >= (entry >> 24):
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
                jx += 1


@numba.njit(cache=True, parallel=True, nogil=True)
def _copy_interior(grid, out):
    """``out[:] = grid[1:-1, 1:-1, 1:nx+1]``, on the worker threads that just stepped (a numpy
    copy on the main thread would compete with them while they wait for the next step)."""
    nz, ny, nx = out.shape
    for z in numba.prange(nz):
        for y in range(ny):
            out[z, y, :] = grid[z + 1, y + 1, 1 : nx + 1]


class CpuBackend(Backend):
    """numba on every core of this machine."""

    name = "cpu"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        return f"numba on the CPU ({numba.get_num_threads()} threads)"

    def __init__(self, cells: np.ndarray, rules: Rules) -> None:
        self._shape = np.array(cells.shape, dtype=np.int64)
        nz, ny, nx = cells.shape
        nxp = (nx + 2 + 7) // 8 * 8
        self._grid = np.full((nz + 2, ny + 2, nxp), SOLID_ID, dtype=np.uint8)
        self._words = self._grid.view(np.int64)
        self._rules = rules
        self._weights = rules.radix ** INVERSE_SYMMETRIES.astype(np.int64)
        self.set_cells(cells)

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        _run(
            self._grid,
            self._words,
            self._shape,
            t,
            n,
            seed,
            self._rules.table,
            SYMMETRIES,
            self._weights,
            _OFFSETS,
        )

    def level(self, t: int, seed: int) -> None:
        levelling.level(self._interior(), self._rules, t, seed)

    def _interior(self) -> np.ndarray:
        nz, ny, nx = self._shape
        return self._grid[1 : nz + 1, 1 : ny + 1, 1 : nx + 1]

    def get_cells(self) -> np.ndarray:
        out = np.empty(tuple(self._shape), dtype=np.uint8)
        _copy_interior(self._grid, out)
        return out

    def set_cells(self, cells: np.ndarray) -> None:
        self._interior()[...] = cells
        self._note_written(cells, whole=True)

    def get_region(self, region):
        return self._interior()[region].copy()

    def set_region(self, region, values):
        self._interior()[region] = values
        self._note_written(np.asarray(values), whole=False)
