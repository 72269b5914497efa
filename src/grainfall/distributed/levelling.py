"""The levelling pass of :func:`grainfall.backends.reference.level` on a grid cut into slabs.

Each process holds its own layers. A body of fluid may reach across many of them, and its
sources and exits are paired in one order over the whole body, so the pass is exact only if
every process agrees on what the whole grid would say. Per fluid (in the fluid's frame: a gas
sees the grid upside down):

1. each process labels the bodies within its layers, a stretch of layers at a time
   (:func:`grainfall.core.stretches`); a label's provisional name is the flat index (C order,
   whole grid) of its first cell. The layers beside a slab come from its neighbours, and the
   names of their bodies at the shared face; every process gathers the pairs of names that
   touch across faces between stretches and slabs and joins them (the same union on every
   process).
   A body's name is then its first cell in C order: the reference's numbering;
2. which bodies rest is gathered the same way (a short list of names);
3. every layer belongs to one process, so the count of each body's sources and exits at each
   height (gathered: a body-by-height table) gives every cell its place in its body's order:
   the sources above it, then its rank among the cells of its own layer (hash, then C order);
4. the ``i``-th source and the ``i``-th exit of a body are paired; both processes find the
   pair from the tables, the exit's process decides whether the move happens (the jet rule
   needs the cell under the exit), and one all-to-all carries each side's cell to the other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..core import (
    JET_ACCEPT,
    JET_HEAD,
    MATERIAL_MASK,
    SOLID_ID,
    cell_hash,
    class_places,
    jet_bits,
    level_key,
    material_counts,
    stretches,
)
from ..rules import Levelling, Rules
from .parts import Part

_NONE = np.int64(1) << 62
_FACES = ndimage.generate_binary_structure(3, 1)
#: Bits for a height in the keys of :class:`_Order` (grids up to 2**23 layers).
_Z_BITS = 24


@dataclass(frozen=True)
class Slab:
    """A process's owned layers as the pass reads and writes them, a stretch at a time (never
    all at once: the grid stays in its backend).

    Attributes:
        layers: how many layers it owns.
        read: ``read(lo, hi)``: a copy of its owned layers ``lo .. hi - 1`` (``uint8``,
            ``(hi - lo, ny, nx)``, counted from its first owned layer).
        write: ``write(z, y, x, values)``: set those cells (same counting) to ``values``.
    """

    layers: int
    read: Callable[[int, int], np.ndarray]
    write: Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]


def present(slab: Slab, comm) -> np.ndarray:
    """Per material id, whether the whole grid holds it: bool, ``(8,)`` (collective; the
    passes keep every count, so it holds for all of them)."""
    _, ny, nx = slab.read(0, 1).shape
    tally = sum(material_counts(slab.read(a, b)) for a, b in stretches(0, slab.layers, ny * nx))
    return comm.allreduce(tally) > 0


def level(slab: Slab, part: Part, parts: list[Part], nz: int, rules: Rules,
          present: np.ndarray, t: int, seed: int, comm) -> None:  # fmt: skip
    """The levelling pass after step ``t`` over this process's owned layers; ``present``: as
    :func:`present` gives. Collective over ``comm``."""
    key = level_key(t, seed)
    for fluid in rules.levelling:
        if fluid.displaces[SOLID_ID]:
            raise ValueError("the levelling pass treats the grid's outside as solid")
        if present[fluid.material]:
            _level_fluid(slab, part, parts, nz, fluid, key, comm)


def _mpi():
    from mpi4py import MPI

    return MPI


class _Frame:
    """A process's slab in the frame of one fluid: z up for a liquid, down for a gas."""

    def __init__(self, part: Part, parts: list[Part], nz: int, rises: bool) -> None:
        size = len(parts)
        if rises:
            self.z0 = nz - part.hi
            self.below = part.rank + 1 if part.rank + 1 < size else None
            self.above = part.rank - 1 if part.rank > 0 else None
            # frame layer z belongs to the process owning grid layer nz - 1 - z
            self.starts = np.array([nz - p.hi for p in parts[::-1]])
            self.ranks = np.arange(size)[::-1]
        else:
            self.z0 = part.lo
            self.below = part.rank - 1 if part.rank > 0 else None
            self.above = part.rank + 1 if part.rank + 1 < size else None
            self.starts = np.array([p.lo for p in parts])
            self.ranks = np.arange(size)

    def owner(self, z: np.ndarray) -> np.ndarray:
        """The process owning frame layers ``z``."""
        return self.ranks[np.searchsorted(self.starts, z, side="right") - 1]


