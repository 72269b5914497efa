"""A simulation cut into slabs, one per MPI process, equal bit for bit to one process's run."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence

import numpy as np

from .. import backends, rules
from ..backends.base import check_region
from ..core import (
    LEVEL_EVERY,
    MATERIAL_MASK,
    check_grid,
    levels_after,
    stretch_end,
    stretches,
)
from ..materials import MaterialTable, default
from ..simulation import check_aux, check_count, check_seed, counts
from ..sources import Source
from . import levelling, sliding
from .parts import HALO, UNIT, Part, plan

#: ``build(lo, hi)``: grid layers ``lo .. hi - 1``, ``uint8``, ``(hi - lo, ny, nx)``.
LayerBuilder = Callable[[int, int], np.ndarray]
#: ``sources(lo, hi)``: the emitters and drains within grid layers ``lo .. hi - 1``, their
#: regions relative to layer ``lo`` (:meth:`grainfall.scenes.Scene.sources` with ``layers``).
SourceBuilder = Callable[[int, int], Sequence[Source]]


class DistributedSimulation:
    """A :class:`~grainfall.Simulation` whose grid is shared among the processes of an MPI
    communicator: each holds its slab of layers (:mod:`grainfall.distributed.parts`) and steps
    it with its own backend; the run is the one a single process would make, bit for bit.

    Every process constructs it with the same arguments and calls the same methods in the
    same order (the methods that read or write the grid are collective). No process ever
    holds the whole grid, except through :attr:`cells`, which gathers it (for small grids).

    Args:
        shape: the whole grid's ``(nz, ny, nx)``.
        build: ``build(lo, hi)`` gives grid layers ``lo .. hi - 1``; each process calls it
            once, for the layers it holds.
        materials, backend, seed, t, sparse: as for :class:`~grainfall.Simulation`.
        sources: ``sources(lo, hi)`` gives the emitters and drains of those layers.
        comm: an ``mpi4py`` communicator (``MPI.COMM_WORLD`` if None).
        unit: slabs are whole multiples of this many layers (the zarr chunk depth of a run).
        aux: with a table with aux bytes (momentum or heat), ``aux(lo, hi)`` gives those
            layers' aux bytes (``uint8``, as ``build`` gives the cells; None: every cell at
            rest, at its material's temperature).

    Under ``mpirun -n 4 python -m mpi4py script.py`` (which ends every process when one
    fails), with ``script.py``::

        from grainfall import scenes
        from grainfall.distributed import DistributedSimulation

        sim = DistributedSimulation.from_scene(scenes.builtin("bowl", 64), backend="cpu")
        sim.step(100)
    """

    def __init__(
        self,
        shape: tuple[int, int, int],
        build: LayerBuilder,
        materials: MaterialTable | None = None,
        backend: str = "auto",
        seed: int = 0,
        t: int = 0,
        sources: SourceBuilder | None = None,
        sparse: bool = True,
        comm=None,
        unit: int = UNIT,
        aux: LayerBuilder | None = None,
    ) -> None:
        if comm is None:
            from mpi4py import MPI

            comm = MPI.COMM_WORLD
        self.comm = comm
        self.materials = default() if materials is None else materials
        check_seed(seed)
        check_count("t", t)
        self.seed, self.t = int(seed), int(t)
        self.shape: tuple[int, int, int] = tuple(int(n) for n in shape)
        self.parts: list[Part] = plan(self.shape[0], comm.Get_size(), unit)
        self.part: Part = self.parts[comm.Get_rank()]
        self.rules = rules.compile(self.materials)
        first, end = self.part.held
        cells = check_grid(build(first, end), len(self.materials), what="the built layers")
        if cells.shape != (end - first, *self.shape[1:]):
            raise ValueError(
                f"build({first}, {end}) gave shape {cells.shape}, expected "
                f"{(end - first, *self.shape[1:])}"
            )
        backend_class = backends.resolve(backend)
        _pick_device(backend_class.name, comm)
        self.backend_name = backend_class.name
        self._backend = backend_class(cells, self.rules, sparse=bool(sparse), z_origin=first)
        if aux is not None:
            held_aux = aux(first, end)
            check_aux(held_aux, cells.shape, self.materials.has_aux, cells, self.rules)
            self._backend.set_aux(held_aux)
        elif self.rules.heat is not None:  # every cell at its material's temperature
            self._backend.set_aux(self.rules.fresh_aux[cells & 7])
        del cells
        self.sources = tuple(
            _held(s, self.part.below)
            for s in (sources(self.part.lo, self.part.hi) if sources else ())
        )
        for source in self.sources:
            if not 0 <= source.material < len(self.materials):
                raise ValueError(f"source material id {source.material} is not in the table")
        # every process stops at every source's steps, so that all exchange at the same steps
        self._every = tuple(sorted(set().union(*comm.allgather({s.every for s in self.sources}))))
        self._totals = np.zeros(len(self.materials), dtype=np.int64)
        self._fluid = self._any(self._backend.holds_pass_materials)
        #: Bytes this process sent to its neighbours in halo exchanges so far.
        self.halo_bytes = 0
        #: Seconds this process spent in halo exchanges (waiting for its neighbours
        #: included) and in levelling passes so far.
        self.halo_seconds = 0.0
        self.level_seconds = 0.0

    @classmethod
    def from_scene(cls, scene, **kwargs) -> DistributedSimulation:
        """A distributed simulation of a :class:`~grainfall.scenes.Scene` with its emitters
        and drains; each process draws only its own layers of the scene."""
        return cls(
            scene.grid_shape,
            lambda lo, hi: scene.cells((lo, hi)),
            scene.materials,
            sources=lambda lo, hi: scene.sources((lo, hi)),
            **kwargs,
        )

    # --- stepping --------------------------------------------------------------------------

    def step(self, n: int = 1) -> None:
        """Advance ``n`` steps (collective)."""
        check_count("n", n)
        check_count("the step after it", self.t + int(n))
        end = self.t + int(n)
        while self.t < end:
            # a stretch of steps between two exchanges: at most HALO - 1 (the layer beside
            # the owned ones stays exact for the levelling pass), ending at a pass or a source
            periods = [LEVEL_EVERY, *self._every] if self._fluid else self._every
            stretch = stretch_end(self.t, min(end, self.t + HALO - 1), periods) - self.t
            self._backend.run_blocks(self.t, stretch, self.seed)
            self._backend.wait()
            self.t += stretch
            if self._fluid and levels_after(self.t - 1):
                start = time.perf_counter()
                self._level(self.t - 1)
                self.level_seconds += time.perf_counter() - start
            for source in self.sources:
                if self.t % source.every == 0:
                    self._apply(source)
            if any(self.t % every == 0 for every in self._every):  # an emitter may add fluid
                self._fluid = self._any(self._backend.holds_pass_materials)
            start = time.perf_counter()
            self._exchange()
            self.halo_seconds += time.perf_counter() - start

    def _level(self, t: int) -> None:
        own = self.part.owned
        everything = (slice(None), slice(None))

        def read(lo: int, hi: int) -> np.ndarray:
            return self._backend.get_state((slice(own.start + lo, own.start + hi), *everything))

        def write(z: np.ndarray, y: np.ndarray, x: np.ndarray, values: np.ndarray) -> None:
            # a stretch of layers at a time, the box of the cells that moved in it
            for a, b in stretches(int(z.min()), int(z.max()) + 1, self.shape[1] * self.shape[2]):
                here = np.flatnonzero((z >= a) & (z < b))
                if not here.size:
                    continue
                zs, ys, xs = z[here], y[here], x[here]
                box = tuple(slice(int(c.min()), int(c.max()) + 1) for c in (zs, ys, xs))
                region = (slice(own.start + box[0].start, own.start + box[0].stop), *box[1:])
                block = self._backend.get_state(region)
                block[zs - box[0].start, ys - box[1].start, xs - box[2].start] = values[here]
                self._backend.set_state(region, block)

        slab = levelling.OwnedLayers(own.stop - own.start, read, write)
        present = levelling.present(slab, self.comm)
        levelling.level(slab, self.part, self.parts, self.shape[0], self.rules, present, t,
                        self.seed, self.comm)  # fmt: skip
        sliding.slide(slab, self.part, self.shape[0], self.rules, present, t, self.seed,
                      self.comm)  # fmt: skip

    def _apply(self, source: Source) -> None:
        changed = self._backend.edit_region(source.region, source.apply, source.energy)
        if changed:
            self._totals[source.material] += changed if source.action == "emit" else -changed

    def _exchange(self) -> None:
        """Refresh the halo layers (cells and aux bytes) from the neighbours' owned layers."""
        from mpi4py import MPI

        part, rank = self.part, self.comm.Get_rank()
        size = self.comm.Get_size()
        _, ny, nx = self.shape
        below = self.parts[rank - 1] if rank > 0 else None
        above = self.parts[rank + 1] if rank + 1 < size else None
        own = part.owned
        # up: my top layers become the halo below of the process above; down: the reverse
        top = self._backend.get_state(
            (slice(own.stop - (above.below if above else 0), own.stop), slice(None), slice(None))
        )
        bottom = self._backend.get_state(
            (slice(own.start, own.start + (below.above if below else 0)), slice(None), slice(None))
        )
        halo_below = np.empty((part.below, ny, nx), dtype=top.dtype)
        halo_above = np.empty((part.above, ny, nx), dtype=top.dtype)
        null = MPI.PROC_NULL
        self.comm.Sendrecv(
            top, dest=rank + 1 if above else null, recvbuf=halo_below,
            source=rank - 1 if below else null,
        )  # fmt: skip
        self.comm.Sendrecv(
            bottom, dest=rank - 1 if below else null, recvbuf=halo_above,
            source=rank + 1 if above else null,
        )  # fmt: skip
        self.halo_bytes += top.nbytes + bottom.nbytes
        self._write_changed((slice(0, own.start), slice(None), slice(None)), halo_below)
        self._write_changed(
            (slice(own.stop, own.stop + part.above), slice(None), slice(None)), halo_above
        )

    def _write_changed(self, region, values: np.ndarray) -> None:
        """Write ``values`` (cells with their aux bytes, as the backend's ``get_state`` gives
        them) over ``region`` (layers held), a stretch of layers at a time and only the box
        where they differ from what is there: writing wakes settled bricks."""
        z0 = region[0].start
        for a, b in stretches(0, len(values), values[0].size if len(values) else 1):
            here = (slice(z0 + a, z0 + b), *region[1:])
            differ = values[a:b] != self._backend.get_state(here)
            if not differ.any():
                continue
            box = tuple(
                slice(int(np.argmax(f)), f.size - int(np.argmax(f[::-1])))
                for f in (differ.any(axis=(1, 2)), differ.any(axis=(0, 2)), differ.any(axis=(0, 1)))
            )
            held = (slice(z0 + a + box[0].start, z0 + a + box[0].stop), box[1], box[2])
            self._backend.set_state(held, np.ascontiguousarray(values[a:b][box]))

    # --- the grid --------------------------------------------------------------------------

    @property
    def _owned_region(self) -> tuple[slice, slice, slice]:
        return (self.part.owned, slice(None), slice(None))

    def local_cells(self) -> np.ndarray:
        """A copy of this process's owned layers ``lo .. hi - 1``: ``uint8``,
        ``(hi - lo, ny, nx)``."""
        return self._backend.get_region(self._owned_region)

    @property
    def cells(self) -> np.ndarray:
        """The whole grid, gathered on every process (collective; for small grids)."""
        return np.concatenate(self.comm.allgather(self.local_cells()))

    def local_aux(self) -> np.ndarray | None:
        """A copy of the aux bytes of this process's owned layers (``uint8``, as
        :meth:`local_cells`), or None for a table without them."""
        if not self.materials.has_aux:
            return None
        return self._backend.get_aux()[self._owned_region]  # the bytes alone, not the cells

    @property
    def aux(self) -> np.ndarray | None:
        """The whole grid's aux bytes (:attr:`grainfall.Simulation.aux`), gathered on every
        process (collective), or None for a table without them."""
        mine = self.local_aux()
        return None if mine is None else np.concatenate(self.comm.allgather(mine))

    def get_region(self, region: tuple[slice, slice, slice]) -> np.ndarray:
        """A copy of the cells over ``(z, y, x)`` slices, gathered on every process
        (collective)."""
        check_region(region)
        zs = range(self.shape[0])[region[0]]
        lo, hi = max(zs.start, self.part.lo), min(zs.stop, self.part.hi)
        sides = (len(range(n)[r]) for n, r in zip(self.shape[1:], region[1:], strict=True))
        mine = np.empty((0, *sides), dtype=np.uint8)
        if lo < hi:
            local = slice(lo - self.part.first, hi - self.part.first)
            mine = self._backend.get_region((local, *region[1:]))
        return np.concatenate(self.comm.allgather(mine))

    def set_region(self, region: tuple[slice, slice, slice], values: np.ndarray) -> None:
        """Write ``values`` over ``(z, y, x)`` slices (collective: every process passes the
        same values; each writes the layers it holds, halo included)."""
        check_region(region)
        values = np.asarray(values)
        if values.dtype != np.uint8:
            raise TypeError(f"region values must have dtype uint8, got {values.dtype}")
        if values.size and int((values & MATERIAL_MASK).max()) >= len(self.materials):
            raise ValueError("region values hold a material id beyond the table")
        zs = range(self.shape[0])[region[0]]
        first, end = self.part.held
        lo, hi = max(zs.start, first), min(zs.stop, end)
        if lo < hi:
            local = (slice(lo - first, hi - first), *region[1:])
            self._backend.set_region(local, values[lo - zs.start : hi - zs.start])
        self._fluid = self._any(self._backend.holds_pass_materials)

    def counts(self) -> dict[str, int]:
        """Cells of each material of the whole grid, by name (collective)."""
        local = counts(self.local_cells(), self.materials)
        names = list(local)
        tally = self.comm.allreduce(np.array([local[k] for k in names], dtype=np.int64))
        return {k: int(v) for k, v in zip(names, tally, strict=True)}

    @property
    def source_totals(self) -> dict[str, int]:
        """Net cells each material gained from emitters or lost to drains (collective)."""
        tally = self.comm.allreduce(self._totals)
        return {m.name: int(tally[i]) for i, m in enumerate(self.materials)}

    @source_totals.setter
    def source_totals(self, totals: dict[str, int]) -> None:
        """Start from ``totals`` (those of a run resumed; held by rank 0 alone)."""
        self._totals[:] = 0
        if self.comm.Get_rank() == 0:
            for i, m in enumerate(self.materials):
                self._totals[i] = int(totals.get(m.name, 0))

    @property
    def awake_fraction(self) -> float:
        """The share of the grid the next step reads, over all processes (collective)."""
        first, end = self.part.held
        held = (end - first) * self.shape[1] * self.shape[2]
        awake, total = self.comm.allreduce(
            np.array([self._backend.awake_fraction * held, held], dtype=np.float64)
        )
        return float(awake / total)

    def _any(self, flag: bool) -> bool:
        from mpi4py import MPI

        return bool(self.comm.allreduce(bool(flag), op=MPI.LOR))

    def close(self) -> None:
        """Release what this process's backend holds on its device."""
        self._backend.close()

    def __enter__(self) -> DistributedSimulation:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        nz, ny, nx = self.shape
        return (
            f"DistributedSimulation({nz}x{ny}x{nx} on {len(self.parts)} processes, "
            f"layers {self.part.lo}..{self.part.hi - 1} here, t={self.t}, seed={self.seed}, "
            f"backend={self.backend_name!r})"
        )


def _held(source: Source, below: int) -> Source:
    """``source`` (its region relative to the first owned layer) in held layers."""
    z = source.region[0]
    region = (slice(z.start + below, z.stop + below), *source.region[1:])
    return Source(source.action, source.material, region, source.mask, source.every)


def _pick_device(backend: str, comm) -> None:
    """Give each process on a machine its own GPU: the local rank's, round robin."""
    if backend not in ("cuda", "wgpu"):
        return
    from mpi4py import MPI

    local = comm.Split_type(MPI.COMM_TYPE_SHARED).Get_rank()
    if backend == "wgpu":
        from ..backends import webgpu

        webgpu.use_gpu(local)
        return
    from numba import cuda

    cuda.select_device(local % len(cuda.gpus))
