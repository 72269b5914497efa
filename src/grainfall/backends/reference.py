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

With momentum (``MaterialTable.momentum``), each cell carries an aux byte (:data:`~grainfall.
core.AUX_DTYPE`) beside it, which every move (of a block step or of a pass) takes with it; the
reference keeps a cell and its aux byte as one ``uint16`` (:func:`~grainfall.core.widen`),
so a move is one assignment. A mover's (``Rules.momentum``: grains and liquids) aux byte is its
fall (:func:`~grainfall.core.fall_state`): age ``a`` and balance ``b``, with ``g0 =
FALL_GAIN[a]`` and ``g1 = FALL_GAIN[min(a + 1, FALL_AGE_MAX)]``. In step 5 every block first
*falls*, for each mover in its upper half:

* over a cell it sinks into, it is *falling*: owed ``o = b + g0``, it is *free* when ``o >= 1``,
  or ``o == 0`` and ``g1 == 1`` (it would be owed a cell next step, when it will lie in a
  block's lower half and cannot fall: it moves a cell ahead instead); then it ages one step
  (``a + 1``, at most ``FALL_AGE_MAX``) with balance ``o``. Otherwise it is *held*: the look-up
  sees it as a solid, so it stays, and it ages the two steps until it can fall again, balance
  ``o + g1``;
* over a mover that is falling too (age ``a'`` above 0), it is *carried*: it stays, pushes
  the cell under it on (that one's age becomes ``max(a, a')``), and ages two steps from that
  age, balance ``min(o + g1, 1)``: a column falls as one, as fast as its fastest cell; but
  not a grain (``Momentum.rubs``) that *rubs*: where a cell beside it in the block's upper
  half (along x or y) is at rest, a mover of age 0 or a cell it cannot sink into that is no
  mover (a wall), friction holds it: it has landed;
* over anything else it has landed: age and balance 0.

The block then looks up its entry with its held cells as solids; its cells move with their
falls, and a mover that the permutation takes from the upper half of the block to the lower
spends a cell of its balance (a byte keeps it clipped to -1..1; the movers' lower cells and
every other cell keep their bytes as they were). So a cell released at rest waits 12 steps,
then falls ``a**2 // (2 * FALL_AGE_MAX)`` cells by age ``a``, give or take one, and from age
``FALL_AGE_MAX`` one cell per step.

With reactions (``MaterialTable.reactions``), each block then draws a second hash from its
own and looks at one pair of its cells that touch by a face: where they are the reactants of
a reaction and the hash passes its threshold, they become its products
(:data:`~grainfall.core.REACTION_EDGES` says how, bit for bit).

With heat (``MaterialTable.has_heat``), each cell's aux byte holds its energy, and each block
then lets heat flow between its touching cells and its cells change phase
(:data:`~grainfall.core.HEAT_SALT` says how, bit for bit; ``Rules.heat`` holds the tables).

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
    FALL_AGE_MAX,
    FALL_GAIN,
    HEAT_DEAD,
    HEAT_SALT,
    INVERSE_SYMMETRIES,
    MATERIAL_MASK,
    PERM_MASK,
    REACTION_EDGES,
    REACTION_SALT,
    REACTS,
    SOLID_ID,
    SYMMETRIES,
    TAG_MASK,
    THRESHOLD_SHIFT,
    block_hash,
    cell_hash,
    cells_of,
    class_places,
    fall_byte,
    fall_state,
    jet_pushed,
    level_key,
    levels_after,
    mix32,
    offset,
    split,
    widen,
)
from ..rules import Heat, Levelling, Rules
from . import sliding
from .base import Backend, block_layer_origin

_CELLS = np.arange(8)
_UPPER = _CELLS >= 4
_BELOW = np.where(_UPPER, _CELLS - 4, _CELLS)  # the cell under an upper cell
_UPPER_OF = np.where(_UPPER, _CELLS, _CELLS + 4)  # the cell over a lower cell
_BESIDE_X, _BESIDE_Y = _CELLS ^ 1, _CELLS ^ 2  # the cells beside each in its half of a block
_EDGES = np.array(REACTION_EDGES, dtype=np.int64)
_FACES = ndimage.generate_binary_structure(3, 1)  # 6-connectivity


