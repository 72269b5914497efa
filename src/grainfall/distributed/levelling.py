"""The levelling pass of :func:`grainfall.backends.reference.level_fluid` on a grid cut into slabs.

Each process holds its own layers. A body of fluid may reach across many of them, and its
sources and exits are paired in one order over the whole body, so the pass is exact only if
every process agrees on what the whole grid would say. Per fluid (in the fluid's frame: a gas
sees the grid upside down):

1. each process labels the bodies within its layers, a stretch of layers at a time
   (:func:`grainfall.core.stretches`; union-find in numba, every link to the smaller index,
   so a component's root is its first cell); a component's provisional name is the flat
   index (C order, whole grid) of that cell. The layers beside a slab come from its
   neighbours, and the names of their bodies at the shared face; every process gathers the
   pairs of names that touch across faces between stretches and slabs and joins them (the
   same union on every process). A body's name is then its first cell in C order: the
   reference's numbering;
2. which bodies rest is gathered the same way (a short list of names);
3. one numba pass per stretch finds the sources (cells of a resting body under a displaced
   cell) and the exits (displaced cells beside a body, owned by the lowest name beside them)
   in C order; a body's highest source and then its lowest exit are gathered, and only the
   exits below the one and the sources above the other can move (the host pass's filter);
4. every layer belongs to one process, so the count of each body's sources and exits at each
   height (gathered: a body-by-height table) gives every cell its place in its body's order:
   the sources above it, then its place within its own height (a keyed shuffle of the C order,
   :func:`~grainfall.core.class_places`);
5. the ``i``-th source and the ``i``-th exit of a body are paired; both processes find the
   pair from the tables, the exit's process decides whether the move happens (the jet rule
   needs the cell under the exit), and one all-to-all carries each side's cell to the other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..backends.levelling import find_root
from ..core import (
    MATERIAL_MASK,
    SOLID_ID,
    cell_hash,
    class_places,
    jet_pushed,
    level_key,
    material_counts,
    stretches,
)
from ..rules import Levelling, Rules
from .parts import Part

_NONE = np.int64(1) << 62
#: Bits for a height in the keys of :class:`_Order` (grids up to 2**23 layers).
_Z_BITS = 24


@dataclass(frozen=True)
class OwnedLayers:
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


def present(slab: OwnedLayers, comm) -> np.ndarray:
    """Per material id, whether the whole grid holds it: bool, ``(8,)`` (collective; the
    passes keep every count, so it holds for all of them)."""
    _, ny, nx = slab.read(0, 1).shape
    tally = sum(material_counts(slab.read(a, b)) for a, b in stretches(0, slab.layers, ny * nx))
    return comm.allreduce(tally) > 0


def level(slab: OwnedLayers, part: Part, parts: list[Part], nz: int, rules: Rules,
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


def _trade_edge_layers(comm, frame: _Frame, to_below: np.ndarray, to_above: np.ndarray, fill):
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


def _sorted_by_body_and_height(body, z, y, x, key: int, highest_first: bool):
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


@numba.njit(cache=True)
def _roots(material, fluid):
    """Per cell of ``material`` (``uint8``, ``(k, ny, nx)``) its component's root among the
    6-connected cells of ``fluid`` (the component's first cell, a flat index), -1 elsewhere:
    int64, flat."""
    _, ny, nx = material.shape
    flat = material.ravel()
    parent = np.full(flat.size, -1, dtype=np.int64)
    for i in range(flat.size):
        if flat[i] != fluid:
            continue
        parent[i] = i
        x, y = i % nx, (i // nx) % ny
        for j, beside in ((i - 1, x > 0), (i - nx, y > 0), (i - ny * nx, i >= ny * nx)):
            if beside and flat[j] == fluid:
                a, b = find_root(parent, i), find_root(parent, j)
                if a != b:  # the larger root under the smaller: a root is the first cell
                    parent[max(a, b)] = min(a, b)
    for i in range(flat.size):
        if parent[i] >= 0:
            parent[i] = find_root(parent, i)
    return parent


@numba.njit(cache=True)
def _resting_roots(material, under, roots, fluid, displaces):
    """The roots (sorted) of the components that rest on something: a cell over what is
    neither the fluid nor displaced (``under``: the layer under the first one)."""
    _, ny, nx = material.shape
    layer = ny * nx
    m, below = material.ravel(), under.ravel()
    rests = np.zeros(roots.size, dtype=np.bool_)
    for i in range(roots.size):
        if roots[i] < 0:
            continue
        support = below[i] if i < layer else m[i - layer]
        if support != fluid and not displaces[support]:
            rests[roots[i]] = True
    return np.flatnonzero(rests)


@numba.njit(cache=True, parallel=True)
def _candidates(material, under, over, names, under_names, over_names, rests, fluid, displaces):
    """Sources (the cells of a resting body, ``rests`` per cell, under a displaced cell) and
    exits (displaced cells beside a body: the lowest name beside them owns them) of a stretch,
    in C order: ``(source flat indices, source names, exit flat indices, exit owners, exit
    over a displaced cell)``; ``under``/``over`` and their names: the layers beside it. In
    parallel over layers, each into room for a whole layer, then packed."""
    k, ny, nx = material.shape
    layer = ny * nx
    m, below_layer, above_layer = material.ravel(), under.ravel(), over.ravel()
    sources = np.empty(m.size, dtype=np.int64)
    source_names = np.empty(m.size, dtype=np.int64)
    exits = np.empty(m.size, dtype=np.int64)
    owners = np.empty(m.size, dtype=np.int64)
    over_open = np.empty(m.size, dtype=np.bool_)
    counts = np.zeros((k, 2), dtype=np.int64)
    for z in numba.prange(k):
        n_src = n_exit = z * layer
        for i in range(z * layer, (z + 1) * layer):
            y, x = (i // nx) % ny, i % nx
            above = above_layer[i % layer] if z == k - 1 else m[i + layer]
            if m[i] == fluid:
                if rests[i] and displaces[above]:
                    sources[n_src], source_names[n_src] = i, names[i]
                    n_src += 1
                continue
            if not displaces[m[i]]:
                continue
            owner = _NONE
            if x > 0:
                owner = min(owner, names[i - 1])
            if x + 1 < nx:
                owner = min(owner, names[i + 1])
            if y > 0:
                owner = min(owner, names[i - nx])
            if y + 1 < ny:
                owner = min(owner, names[i + nx])
            owner = min(owner, under_names[i % layer] if z == 0 else names[i - layer])
            owner = min(owner, over_names[i % layer] if z == k - 1 else names[i + layer])
            if owner != _NONE:
                below = below_layer[i % layer] if z == 0 else m[i - layer]
                exits[n_exit], owners[n_exit], over_open[n_exit] = i, owner, displaces[below]
                n_exit += 1
        counts[z, 0], counts[z, 1] = n_src - z * layer, n_exit - z * layer
    total_src, total_exit = counts[:, 0].sum(), counts[:, 1].sum()
    out = (np.empty(total_src, np.int64), np.empty(total_src, np.int64),
           np.empty(total_exit, np.int64), np.empty(total_exit, np.int64),
           np.empty(total_exit, np.bool_))  # fmt: skip
    at_src = at_exit = 0
    for z in range(k):
        for j in range(counts[z, 0]):
            out[0][at_src + j], out[1][at_src + j] = (
                sources[z * layer + j],
                source_names[z * layer + j],
            )
        for j in range(counts[z, 1]):
            e = z * layer + j
            out[2][at_exit + j], out[3][at_exit + j], out[4][at_exit + j] = (
                exits[e],
                owners[e],
                over_open[e],
            )
        at_src += counts[z, 0]
        at_exit += counts[z, 1]
    return out


def _per_name(names: np.ndarray, values: np.ndarray, reduce, comm) -> Callable:
    """A function giving, for names, the ``reduce`` (``np.maximum`` or ``np.minimum``) of the
    values every process found for them (collective; -1, or ``_NONE`` for a minimum, for a
    name none found)."""
    fill = -1 if reduce is np.maximum else _NONE

    def reduced(names, values):
        keys, at = np.unique(names, return_inverse=True)
        best = np.full(keys.size, fill, dtype=np.int64)
        reduce.at(best, at, values)
        return keys, best

    keys, best = reduced(names, values)  # here first: one pair per body to gather
    pairs = _gather(comm, np.stack([keys, best], axis=1).reshape(-1, 2))
    keys, best = reduced(pairs[:, 0], pairs[:, 1])

    def lookup(queried: np.ndarray) -> np.ndarray:
        if not keys.size:
            return np.full(queried.shape, fill, dtype=np.int64)
        where = np.minimum(np.searchsorted(keys, queried), keys.size - 1)
        return np.where(keys[where] == queried, best[where], fill)

    return lookup


def _level_fluid(slab: OwnedLayers, part, parts, nz, fluid: Levelling, key: int, comm) -> None:
    """One fluid's levelling pass over this process's owned layers (collective)."""
    run = _FluidPass(slab, _Frame(part, parts, nz, fluid.rises), fluid, comm)
    run.label_bodies()
    sources, exits = run.candidates()
    run.move(*run.places(sources, exits, key))


class _FluidPass:
    """The stages of one fluid's pass on one process (the module docstring's steps), in the
    fluid's frame. Sources are ``(body, z, y, x)`` and exits ``(body, z, y, x, open)``: arrays
    of names, frame coordinates (``z`` of the whole grid) and, for an exit, whether it lies
    over a cell the fluid displaces."""

    def __init__(self, slab: OwnedLayers, frame: _Frame, fluid: Levelling, comm) -> None:
        self.slab, self.frame, self.fluid, self.comm = slab, frame, fluid, comm
        m = slab.layers
        first, last = self.read(0, 1)[0], self.read(m - 1, m)[0]
        self.rows, self.layer = first.shape, first.size
        self.below_layer, self.above_layer = _trade_edge_layers(comm, frame, first, last, SOLID_ID)
        self.spans = list(stretches(0, m, self.layer))

    # --- the slab in the fluid's frame ----------------------------------------------------

    def read(self, a: int, b: int) -> np.ndarray:
        """Frame layers ``a .. b - 1`` of the slab (a gas sees them upside down)."""
        m = self.slab.layers
        return self.slab.read(m - b, m - a)[::-1] if self.fluid.rises else self.slab.read(a, b)

    def physical(self, z: np.ndarray) -> np.ndarray:
        """The slab's layers of frame layers ``z`` (counted from the slab's first)."""
        return self.slab.layers - 1 - z if self.fluid.rises else z

    def around(self, a: int, b: int):
        """Materials of layers ``a .. b - 1`` and of the layers just under and over them."""
        m = self.slab.layers
        cells = self.read(max(a - 1, 0), min(b + 1, m))
        under = cells[0] if a > 0 else self.below_layer
        over = cells[-1] if b < m else self.above_layer
        mid = cells[(1 if a > 0 else 0) : len(cells) - (1 if b < m else 0)]
        return mid & MATERIAL_MASK, under & MATERIAL_MASK, over & MATERIAL_MASK

    def values_at(self, z: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The cells at frame layers ``z`` (of the slab), rows ``y``, columns ``x``."""
        out = np.empty(z.size, dtype=np.uint8)
        for a, b in self.spans:
            here = np.flatnonzero((z >= a) & (z < b))
            if here.size:
                out[here] = self.read(a, b)[z[here] - a, y[here], x[here]]
        return out

    # --- 1, 2: bodies, and which rest -----------------------------------------------------

    def label_bodies(self) -> None:
        """Bodies, a stretch of layers at a time: components named by their first cell,
        joined across the faces between stretches and between slabs; which of them rest (on
        the floor, or on what is neither the fluid nor displaced). Only the names of each
        stretch's roots and the slab's two faces are kept, and the last stretch's labels:
        :meth:`named` labels any other stretch again."""
        fluid, layer = self.fluid, self.layer
        self.provisional, pairs, resting_names = [], [], []
        slab_bottom = previous_top = None
        for a, b in self.spans:
            material, under, _ = self.around(a, b)
            roots = _roots(material, fluid.material)
            base = (self.frame.z0 + a) * layer
            # a component's root is its own root: the roots in order, without a sort
            self.provisional.append(base + np.flatnonzero(roots == np.arange(roots.size)))
            names = np.where(roots >= 0, base + roots, _NONE)
            bottom = names[:layer].reshape(self.rows)
            if previous_top is None:
                slab_bottom = bottom
            else:  # touching the stretch below
                touching = (bottom != _NONE) & (previous_top != _NONE)
                pairs.append(_pairs(bottom[touching], previous_top[touching]))
            previous_top = names[-layer:].reshape(self.rows)
            resting_names.append(base + _resting_roots(material, under, roots, fluid.material,
                                                       fluid.displaces))  # fmt: skip
        self._last = (len(self.spans) - 1, roots)  # a slab of one stretch is labelled once
        from_below, from_above = _trade_edge_layers(
            self.comm, self.frame, slab_bottom, previous_top, _NONE
        )
        touching = (slab_bottom != _NONE) & (from_below != _NONE)
        pairs.append(_pairs(slab_bottom[touching], from_below[touching]))
        self.resolve = _join(_gather(self.comm, np.unique(np.concatenate(pairs), axis=0)))
        resting = _gather(self.comm, np.unique(self.resolve(np.concatenate(resting_names))))
        self.resting = np.unique(resting)
        self.from_below, self.from_above = self.resolve(from_below), self.resolve(from_above)

    def rests(self, names: np.ndarray) -> np.ndarray:
        """Whether the bodies ``names`` rest: bool, the shape of ``names``."""
        resting = self.resting
        if not resting.size:
            return np.zeros(names.shape, dtype=bool)
        return resting[np.minimum(np.searchsorted(resting, names), resting.size - 1)] == names

    def named(self, i: int):
        """Stretch ``i``: materials around it, its cells' names (``_NONE`` off the fluid)
        and whether each lies in a resting body."""
        material, under, over = self.around(*self.spans[i])
        last, roots = self._last
        if i != last:
            roots = _roots(material, self.fluid.material)
        base = (self.frame.z0 + self.spans[i][0]) * self.layer
        provisional = self.provisional[i]
        name_of = np.full(roots.size + 1, _NONE, dtype=np.int64)  # by root; the last: none
        rests_of = np.zeros(roots.size + 1, dtype=bool)
        name_of[provisional - base] = self.resolve(provisional)
        rests_of[provisional - base] = self.rests(name_of[provisional - base])
        return material, under, over, name_of[roots], rests_of[roots]

    # --- 3: sources and exits ---------------------------------------------------------------

    def candidates(self):
        """``(sources, exits)``, a stretch at a time, in C order (the next stretch is named
        one ahead, for the names over this one's top layer); only exits of resting bodies
        below their highest source, and sources above their body's lowest exit, can move
        (whole heights of a body: the order of the rest stays)."""
        layer, fluid = self.layer, self.fluid
        found = []
        below_names, ahead = self.from_below, self.named(0)
        for i, (a, _) in enumerate(self.spans):
            material, under, over, names, rest_cells = ahead
            ahead = self.named(i + 1) if i + 1 < len(self.spans) else None
            above_names = ahead[3][:layer] if ahead else self.from_above.ravel()
            parts = _candidates(material, under, over, names, below_names.ravel(), above_names,
                                rest_cells, fluid.material, fluid.displaces)  # fmt: skip
            found.append((a, parts))
            below_names = names[-layer:]

        def coordinates(column: int):
            z, y, x = [], [], []
            for a, parts in found:
                layers, rest = np.divmod(parts[column], layer)
                z.append(layers + a + self.frame.z0)
                y.append(rest // self.rows[1])
                x.append(rest % self.rows[1])
            return np.concatenate(z), np.concatenate(y), np.concatenate(x)

        s_z, s_y, s_x = coordinates(0)
        e_z, e_y, e_x = coordinates(2)
        s_body = np.concatenate([p[1] for _, p in found])
        e_body = np.concatenate([p[3] for _, p in found])
        e_open = np.concatenate([p[4] for _, p in found])
        exits = _select(self.rests(e_body), e_body, e_z, e_y, e_x, e_open)
        top = _per_name(s_body, s_z, np.maximum, self.comm)
        exits = _select(exits[1] < top(exits[0]), *exits)
        lowest = _per_name(exits[0], exits[1], np.minimum, self.comm)
        sources = _select(s_z > lowest(s_body), s_body, s_z, s_y, s_x)
        return sources, exits

    # --- 4: places in each body's order -----------------------------------------------------

    def places(self, sources, exits, key: int):
        """Each candidate's place in its body's order: ``(sources, s_k, exits, e_k, e_h,
        src, ext)``, the candidates sorted by body and height, their places, the exits'
        hashes and both orders' tables."""
        order, _, s_within = _sorted_by_body_and_height(*sources, key, True)
        sources = tuple(v[order] for v in sources)
        order, e_h, e_within = _sorted_by_body_and_height(*exits[:4], key, False)
        exits = tuple(v[order] for v in exits)
        src = _Order(_gather(self.comm, _table(sources[0], sources[1])), highest_first=True)
        ext = _Order(_gather(self.comm, _table(exits[0], exits[1])), highest_first=False)
        s_k = src.before(sources[0], sources[1]) + s_within
        e_k = ext.before(exits[0], exits[1]) + e_within
        return sources, s_k, exits, e_k, e_h, src, ext

    # --- 5: pairs, and the cells they trade -------------------------------------------------

    def move(self, sources, s_k, exits, e_k, e_h, src: _Order, ext: _Order) -> None:
        """Pair the k-th source and the k-th exit of a body while the source lies higher;
        the exit's process decides (an open exit, over a displaceable cell, takes a jet only
        when its hash passes the threshold of the drop); one all-to-all carries each side's
        cell to the other, and each process writes the cells it owns."""
        frame = self.frame
        s_pair = s_k < ext.totals(sources[0])
        (s_body, s_z, s_y, s_x), s_k = _select(s_pair, *sources), s_k[s_pair]
        partner_z = ext.height_of(s_body, s_k)
        s_move = s_z > partner_z
        e_pair = e_k < src.totals(exits[0])
        e_body, e_z, e_y, e_x, e_open, e_h, e_k = _select(e_pair, *exits, e_h, e_k)
        source_z = src.height_of(e_body, e_k)
        e_move = source_z > e_z
        approved = e_move & (~e_open | jet_pushed(e_h.astype(np.uint32), source_z - e_z))

        s_sel = np.flatnonzero(s_move)
        s_peer = frame.owner(partner_z[s_sel])
        e_sel = np.flatnonzero(e_move)
        e_peer = frame.owner(source_z[e_sel])
        outgoing, s_groups, e_groups = [], [], []
        for peer in range(self.comm.Get_size()):
            s_mine = s_sel[s_peer == peer]
            s_mine = s_mine[np.lexsort((s_k[s_mine], s_body[s_mine]))]
            e_mine = e_sel[e_peer == peer]
            e_mine = e_mine[np.lexsort((e_k[e_mine], e_body[e_mine]))]
            s_values = self.values_at(s_z[s_mine] - frame.z0, s_y[s_mine], s_x[s_mine])
            e_values = self.values_at(e_z[e_mine] - frame.z0, e_y[e_mine], e_x[e_mine])
            outgoing.append((s_values, e_values, approved[e_mine]))
            s_groups.append(s_mine)
            e_groups.append(e_mine)
        incoming = self.comm.alltoall(outgoing)
        moves = []  # (frame layer, y, x, new cell) of the cells written here
        for peer, (their_sources, their_exits, their_verdicts) in enumerate(incoming):
            # from the peer: its sources' cells for my exits, its exits' cells and verdicts
            # for my sources, each in the (body, k) order both sides sorted by
            s_mine, e_mine = s_groups[peer], e_groups[peer]
            take = their_verdicts.astype(bool)
            at = s_mine[take]
            moves.append((s_z[at], s_y[at], s_x[at], their_exits[take]))
            keep = approved[e_mine]
            at = e_mine[keep]
            moves.append((e_z[at], e_y[at], e_x[at], their_sources[keep]))
        z, y, x, values = (np.concatenate(c) for c in zip(*moves, strict=True))
        if z.size:
            self.slab.write(self.physical(z - frame.z0), y, x, values.astype(np.uint8))


def _select(keep: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows ``keep`` (a mask or indices) of each of ``columns``."""
    return tuple(c[keep] for c in columns)
