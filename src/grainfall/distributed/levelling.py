"""The levelling pass of :func:`grainfall.backends.reference.level_fluid` on a grid cut into slabs.

Each process holds its own layers. A body of fluid may reach across many of them, and its
sources and exits are paired in one order over the whole body, so the pass is exact only if
every process agrees on what the whole grid would say. Per fluid (in the fluid's frame: a gas
sees the grid upside down):

1. each process labels the bodies within its layers a stretch of layers at a time
   (:func:`grainfall.core.stretches`), each stretch with the layer under and over it, by the
   single-process pass's own stages (:mod:`grainfall.backends.levelling`: runs along x,
   joined by union-find); a piece's provisional name is the flat index (C order, whole grid)
   of its first cell. The layers beside a slab come from its neighbours; where two stretches
   name the same cells, the pairs of names are joined (each process its own), and where two
   slabs do, the pairs are gathered and joined (the same union on every process). A body's
   name is then its first cell in C order: the reference's numbering;
2. whether a body rests, and its highest source, are known to the process that holds it;
   those of the bodies that touch a slab face are gathered (per name);
3. the single-process stages find, per stretch, the exits below their body's highest source
   (displaced cells beside a body, owned by the lowest name beside them) and the sources
   (cells of a resting body under a displaced cell) in C order, with the bodies' names as
   their labels;
4. a body whose cells all lie in one process's layers (it touches no slab face: the pairs
   of names across the faces say which do) is ordered, paired and moved there by the
   single-process stage (:func:`grainfall.backends.levelling.moves`), its keys and hashes
   taken from the whole grid's layers; at one process, every body is such a one;
5. for the others, a body's lowest exit is gathered, and only the sources above it can move;
   every layer belongs to one process, so the count of each body's sources and exits at each
   height (gathered: a body-by-height table) gives every cell its place in its body's order:
   the sources above it, then its place within its own height (a keyed shuffle of the C order,
   :func:`~grainfall.core.class_places`); the ``i``-th source and the ``i``-th exit of a
   body are paired; both processes find the pair from the tables, the exit's process decides
   whether the move happens (the jet rule needs the cell under the exit), and one all-to-all
   carries each side's cell to the other.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numba
import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from ..backends import levelling as host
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
#: The labels of stretches that one fluid's pass keeps between its two walks over them (the
#: last stretch's are kept whatever their size).
_KEEP_BYTES = 16 << 20
#: Bits for a height in the keys of :class:`_Order` (grids up to 2**23 layers).
_Z_BITS = 24


@dataclass(frozen=True)
class OwnedLayers:
    """A process's owned layers as the pass reads and writes them, a stretch at a time (never
    all at once: the grid stays in its backend).

    Attributes:
        layers: how many layers it owns.
        read: ``read(lo, hi)``: a copy of its owned layers ``lo .. hi - 1`` (``uint8``,
            ``(hi - lo, ny, nx)``, counted from its first owned layer; ``uint16`` with each
            cell's aux byte high where the table has aux bytes: the passes move them along).
        write: ``write(z, y, x, values)``: set those cells (same counting) to ``values`` (as
            ``read`` gives them).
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


def _send(comm, frame: _Frame, layers: np.ndarray, up: bool, fill) -> np.ndarray:
    """Send ``layers`` to the frame neighbour above (``up``) or below, and get that of the
    other one (of the same shape); ``fill`` where there is none (the grid's floor or
    ceiling)."""
    mpi = _mpi()
    dest, source = (frame.above, frame.below) if up else (frame.below, frame.above)
    recv = np.full_like(layers, fill)
    comm.Sendrecv(
        np.ascontiguousarray(layers), dest=mpi.PROC_NULL if dest is None else dest,
        recvbuf=recv, source=mpi.PROC_NULL if source is None else source,
    )  # fmt: skip
    return recv


def _trade_edge_layers(comm, frame: _Frame, to_below: np.ndarray, to_above: np.ndarray, fill):
    """Send a layer to each frame neighbour and get theirs: ``(from_below, from_above)``."""
    return _send(comm, frame, to_above, True, fill), _send(comm, frame, to_below, False, fill)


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
    """The distinct pairs ``(a[i], b[i])`` of two namings of the same cells of a layer, where
    both name a body: ``(k, 2)``."""
    named = (a != _NONE) & (b != _NONE)
    return _distinct(np.stack([a[named], b[named]], axis=1))


def _distinct(pairs: np.ndarray) -> np.ndarray:
    """The distinct rows of ``pairs`` (``(k, 2)`` int64), sorted (``np.unique(axis=0)``
    without its structured copy)."""
    if not pairs.size:
        return pairs.reshape(0, 2)
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))]
    new = np.r_[True, (np.diff(pairs[:, 0]) != 0) | (np.diff(pairs[:, 1]) != 0)]
    return pairs[new]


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