def step(cells: np.ndarray, rules: Rules, t: int, seed: int) -> np.ndarray:
    """Step ``t`` of ``cells`` (``uint8``, ``(nz, ny, nx)``; with aux bytes, ``uint16`` from
    :func:`~grainfall.core.widen`); returns a new array."""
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
    material = (logical & MATERIAL_MASK).astype(np.int64)
    if rules.momentum is not None:
        age, balance, held = _fall(logical, material, rules)
        material = np.where(held, SOLID_ID, material)  # what the look-up sees
    entry = rules.table[(material * rules.radix**_CELLS).sum(axis=1)]
    src = (((entry[:, None] & PERM_MASK) >> (3 * _CELLS).astype(np.uint32)) & 7).astype(np.int64)
    accepted = (random_byte >= (entry >> THRESHOLD_SHIFT))[:, None]
    logical = np.where(accepted, np.take_along_axis(logical, src, axis=1), logical)
    if rules.momentum is not None:
        age, balance = (np.where(accepted, np.take_along_axis(a, src, axis=1), a)
                        for a in (age, balance))  # fmt: skip
        balance = balance - (accepted & ~_UPPER & (src >= 4))  # came down: a cell spent
        mover = rules.momentum.movers[logical & MATERIAL_MASK]
        falls = np.where(mover, fall_byte(age, balance), logical >> 8)
        logical = (logical & 0xFF) | (falls << 8).astype(np.uint16)
    physical = np.take_along_axis(logical, INVERSE_SYMMETRIES[symmetry], axis=1)
    if rules.reactions is not None:
        _react(physical, h, rules.reactions, rules.heat)
    if rules.heat is not None:
        _conduct(physical, h, rules.heat)

    out = physical.reshape(bz, by, bx, 2, 2, 2).transpose(0, 3, 1, 4, 2, 5)
    out = out.reshape(padded.shape)
    return np.ascontiguousarray(out[o[0] : o[0] + nz, o[1] : o[1] + ny, o[2] : o[2] + nx])


def _at_rest(material, age, momentum, beside):
    """Per cell of blocks (``(blocks, 8)``), whether its neighbour ``beside`` is at rest for
    it: a mover of age 0, or a cell that is no mover and that it cannot sink into."""
    other = material[:, beside]
    still = np.where(momentum.movers[other], age[:, beside] == 0, True)
    return still & (momentum.movers[other] | ~momentum.sinks_into[material, other])


def _fall(logical, material, rules: Rules):
    """The fall of momentum (module docstring) in blocks of ``logical`` cells (``uint16``,
    ``(blocks, 8)``, aux bytes high) of ``material`` ids: ``(age, balance, held)``, each
    ``(blocks, 8)``, the cells' falls after it (meaningful for movers) and the held cells."""
    momentum = rules.momentum
    age, balance = fall_state((logical >> 8).astype(np.int64))
    owed = balance + FALL_GAIN[age]
    then = FALL_GAIN[np.minimum(age + 1, FALL_AGE_MAX)]
    upper = _UPPER & momentum.movers[material]
    below = material[:, _BELOW]
    falling = upper & momentum.sinks_into[material, below]
    free = falling & ((owed >= 1) | ((owed == 0) & (then == 1)))
    held = falling & ~free
    carried = upper & ~falling & momentum.movers[below] & (age[:, _BELOW] > 0)
    rubs = _at_rest(material, age, momentum, _BESIDE_X) | _at_rest(
        material, age, momentum, _BESIDE_Y
    )
    carried &= ~(rubs & momentum.rubs[material])
    pushed = np.where(carried, np.maximum(age, age[:, _BELOW]), 0)[:, _UPPER_OF]
    age = np.where(~_UPPER & (pushed > 0), np.maximum(age, pushed), age)  # the carriers' lows
    once = np.minimum(age + 1, FALL_AGE_MAX)
    twice = np.minimum(np.where(carried, age[:, _BELOW], age) + 2, FALL_AGE_MAX)
    age = np.select([free, held | carried, upper], [once, twice, 0], age)
    balance = np.select(
        [free, held, carried, upper], [owed, owed + then, np.minimum(owed + then, 1), 0], balance
    )
    return age, balance, held


