"""The reference backend: plain numpy, written to be read. It is the executable specification;
every other backend must equal it bit for bit.

One step, for the blocks of partition offset ``offset(t)``:

1. pad the grid with solid cells so that the blocks tile it exactly;
2. view it as blocks of 8 cells in cell order ``c = dx + 2*dy + 4*dz``;
3. draw each block's hash; bits 0-2 pick the symmetry, bits 8-15 the random byte;
4. read the block's cells in the order of its symmetry (logical cells);
5. look up the entry of the logical materials; where the random byte passes the entry's
   threshold, gather the logical cells through the entry's permutation;
6. put the cells back in physical order and strip the padding.
"""

from __future__ import annotations

import numpy as np

from ..core import (
    INVERSE_SYMMETRIES,
    MATERIAL_MASK,
    PERM_MASK,
    SOLID_ID,
    SYMMETRIES,
    THRESHOLD_SHIFT,
    block_hash,
    offset,
)
from ..rules import Rules
from .base import Backend

_CELLS = np.arange(8)


def step(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """One step of ``cells`` (``uint8``, ``(nz, ny, nx)``); returns a new array."""
    nz, ny, nx = cells.shape
    o = offset(t)
    # Block j along an axis covers cells 2j - o and 2j - o + 1: pad o cells before, and after
    # as many as make the length even.
    pad = [(oa, (n + oa) % 2) for n, oa in zip(cells.shape, o, strict=True)]
    padded = np.pad(cells, pad, constant_values=SOLID_ID)
    bz, by, bx = (s // 2 for s in padded.shape)
    blocks = padded.reshape(bz, 2, by, 2, bx, 2).transpose(0, 2, 4, 1, 3, 5).reshape(-1, 8)

    jz, jy, jx = np.meshgrid(np.arange(bz), np.arange(by), np.arange(bx), indexing="ij")
    h = block_hash(jz.ravel(), jy.ravel(), jx.ravel(), t, seed)
    symmetry = (h & 7).astype(np.int64)
    random_byte = (h >> 8) & 0xFF

    logical = np.take_along_axis(blocks, SYMMETRIES[symmetry], axis=1)
    index = ((logical & MATERIAL_MASK).astype(np.int64) * rules.radix**_CELLS).sum(axis=1)
    entry = rules.table[index]
    src = ((entry[:, None] & PERM_MASK) >> (3 * _CELLS).astype(np.uint32)) & 7
    moved = np.take_along_axis(logical, src.astype(np.int64), axis=1)
    accepted = random_byte >= (entry >> THRESHOLD_SHIFT)
    logical = np.where(accepted[:, None], moved, logical)
    physical = np.take_along_axis(logical, INVERSE_SYMMETRIES[symmetry], axis=1)

    out = physical.reshape(bz, by, bx, 2, 2, 2).transpose(0, 3, 1, 4, 2, 5)
    out = out.reshape(padded.shape)
    return np.ascontiguousarray(out[o[0] : o[0] + nz, o[1] : o[1] + ny, o[2] : o[2] + nx])


class ReferenceBackend(Backend):
    """Plain numpy, one step at a time; slow, exact, and the definition of exact."""

    name = "reference"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        return "numpy on the CPU (1 thread)"

    def __init__(self, cells: np.ndarray, rules: Rules) -> None:
        self._cells = cells.copy()
        self._rules = rules

    def run(self, t: int, n: int, seed: int) -> None:
        for i in range(n):
            self._cells = step(self._cells, self._rules, t + i, seed)

    def get_cells(self) -> np.ndarray:
        return self._cells.copy()

    def set_cells(self, cells: np.ndarray) -> None:
        self._cells = cells.copy()

    def get_region(self, region):
        return self._cells[region].copy()

    def set_region(self, region, values):
        self._cells[region] = values