class _Labelled(NamedTuple):
    """A stretch of layers with the layer under and over it (frame layers ``a - 1 .. b``),
    its fluid's runs and bodies as the single-process pass finds them
    (:func:`grainfall.backends.levelling.runs`, :func:`~grainfall.backends.levelling.join_runs`),
    and per fluid run its body's provisional name: the flat index of the body's first cell
    (C order, whole grid) within this view."""

    view: np.ndarray
    first: np.ndarray
    x0: np.ndarray
    x1: np.ndarray
    parent: np.ndarray
    provisional: np.ndarray

    @property
    def nbytes(self) -> int:
        """The bytes its arrays hold."""
        return sum(a.nbytes for a in self)

    def roots(self) -> np.ndarray:
        """The runs that are their body's root, in C order."""
        return np.flatnonzero(self.parent == np.arange(self.parent.size))

    def per_run(self, roots: np.ndarray, values: np.ndarray) -> np.ndarray:
        """Per run, the value of its root (``values`` per :meth:`roots`)."""
        of_root = np.empty(self.parent.size, dtype=values.dtype)
        of_root[roots] = values
        return of_root[self.parent]

    def layer_names(self, z: int, names: np.ndarray) -> np.ndarray:
        """Per cell of view layer ``z`` the ``names`` (per run) of its run, ``_NONE`` off the
        fluid: int64, flat ``(ny * nx)``."""
        _, ny, nx = self.view.shape
        return _layer_names(self.first, self.x0, self.x1, names, z, ny, nx)


@numba.njit(cache=True)
def _layer_names(first, x0, x1, names, z, ny, nx):
    out = np.full(ny * nx, _NONE, dtype=np.int64)
    for y in range(ny):
        r = z * ny + y
        for i in range(first[0, r], first[0, r + 1]):
            for x in range(x0[0, i], x1[0, i]):
                out[y * nx + x] = names[i]
    return out