def _react(physical: np.ndarray, h: np.ndarray, reactions: np.ndarray, heat: Heat | None) -> None:
    """The reactions of blocks of ``physical`` cells (``(blocks, 8)``, ``uint8``, or
    ``uint16`` with aux bytes high) of hashes ``h`` (``uint32``, ``(blocks,)``), in place
    (:data:`~grainfall.core.REACTION_EDGES`); with ``heat`` a product's energy is its cell's
    plus ``Heat.reacted``, clamped to a byte and taken through ``Heat.phase``; without, its
    aux byte is 0 (at rest)."""
    r = mix32(h ^ np.uint32(REACTION_SALT))
    edge = _EDGES[(r >> 8) % len(_EDGES)]
    rows = np.arange(len(physical))
    p, q = physical[rows, edge[:, 0]], physical[rows, edge[:, 1]]
    a, b = (p & MATERIAL_MASK).astype(np.int64), (q & MATERIAL_MASK).astype(np.int64)
    entry = reactions[a, b]
    fires = ((entry & REACTS) != 0) & ((r & 0xFF) >= ((entry >> 8) & 0xFF))
    # a product keeps its cell's tags (TAG_MASK clears the aux byte)
    products = (entry & MATERIAL_MASK, (entry >> 3) & MATERIAL_MASK)
    for side, (cells, column, product) in enumerate(zip((p, q), edge.T, products, strict=True)):
        made = product[fires].astype(np.uint16)
        if heat is not None:
            gained = heat.reacted[a[fires], b[fires], side]
            energy = np.clip((cells[fires] >> 8).astype(np.int64) + gained, 0, 255)
            after = heat.phase[made, energy]
            made = (after & MATERIAL_MASK) | (after >> 8) << 8
        physical[rows[fires], column[fires]] = (cells[fires] & TAG_MASK) | made


def _conduct(physical: np.ndarray, h: np.ndarray, heat: Heat) -> None:
    """Heat flow and phase changes in blocks of ``physical`` cells (``uint16``, ``(blocks,
    8)``, each cell's energy in its high byte) of hashes ``h`` (``uint32``, ``(blocks,)``),
    in place (:data:`~grainfall.core.HEAT_SALT`)."""
    bits = mix32(h ^ np.uint32(HEAT_SALT)).astype(np.int64)
    axis = (h.astype(np.int64) >> 16) % 3
    rows = np.arange(len(physical))
    m = (physical & MATERIAL_MASK).astype(np.int64)
    e = (physical >> 8).astype(np.int64)
    warm = heat.conducts[m]
    for k in range(4):  # the block's 4 pairs along its axis: each cell in one of them
        p, q = _EDGES[4 * axis + k, 0], _EDGES[4 * axis + k, 1]
        byte = (bits >> (8 * k)) & 0xFF
        mp, mq, ep, eq = m[rows, p], m[rows, q], e[rows, p], e[rows, q]
        d = heat.temperature[mp, ep].astype(np.int64) - heat.temperature[mq, eq]
        f = (heat.conductance[mp, mq].astype(np.int64) * np.abs(d) + (byte << 8)) >> 16
        hot_p = d > 0
        hot, cold = np.where(hot_p, ep, eq), np.where(hot_p, eq, ep)
        f = np.minimum(f, np.minimum(hot, 255 - cold))
        f = np.where(warm[rows, p] & warm[rows, q] & (np.abs(d) >= HEAT_DEAD), f, 0)
        flow = np.where(hot_p, f, -f)  # from p to q
        e[rows, p] -= flow
        e[rows, q] += flow
    after = heat.phase[m, e].astype(np.uint16)
    changed = (physical & TAG_MASK) | (after & MATERIAL_MASK) | (after >> 8) << 8
    physical[:] = np.where(warm, changed, physical)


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
        # with aux bytes, each cell and its byte as one uint16 (widen): moves carry both
        self._cells = np.zeros(cells.shape, np.uint16 if rules.has_aux else np.uint8)
        self.set_cells(cells)

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        for i in range(t, t + n):
            self._cells = block_step(self._cells, self._rules, i, seed, self._jz_origin)

    def passes(self, t: int, seed: int) -> None:
        self._cells = passes(self._cells, self._rules, t, seed)

    def get_cells(self) -> np.ndarray:
        return cells_of(self._cells)

    def set_cells(self, cells: np.ndarray) -> None:
        self.set_region((slice(None),) * 3, cells)
        self._note_written(cells, whole=True)

    def get_aux(self) -> np.ndarray:
        if not self._rules.has_aux:
            return super().get_aux()
        return split(self._cells)[1]

    def set_aux(self, aux: np.ndarray) -> None:
        if not self._rules.has_aux:
            super().set_aux(aux)
        self._cells = widen(self.get_cells(), aux)

    def get_region(self, region):
        return cells_of(self._cells[region])

    def set_region(self, region, values):
        old = self._cells[region]
        if old.dtype == np.uint16:
            self._cells[region] = self._rules.fresh_state(old, values)
        else:
            self._cells[region] = values
        self._note_written(np.asarray(values), whole=False)

    def get_state(self, region):
        return self._cells[region].copy()

    def set_state(self, region, state):
        self._cells[region] = state
        self._note_written(cells_of(state), whole=False)