def _swap(comm, frame: _Frame, to_below: np.ndarray, to_above: np.ndarray, fill):
    """Send a layer to each frame neighbour and get theirs: ``(from_below, from_above)``;
    ``fill`` where there is no neighbour (the grid's floor or ceiling)."""
    mpi = _mpi()
    got = []
    for send, dest, source in ((to_above, frame.above, frame.below),
                               (to_below, frame.below, frame.above)):  # fmt: skip
        recv = np.full_like(send, fill)
        comm.Sendrecv(
            np.ascontiguousarray(send), dest=mpi.PROC_NULL if dest is None else dest,
            recvbuf=recv, source=mpi.PROC_NULL if source is None else source,
        )  # fmt: skip
        got.append(recv)
    return got[0], got[1]


def _join(pairs: np.ndarray):
    """A function naming each provisional name by its body: the smallest name joined to it
    through ``pairs`` (``(k, 2)`` int64)."""
    nodes = np.unique(pairs)
    if not nodes.size:
        return lambda names: names
    index = np.searchsorted(nodes, pairs)
    graph = coo_matrix(
        (np.ones(len(pairs), dtype=np.int8), (index[:, 0], index[:, 1])),
        shape=(nodes.size, nodes.size),
    )
    _, component = connected_components(graph, directed=False)
    smallest = np.full(component.max() + 1, _NONE, dtype=np.int64)
    np.minimum.at(smallest, component, nodes)
    root = smallest[component]

    def resolve(names: np.ndarray) -> np.ndarray:
        at = np.minimum(np.searchsorted(nodes, names), nodes.size - 1)
        return np.where(nodes[at] == names, root[at], names)

    return resolve