def _per_name(names: np.ndarray, values: np.ndarray, reduce, comm, shared=None) -> Callable:
    """A function giving, for names, the ``reduce`` (``np.maximum`` or ``np.minimum``) of the
    values every process found for them (collective; -1, or ``_NONE`` for a minimum, for a
    name none found). Only the names that ``shared`` marks (bool, the shape of ``names``;
    None: all) are gathered: the others are this process's bodies alone."""
    fill = -1 if reduce is np.maximum else _NONE
    if shared is None:
        shared = np.ones(names.shape, dtype=bool)

    def reduced(names, values):
        keys, at = np.unique(names, return_inverse=True)
        best = np.full(keys.size, fill, dtype=np.int64)
        reduce.at(best, at, values)
        return keys, best

    keys, best = reduced(names[shared], values[shared])  # here first: one pair per body
    pairs = _gather(comm, np.stack([keys, best], axis=1).reshape(-1, 2))
    keys, best = reduced(pairs[:, 0], pairs[:, 1])
    own_keys, own_best = reduced(names[~shared], values[~shared])
    keys, best = np.concatenate([keys, own_keys]), np.concatenate([best, own_best])
    order = np.argsort(keys, kind="stable")
    keys, best = keys[order], best[order]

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
    # a body within this process's layers is ordered and paired here, as one process would;
    # the others with what every process holding part of them found
    crossing_sources, crossing_exits = run.crosses(sources[0]), run.crosses(exits[0])
    run.move_local(_select(~crossing_sources, *sources), _select(~crossing_exits, *exits), key)
    if run.crossing.size:  # the same on every process
        sources, exits = _select(crossing_sources, *sources), _select(crossing_exits, *exits)
        lowest = _per_name(exits[0], exits[1], np.minimum, comm)
        sources = _select(sources[1] > lowest(sources[0]), *sources)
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
        self.rows, self.layer, self.dtype = first.shape, first.size, first.dtype
        self.below_layer, self.above_layer = _trade_edge_layers(comm, frame, first, last, SOLID_ID)
        self.spans = list(stretches(0, m, self.layer))

    # --- the slab in the fluid's frame --------------------------------------------------------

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
        # uint8 whatever the cells' dtype: the host stages are compiled for it
        return tuple((c & MATERIAL_MASK).astype(np.uint8, copy=False) for c in (mid, under, over))

    def values_at(self, z: np.ndarray, y: np.ndarray, x: np.ndarray) -> np.ndarray:
        """The cells at frame layers ``z`` (of the slab), rows ``y``, columns ``x``."""
        out = np.empty(z.size, dtype=self.dtype)
        for a, b in self.spans:
            here = np.flatnonzero((z >= a) & (z < b))
            if here.size:
                out[here] = self.read(a, b)[z[here] - a, y[here], x[here]]
        return out

    # --- 1, 2: bodies, and which rest ---------------------------------------------------------

    def labelled(self, i: int) -> _Labelled:
        """Stretch ``i`` with the layers under and over it, labelled as one view."""
        a, b = self.spans[i]
        material, under, over = self.around(a, b)
        view = np.concatenate([under[None], material, over[None]])
        first, x0, x1 = host.runs(view, self.fluid.material, self.fluid.displaces)
        parent = host.join_runs(self.rows[0], first, x0, x1)
        run_row = np.repeat(np.arange(first.shape[1] - 1), np.diff(first[0]))
        base = (self.frame.z0 + a - 1) * self.layer  # the view's first cell
        provisional = base + run_row[parent] * self.rows[1] + x0[0, parent]
        return _Labelled(view, first, x0, x1, parent, provisional)

    def bodies_of(self, s: _Labelled, origin: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per fluid run of ``s`` (whose first layer is frame layer ``origin``): its body's
        name, the height under which the body's exits count (in the view's layers; -1 where
        the body does not rest or has no source) and over which its sources do (-1 where it
        rests, else beyond every layer); each found once per body's root, not per run."""
        roots = s.roots()
        names = self.resolve(s.provisional[roots])
        rests, top = self.rests(names), self.top(names)
        under = np.where(rests & (top >= 0), top - origin, -1)
        over = np.where(rests, -1, np.int64(1) << 40)
        return s.per_run(roots, names), s.per_run(roots, under), s.per_run(roots, over)

    def label_bodies(self) -> None:
        """Bodies, a stretch of layers at a time, each with the layers beside it (so its
        exits see the bodies over and under it): pieces named by their first cell, joined
        where two stretches, or two slabs, name the same cells (a stretch's layer beside
        it is its neighbour's own); which of them rest (on the floor, or on what is
        neither the fluid nor displaced). Only the names of resting pieces and of the faces
        are kept, and the labels of the last stretch and of as many others as
        ``_KEEP_BYTES`` holds: :meth:`candidates` labels any other stretch again."""
        pairs, pieces, self.kept, kept_bytes = [np.empty((0, 2), np.int64)], [], {}, 0
        below = slab_bottom = None  # (own top, over it) of the stretch below; this slab's
        for i, (a, b) in enumerate(self.spans):
            s = self.labelled(i)
            k = b - a
            faces = [s.layer_names(z, s.provisional) for z in (0, 1, k, k + 1)]
            if below is None:
                slab_bottom = faces[:2]
            else:
                pairs += [_pairs(faces[0], below[0]), _pairs(faces[1], below[1])]
            below = faces[2:]
            rests, _, top, _ = host.body_facts(self.rows[0], s.first, s.x0, s.x1, s.parent, 1,
                                               k + 1)  # fmt: skip
            roots = s.roots()
            top = np.where(top[roots] >= 0, top[roots] + self.frame.z0 + a - 1, -1)
            pieces.append((s.provisional[roots], rests[roots], top))
            if i == len(self.spans) - 1 or kept_bytes + s.nbytes <= _KEEP_BYTES:
                self.kept[i] = s
                kept_bytes += s.nbytes
        # this process's bodies first; then those that reach past its layers, joined by the
        # pairs of names at the slab faces, which are all that is gathered
        self._within = _join(_distinct(np.concatenate(pairs)))
        from_below = _send(self.comm, self.frame, np.stack([self._within(f) for f in below]),
                           True, _NONE)  # fmt: skip
        bottom = [self._within(f) for f in slab_bottom]
        across = [_pairs(bottom[0], from_below[0]), _pairs(bottom[1], from_below[1])]
        across = _gather(self.comm, _distinct(np.concatenate(across)))
        self._between = _join(across)
        self.crossing = np.unique(self._between(across.ravel()))
        names, rests, top = (np.concatenate(c) for c in zip(*pieces, strict=True))
        names = self.resolve(names)
        shared = self.crosses(names)
        own_resting = np.unique(names[rests & ~shared])
        shared_resting = _gather(self.comm, np.unique(names[rests & shared]))
        self.resting = np.union1d(own_resting, shared_resting)
        self.top = _per_name(names, top, np.maximum, self.comm, shared)

    def resolve(self, names: np.ndarray) -> np.ndarray:
        """The bodies' names (their first cells) of provisional names ``names``."""
        return self._between(self._within(names))

    def crosses(self, names: np.ndarray) -> np.ndarray:
        """Whether the bodies ``names`` have cells in two processes: bool."""
        crossing = self.crossing
        if not crossing.size:
            return np.zeros(names.shape, dtype=bool)
        at = np.minimum(np.searchsorted(crossing, names), crossing.size - 1)
        return crossing[at] == names

    def rests(self, names: np.ndarray) -> np.ndarray:
        """Whether the bodies ``names`` rest: bool, the shape of ``names``."""
        resting = self.resting
        if not resting.size:
            return np.zeros(names.shape, dtype=bool)
        return resting[np.minimum(np.searchsorted(resting, names), resting.size - 1)] == names

    # --- 3: sources and exits -----------------------------------------------------------------

    def candidates(self):
        """``(sources, exits)`` of resting bodies, a stretch at a time, in C order, found by
        the single-process pass's stages (:func:`grainfall.backends.levelling.exits`,
        :func:`~grainfall.backends.levelling.sources`) with the bodies' names as labels; only
        exits below their body's highest source can move (and of the sources, only those
        above their body's lowest exit: whole heights of a body, so the order of the rest
        stays)."""
        layer, nx, fluid = self.layer, self.rows[1], self.fluid
        found_sources, found_exits = [], []
        for i, (a, b) in enumerate(self.spans):
            s = self.kept.pop(i) if i in self.kept else self.labelled(i)
            k, origin = b - a, self.frame.z0 + a - 1  # the view's first layer in the frame
            names, under, over = self.bodies_of(s, origin)
            e_flat, e_body = host.exits(s.first, s.x0, s.x1, names, under, s.view.shape, 1, k + 1)
            s_flat, s_body = host.sources(s.first, s.x0, s.x1, names, over, s.view.shape, 1,
                                          k + 1)  # fmt: skip
            e_open = fluid.displaces[s.view.ravel()[e_flat - layer]]
            for found, flat, extra in ((found_sources, s_flat, (s_body,)),
                                       (found_exits, e_flat, (e_body, e_open))):  # fmt: skip
                z, rest = np.divmod(flat, layer)
                found.append((extra[0], z + origin, rest // nx, rest % nx, *extra[1:]))
        exits = tuple(np.concatenate(c) for c in zip(*found_exits, strict=True))
        s_body, s_z, s_y, s_x = (np.concatenate(c) for c in zip(*found_sources, strict=True))
        return (s_body, s_z, s_y, s_x), exits

    # --- 4: the bodies within this process ----------------------------------------------------

    def move_local(self, sources, exits, key: int) -> None:
        """Order, pair and move the candidates of bodies within this process's layers as
        the single-process pass does (:func:`grainfall.backends.levelling.moves`: their
        keys and hashes take frame layers, which are the whole grid's)."""
        s_body, s_z, s_y, s_x = sources
        e_body, e_z, e_y, e_x, e_open = exits
        if not (s_body.size and e_body.size):
            return
        ny, nx = self.rows
        bodies = np.unique(e_body)  # a dense label per body, in the order of the names
        e_label = np.searchsorted(bodies, e_body)
        s_label = np.minimum(np.searchsorted(bodies, s_body), bodies.size - 1)
        lowest = np.full(bodies.size, np.iinfo(np.int64).max)
        np.minimum.at(lowest, e_label, e_z)
        keep = (bodies[s_label] == s_body) & (s_z > lowest[s_label])
        s_flat = ((s_z * ny + s_y) * nx + s_x)[keep]
        e_flat = (e_z * ny + e_y) * nx + e_x
        _, move_src, move_exit = host.moves(s_flat, s_label[keep], e_flat, e_label, e_open, ny,
                                            nx, key, bodies.size)  # fmt: skip
        if not move_src.size:
            return
        z, rest = np.divmod(np.concatenate([move_src, move_exit]), ny * nx)
        z, y, x = z - self.frame.z0, rest // nx, rest % nx
        values = self.values_at(z, y, x)
        half = move_src.size  # each side takes the other's cell
        self.slab.write(self.physical(z), y, x, np.concatenate([values[half:], values[:half]]))

    # --- 5: places in each body's order, for the others ---------------------------------------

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

    # --- 5: pairs, and the cells they trade ---------------------------------------------------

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
            self.slab.write(self.physical(z - frame.z0), y, x, values.astype(self.dtype))


def _select(keep: np.ndarray, *columns: np.ndarray) -> tuple[np.ndarray, ...]:
    """The rows ``keep`` (a mask or indices) of each of ``columns``."""
    return tuple(c[keep] for c in columns)
