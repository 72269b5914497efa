"""The reference backend: plain numpy, written to be read. It is the executable specification;
every other backend must equal it bit for bit.

Step ``t`` is the block step of :func:`block_step`, then, when ``levels_after(t)`` (one step
in ``LEVEL_EVERY``), the levelling pass of :func:`level` and the sliding pass of
:mod:`grainfall.backends.sliding` (granular materials with an angle of repose).

The block step, for the blocks of partition offset ``offset(t)``:

1. pad the grid with solid cells so that the blocks tile it exactly;
2. view it as blocks of 8 cells in cell order ``c = dx + 2*dy + 4*dz``;
3. draw each block's hash; bits 0-2 pick the symmetry, bits 8-15 the random byte;
4. read the block's cells in the order of its symmetry (logical cells);
5. look up the entry of the logical materials; where the random byte passes the entry's
   threshold, gather the logical cells through the entry's permutation;
6. put the cells back in physical order and strip the padding.

The levelling pass gives liquids hydrostatics, which no rule inside a 2x2x2 block can: a
column released in a tank spreads to a level surface, and water in a U-tube stands at one
height on both sides. For each fluid of ``rules.levelling`` in turn (by id), on the grid as the
previous one left it, and for a gas on the grid flipped upside down (so "up" below means up for
a liquid and down for a gas):

1. a *body* is a 6-connected set of the fluid's cells; bodies are numbered by their first cell
   in C order. A body *rests* when one of its cells lies on the floor or on a cell that is
   neither the fluid nor one it displaces (a solid, a grain, a heavier liquid). Free-falling
   bodies have no pressure and are left alone;
2. its *sources* are its cells under a displaceable cell (its free surface); its *exits* are
   displaceable cells 6-adjacent to it (a displaceable cell next to several bodies is an exit of
   the first one);
3. sources are ordered highest first, exits lowest first; the ``n`` cells of one height of
   one body (its sources, or its exits) are numbered ``0 .. n - 1`` in C order and the one
   numbered ``r`` goes to place :func:`~grainfall.core.permute` ``(r, n, k)`` among them,
   ``k`` the :func:`~grainfall.core.class_key` of that height under
   :func:`~grainfall.core.level_key` ``(t, seed)`` (a keyed shuffle: no place is preferred,
   and no backend needs a sort beyond grouping by body and height);
4. the ``i``-th source and the ``i``-th exit swap cells (tags included) while the source lies
   higher than the exit; into an *open* exit (one over a displaceable cell: an orifice, the
   air beside a column or past an edge) only when :func:`~grainfall.core.jet_bits` of the
   exit's hash is below ``JET_ACCEPT[min(drop, JET_HEAD)]``, so pressure pushes fluid out of
   openings at a rate that grows as the square root of the head.

Every move lowers the fluid, so a body comes to rest with its free surface level within one
cell, as far as it reaches: across a tank, and through a pipe into the other vessel. Counts are
conserved: a pass only swaps cells.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..core import (
    INVERSE_SYMMETRIES,
    MATERIAL_MASK,
    PERM_MASK,
    SOLID_ID,
    SYMMETRIES,
    THRESHOLD_SHIFT,
    block_hash,
    cell_hash,
    class_places,
    jet_pushed,
    level_key,
    levels_after,
    offset,
)
from ..rules import Levelling, Rules
from . import sliding
from .base import Backend, block_layer_origin

_CELLS = np.arange(8)
_FACES = ndimage.generate_binary_structure(3, 1)  # 6-connectivity


def step(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """Step ``t`` of ``cells`` (``uint8``, ``(nz, ny, nx)``); returns a new array."""
    cells = block_step(cells, rules, t, seed)
    return passes(cells, rules, t, seed) if levels_after(t) else cells


def block_step(
    cells: np.ndarray, rules: Rules, t: int, seed: int, jz_origin: int = 0
) -> np.ndarray:
    """The block step of step ``t`` (no levelling); returns a new array. ``jz_origin``: the
    block layer, in a larger grid, of the first block layer here (a part of that grid)."""
    nz, ny, nx = cells.shape
    o = offset(t)
    # Block j along an axis covers cells 2j - o and 2j - o + 1: pad o cells before, and after
    # as many as make the length even.
    pad = [(oa, (n + oa) % 2) for n, oa in zip(cells.shape, o, strict=True)]
    padded = np.pad(cells, pad, constant_values=SOLID_ID)
    bz, by, bx = (s // 2 for s in padded.shape)
    blocks = padded.reshape(bz, 2, by, 2, bx, 2).transpose(0, 2, 4, 1, 3, 5).reshape(-1, 8)

    jz, jy, jx = np.meshgrid(np.arange(bz), np.arange(by), np.arange(bx), indexing="ij")
    h = block_hash(jz.ravel() + jz_origin, jy.ravel(), jx.ravel(), t, seed)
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


def passes(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """The passes after step ``t`` (module docstring): the levelling pass of each fluid, then
    the sliding pass; returns a new array."""
    out = cells.copy()
    key = level_key(t, seed)
    for fluid in rules.levelling:
        level_fluid(out[::-1] if fluid.rises else out, fluid, key)
    sliding.slide(out, rules, t, seed)  # the one implementation: see its module
    return out


def level_fluid(view: np.ndarray, fluid: Levelling, key: int) -> None:
    """Level the bodies of one fluid in ``view`` (``uint8``, ``(nz, ny, nx)``) in place."""
    material = view & MATERIAL_MASK
    body = material == fluid.material
    if not body.any():
        return
    open_ = fluid.displaces[material]
    labels, n = ndimage.label(body, _FACES)
    none = n + 1
    rests_on = np.ones_like(body)  # what lies under each cell stops it falling (z = 0: floor)
    rests_on[1:] = ~(body[:-1] | open_[:-1])
    resting = np.zeros(n + 2, dtype=bool)
    resting[labels[body & rests_on]] = True

    under_open = np.zeros_like(body)
    under_open[:-1] = open_[1:]
    sources = body & under_open & resting[labels]
    # each exit belongs to the lowest-numbered body beside it
    owner = np.where(body, labels, none)
    nearest = np.full(view.shape, none)
    for axis in range(3):
        for shift in (1, -1):
            nearest = np.minimum(nearest, _shifted(owner, shift, axis, none))
    exits = open_ & resting[nearest]

    z_src, i_src, _ = _ordered(sources, labels, key, highest_first=True)
    z_exit, i_exit, h_exit = _ordered(exits, nearest, key, highest_first=False)
    b_src, b_exit = labels.ravel()[i_src], nearest.ravel()[i_exit]
    n_src, n_exit = np.bincount(b_src, minlength=none), np.bincount(b_exit, minlength=none)
    # pair the i-th source of a body with its i-th exit: keep the first min(counts) of each
    keep_src = _rank(b_src) < n_exit[b_src]
    keep_exit = _rank(b_exit) < n_src[b_exit]
    z_src, i_src = z_src[keep_src], i_src[keep_src]
    z_exit, i_exit, h_exit = z_exit[keep_exit], i_exit[keep_exit], h_exit[keep_exit]
    over_open = np.zeros_like(body)
    over_open[1:] = open_[:-1]
    pushed = jet_pushed(h_exit, z_src - z_exit)
    moves = (z_src > z_exit) & (~over_open.ravel()[i_exit] | pushed)
    a, b = np.unravel_index(i_src[moves], view.shape), np.unravel_index(i_exit[moves], view.shape)
    view[a], view[b] = view[b], view[a]


def _shifted(a: np.ndarray, shift: int, axis: int, fill: int) -> np.ndarray:
    """``out[i] = a[i - shift]`` along ``axis``, ``fill`` where that is outside."""
    out = np.full_like(a, fill)
    src = [slice(None)] * 3
    dst = [slice(None)] * 3
    if shift > 0:
        src[axis], dst[axis] = slice(None, -shift), slice(shift, None)
    else:
        src[axis], dst[axis] = slice(-shift, None), slice(None, shift)
    out[tuple(dst)] = a[tuple(src)]
    return out


def _ordered(mask: np.ndarray, body: np.ndarray, key: int, highest_first: bool):
    """Heights, C-order indices and hashes of the cells of ``mask``, by body, then height
    (highest or lowest first), then by :func:`~grainfall.core.class_places` (a keyed shuffle
    of their C order) within one height of one body."""
    z, y, x = np.nonzero(mask)  # C order
    index = np.ravel_multi_index((z, y, x), mask.shape)
    owner = body[z, y, x]
    order = np.lexsort((-z if highest_first else z, owner))  # stable: C order within
    z, index, owner = z[order], index[order], owner[order]
    first = np.ones(z.size, dtype=bool)
    first[1:] = (np.diff(owner) != 0) | (np.diff(z) != 0)
    start = np.maximum.accumulate(np.where(first, np.arange(z.size), 0))
    order = np.empty(z.size, dtype=np.int64)
    order[start + class_places(owner, z, key, exits=not highest_first)] = np.arange(z.size)
    z, index = z[order], index[order]
    return z, index, cell_hash(*np.unravel_index(index, mask.shape), key)


def _rank(groups: np.ndarray) -> np.ndarray:
    """Position of each element within its run of equal values (``groups`` sorted)."""
    starts = np.r_[0, np.flatnonzero(np.diff(groups)) + 1]
    return np.arange(groups.size) - np.repeat(starts, np.diff(np.r_[starts, groups.size]))


class ReferenceBackend(Backend):
    """Plain numpy, one step at a time; slow, exact, and the definition of exact."""

    name = "reference"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        return "numpy on the CPU (1 thread)"

    def __init__(
        self, cells: np.ndarray, rules: Rules, *, sparse: bool = True, z_origin: int = 0
    ) -> None:
        self._jz_origin = block_layer_origin(z_origin)
        self._rules = rules
        self.set_cells(cells)

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        for i in range(t, t + n):
            self._cells = block_step(self._cells, self._rules, i, seed, self._jz_origin)

    def passes(self, t: int, seed: int) -> None:
        self._cells = passes(self._cells, self._rules, t, seed)

    def get_cells(self) -> np.ndarray:
        return self._cells.copy()

    def set_cells(self, cells: np.ndarray) -> None:
        self._cells = cells.copy()
        self._note_written(cells, whole=True)

    def get_region(self, region):
        return self._cells[region].copy()

    def set_region(self, region, values):
        self._cells[region] = values
        self._note_written(np.asarray(values), whole=False)