def _pairs(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The distinct pairs ``(a[i], b[i])`` of names that touch across a face: ``(k, 2)``."""
    return np.unique(np.stack([a, b], axis=1), axis=0)


def _gather(comm, local: np.ndarray) -> np.ndarray:
    """Every process's ``local`` rows, concatenated in rank order."""
    return np.concatenate(comm.allgather(local))


class _Order:
    """Where the cells of one kind (sources or exits) stand in their bodies' orders.

    ``table``: rows ``(body, z, count)`` of the whole grid (each row from the one process
    owning layer ``z``)."""

    def __init__(self, table: np.ndarray, highest_first: bool) -> None:
        self.sign = -1 if highest_first else 1
        keys = self._keys(table[:, 0], table[:, 1])
        order = np.argsort(keys, kind="stable")
        self.keys, self.z = keys[order], table[order, 1]
        self.body = table[order, 0]
        self.prefix = np.r_[0, np.cumsum(table[order, 2])]

    def _keys(self, body: np.ndarray, z: np.ndarray) -> np.ndarray:
        """One int64 per (body, height) that sorts by body, then height in this order (a
        body's name is a cell index, below 2**40 for any grid a cluster holds)."""
        return (body << _Z_BITS) | (self.sign * z + (1 << (_Z_BITS - 1)))

    def base(self, body: np.ndarray) -> np.ndarray:
        """The place of each of ``body``'s first cell in the whole order."""
        return self.prefix[np.searchsorted(self.body, body, side="left")]

    def totals(self, body: np.ndarray) -> np.ndarray:
        """Cells of each of ``body``."""
        return self.prefix[np.searchsorted(self.body, body, side="right")] - self.base(body)

    def before(self, body: np.ndarray, z: np.ndarray) -> np.ndarray:
        """Cells of ``body`` in the heights before ``z`` (in this order)."""
        at = np.searchsorted(self.keys, self._keys(body, z), side="left")
        return self.prefix[at] - self.base(body)

    def height_of(self, body: np.ndarray, k: np.ndarray) -> np.ndarray:
        """The height of the ``k``-th cell of ``body`` (``k`` below its total)."""
        entry = np.searchsorted(self.prefix, self.base(body) + k, side="right") - 1
        return self.z[entry]


def _ordered(body, z, y, x, key: int, highest_first: bool):
    """Cells ``(body, z, y, x)`` sorted by body and height (they come in C order, which the
    sort keeps within a height): ``(order, hash, place within its body and height)``
    (:func:`~grainfall.core.class_places`)."""
    h = cell_hash(z, y, x, key).astype(np.int64)
    order = np.lexsort((-z if highest_first else z, body))  # stable: C order within
    within = class_places(body[order], z[order], key, exits=not highest_first)
    return order, h[order], within


def _table(body: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Rows ``(body, z, count)`` of cells sorted by body and height."""
    if not body.size:
        return np.empty((0, 3), dtype=np.int64)
    starts = np.flatnonzero(np.r_[True, (np.diff(body) != 0) | (np.diff(z) != 0)])
    counts = np.diff(np.r_[starts, body.size])
    return np.stack([body[starts], z[starts], counts], axis=1).astype(np.int64)


def _first_cells(labels: np.ndarray, body: np.ndarray, count: int) -> np.ndarray:
    """The flat index (C order) of the first cell of each label ``1 .. count``.

    ``ndimage.label`` numbers labels in the order their first cells come in C order, so a
    label's first cell is where the running maximum of the labels met grows."""
    flat = np.flatnonzero(body)
    met = labels.ravel()[flat]
    grows = np.r_[True, met[1:] > np.maximum.accumulate(met)[:-1]] if met.size else met > 0
    if not np.array_equal(met[grows], np.arange(1, count + 1)):  # not that order after all
        return flat[np.unique(met, return_index=True)[1]]
    return flat[grows]


def _level_fluid(slab: Slab, part, parts, nz, fluid: Levelling, key: int, comm) -> None:
    frame = _Frame(part, parts, nz, fluid.rises)
    m = slab.layers

    def read(a: int, b: int) -> np.ndarray:
        """Frame layers ``a .. b - 1`` of the slab (a gas sees them upside down)."""
        return slab.read(m - b, m - a)[::-1] if fluid.rises else slab.read(a, b)

    def physical(z: np.ndarray) -> np.ndarray:
        """The slab's layers of frame layers ``z`` (counted from the slab's first)."""
        return m - 1 - z if fluid.rises else z

    first, last = read(0, 1)[0], read(m - 1, m)[0]
    layer = first.size
    below_layer, above_layer = _swap(comm, frame, first, last, SOLID_ID)
    spans = list(stretches(0, m, layer))

    def around(a: int, b: int):
        """Materials of layers ``a .. b - 1`` and of the layers just under and over them."""
        cells = read(max(a - 1, 0), min(b + 1, m))
        under = cells[0] if a > 0 else below_layer
        over = cells[-1] if b < m else above_layer
        mid = cells[(1 if a > 0 else 0) : len(cells) - (1 if b < m else 0)]
        return mid & MATERIAL_MASK, under & MATERIAL_MASK, over & MATERIAL_MASK

    def values_at(z: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The cells at frame layers ``z`` (of the slab), rows ``y``, columns ``x``."""
        out = np.empty(z.size, dtype=np.uint8)
        for a, b in spans:
            here = np.flatnonzero((z >= a) & (z < b))
            if here.size:
                out[here] = read(a, b)[z[here] - a, y[here], x[here]]
        return out

    def labelled(material):
        body = material == fluid.material
        labels, count = ndimage.label(body, _FACES)
        return body, labels, count

    # 1. bodies, a stretch of layers at a time: labels named by their first cell, joined
    # across the faces between stretches and between slabs; which of them rest (on the
    # floor, or on what is neither the fluid nor displaced). Only the names of each label
    # and the slab's two faces are kept: each stretch is labelled again in step 2.
    provisional, pairs, resting_names = [], [], []
    slab_bottom = previous_top = None
    for a, b in spans:
        material, under, _ = around(a, b)
        body, labels, count = labelled(material)
        names = np.r_[_NONE, (frame.z0 + a) * layer + _first_cells(labels, body, count)]
        bottom = names[labels[0]]
        if previous_top is None:
            slab_bottom = bottom
        else:  # touching the stretch below
            touching = (bottom != _NONE) & (previous_top != _NONE)
            pairs.append(_pairs(bottom[touching], previous_top[touching]))
        previous_top = names[labels[-1]]
        support = np.concatenate([under[None], material[:-1]])
        rests = body & ~((support == fluid.material) | fluid.displaces[support])
        label_rests = np.zeros(count + 1, dtype=bool)
        label_rests[labels[rests]] = True
        resting_names.append(names[label_rests])
        provisional.append(names)
    from_below, from_above = _swap(comm, frame, slab_bottom, previous_top, _NONE)
    touching = (slab_bottom != _NONE) & (from_below != _NONE)
    pairs.append(_pairs(slab_bottom[touching], from_below[touching]))
    resolve = _join(_gather(comm, np.unique(np.concatenate(pairs), axis=0)))
    resting = np.unique(_gather(comm, np.unique(resolve(np.concatenate(resting_names)))))
    from_below, from_above = resolve(from_below), resolve(from_above)

    def rests(n):
        at = np.minimum(np.searchsorted(resting, n), max(resting.size - 1, 0))
        return (resting[at] == n) if resting.size else np.zeros(n.shape, dtype=bool)

    def named(i: int):
        """Stretch ``i``: materials around it, body mask, labels and cell names."""
        material, under, over = around(*spans[i])
        body, labels, _ = labelled(material)
        body_names = resolve(provisional[i])
        return material, under, over, body, labels, body_names, body_names[labels]

    # 2. sources (resting cells under a displaceable cell) and exits (displaceable cells
    # whose lowest-numbered neighbouring body rests), a stretch at a time, in C order; the
    # next stretch is labelled one ahead, for the names over this one's top layer
    sources, exits = [], []
    below_names, ahead = from_below, named(0)
    for i, (a, _) in enumerate(spans):
        material, under, over, body, labels, body_names, names = ahead
        ahead = named(i + 1) if i + 1 < len(spans) else None
        above_names = ahead[-1][0] if ahead else from_above
        open_ = fluid.displaces[material]
        above = np.concatenate([open_[1:], fluid.displaces[over][None]])
        found = np.nonzero(body & above & rests(body_names)[labels])
        sources.append((names[found], found[0] + a, found[1], found[2]))
        nearest = np.full(names.shape, _NONE, dtype=np.int64)
        np.minimum(nearest[1:], names[:-1], out=nearest[1:])
        np.minimum(nearest[:-1], names[1:], out=nearest[:-1])
        np.minimum(nearest[0], below_names, out=nearest[0])
        np.minimum(nearest[-1], above_names, out=nearest[-1])
        np.minimum(nearest[:, 1:], names[:, :-1], out=nearest[:, 1:])
        np.minimum(nearest[:, :-1], names[:, 1:], out=nearest[:, :-1])
        np.minimum(nearest[:, :, 1:], names[:, :, :-1], out=nearest[:, :, 1:])
        np.minimum(nearest[:, :, :-1], names[:, :, 1:], out=nearest[:, :, :-1])
        candidate = open_ & (nearest != _NONE)
        candidate[candidate] = rests(nearest[candidate])
        found = np.nonzero(candidate)
        # an open exit lies over a displaceable cell (the jet rule)
        support = np.concatenate([under[None], material[:-1]])
        over_open = fluid.displaces[support][found]
        exits.append((nearest[found], found[0] + a, found[1], found[2], over_open))
        below_names = names[-1]
    s_body, s_z, s_y, s_x = (np.concatenate(c) for c in zip(*sources, strict=True))
    e_body, e_z, e_y, e_x, e_open = (np.concatenate(c) for c in zip(*exits, strict=True))
    s_z, e_z = s_z + frame.z0, e_z + frame.z0

    # 3. each cell's place in its body's order
    order, _, s_within = _ordered(s_body, s_z, s_y, s_x, key, True)
    s_body, s_z, s_y, s_x = s_body[order], s_z[order], s_y[order], s_x[order]
    order, e_h, e_within = _ordered(e_body, e_z, e_y, e_x, key, False)
    e_body, e_z, e_y, e_x, e_open = (a[order] for a in (e_body, e_z, e_y, e_x, e_open))
    src = _Order(_gather(comm, _table(s_body, s_z)), highest_first=True)
    ext = _Order(_gather(comm, _table(e_body, e_z)), highest_first=False)
    s_k = src.before(s_body, s_z) + s_within
    e_k = ext.before(e_body, e_z) + e_within

    # 4. pairs: the k-th source and the k-th exit of a body, while the source lies higher
    s_pair = s_k < ext.totals(s_body)
    s_body, s_z, s_y, s_x, s_k = s_body[s_pair], s_z[s_pair], s_y[s_pair], s_x[s_pair], s_k[s_pair]
    partner_z = ext.height_of(s_body, s_k)
    s_move = s_z > partner_z
    e_pair = e_k < src.totals(e_body)
    e_body, e_z, e_y, e_x, e_h, e_k, e_open = (
        a[e_pair] for a in (e_body, e_z, e_y, e_x, e_h, e_k, e_open)
    )  # fmt: skip
    source_z = src.height_of(e_body, e_k)
    e_move = source_z > e_z
    # the exit's process decides: an open exit (over a displaceable cell) takes a jet only
    # when its hash passes the threshold of the drop
    drop = np.minimum(source_z - e_z, JET_HEAD)
    pushed = jet_bits(e_h.astype(np.uint32)) < JET_ACCEPT[np.maximum(drop, 0)]
    approved = e_move & (~e_open | pushed)

    size = comm.Get_size()
    s_sel = np.flatnonzero(s_move)
    s_peer = frame.owner(partner_z[s_sel])
    e_sel = np.flatnonzero(e_move)
    e_peer = frame.owner(source_z[e_sel])
    outgoing, s_groups, e_groups = [], [], []
    for peer in range(size):
        s_mine = s_sel[s_peer == peer]
        s_mine = s_mine[np.lexsort((s_k[s_mine], s_body[s_mine]))]
        e_mine = e_sel[e_peer == peer]
        e_mine = e_mine[np.lexsort((e_k[e_mine], e_body[e_mine]))]
        s_values = values_at(s_z[s_mine] - frame.z0, s_y[s_mine], s_x[s_mine])
        e_values = values_at(e_z[e_mine] - frame.z0, e_y[e_mine], e_x[e_mine])
        outgoing.append((s_values, e_values, approved[e_mine]))
        s_groups.append(s_mine)
        e_groups.append(e_mine)
    incoming = comm.alltoall(outgoing)
    moves = []  # (frame layer, y, x, new cell) of the cells written here
    for peer in range(size):
        # from the peer: its sources' cells for my exits, its exits' cells and verdicts for
        # my sources, each in the (body, k) order both sides sorted by
        their_sources, their_exits, their_verdicts = incoming[peer]
        s_mine, e_mine = s_groups[peer], e_groups[peer]
        take = their_verdicts.astype(bool)
        at = s_mine[take]
        moves.append((s_z[at], s_y[at], s_x[at], their_exits[take]))
        keep = approved[e_mine]
        at = e_mine[keep]
        moves.append((e_z[at], e_y[at], e_x[at], their_sources[keep]))
    z, y, x, values = (np.concatenate(c) for c in zip(*moves, strict=True))
    if z.size:
        slab.write(physical(z - frame.z0), y, x, values.astype(np.uint8))
