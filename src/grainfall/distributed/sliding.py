"""The sliding pass of :func:`grainfall.backends.sliding.slide` on a grid cut into slabs.

A grain's move reads the cell over it, the layer under it, and the runs of open cells down
from its own layer in the columns around it: runs that may reach down through many slabs.
Per material with an angle of repose (in id order, each on the grid the one before left it):

1. neighbours swap the layers at their shared face, so that every process holds the layers
   just under and over its own as they are now (after the levelling pass);
2. each process counts, per column, the open cells from its second-highest layer down
   through its own layers and the one under them, then the runs are passed up from the
   floor, process by process, a ``(ny, nx)`` layer each: every process learns the run under
   its layers, hence all its runs;
3. each process finds the moves of its own grains, a stretch of layers at a time on the grid
   as it found it (:func:`grainfall.backends.sliding.moves`, hashing global layers). A target
   lies one layer under its grain and every grain contending for it lies in the grain's
   layer, so each process settles its own contests; it writes its moves, and sends those
   that land in the layer under its own to the process below, which writes them there.
"""

from __future__ import annotations

import numpy as np

from ..backends import sliding
from ..core import slide_key, stretches
from ..rules import Rules, Sliding
from .levelling import Slab
from .parts import Part


def slide(slab: Slab, part: Part, nz: int, rules: Rules, present: np.ndarray, t: int,
          seed: int, comm) -> None:  # fmt: skip
    """The sliding pass after step ``t`` over this process's owned layers (after the
    levelling pass); ``present``: as :func:`grainfall.distributed.levelling.present` gives.
    Collective over ``comm``."""
    key = slide_key(t, seed)
    for material in rules.sliding:
        if present[material.material]:
            _slide_material(slab, part, nz, material, key, comm)


def _slide_material(slab: Slab, part: Part, nz: int, material: Sliding, key: int,
                    comm) -> None:  # fmt: skip
    from mpi4py import MPI

    has_under, has_over = part.lo > 0, part.hi < nz
    below = part.rank - 1 if has_under else MPI.PROC_NULL
    above = part.rank + 1 if has_over else MPI.PROC_NULL
    top, bottom = slab.read(slab.layers - 1, slab.layers), slab.read(0, 1)
    under, over = np.zeros_like(bottom), np.zeros_like(top)
    comm.Sendrecv(top, dest=above, recvbuf=under, source=below)
    comm.Sendrecv(bottom, dest=below, recvbuf=over, source=above)
    layer_size = bottom[0].size

    def layers(a: int, b: int) -> np.ndarray:
        """Layers ``a .. b - 1`` counted from the first owned one, where ``-1`` and
        ``slab.layers`` are the neighbours' layers just received."""
        held = [under] if a < 0 else []
        held.append(slab.read(max(a, 0), min(b, slab.layers)))
        if b > slab.layers:
            held.append(over)
        return np.concatenate(held)

    lowest = -1 if has_under else 0  # the lowest layer this process reads
    base = np.zeros(bottom.shape[1:], dtype=np.uint8)  # the run under that layer
    if has_over:  # the run down from the second-highest owned layer, through these layers
        run = np.zeros(base.shape, dtype=np.int64)
        through = np.ones(base.shape, dtype=bool)
        for a, b in reversed(list(stretches(lowest, slab.layers - 1, layer_size))):
            sliding.open_run_down(layers(a, b), material.enters, sliding.RUN_CAP, run, through)
    comm.Recv(base, source=below)
    if has_over:
        reaching = np.where(through, np.minimum(run + base, sliding.RUN_CAP), run)
        comm.Send(reaching.astype(np.uint8), dest=above)

    found = []  # (z, y, x, value) of the cells the moves change, owned-layer numbering
    for a, b in stretches(0, slab.layers, layer_size):
        start = a - 1 if a > lowest else a
        cells = layers(start, b + 1 if b < slab.layers or has_over else b)
        run = sliding.open_runs(cells, material, base)
        grains, targets, hashes = sliding.moves(
            cells, run, material, key, first=a - start, z_origin=part.lo + start
        )
        # the run under the next stretch's first layer (b - 1): zeros under the floor
        base = run[b - 2 - start] if b - 2 >= start else np.zeros_like(base)
        changed = sliding.swap_winners(cells, grains, targets, hashes)
        z, y, x = changed.T
        found.append(np.stack([z + start, y, x, cells[z, y, x]], axis=1))
    changes = np.concatenate(found)
    down = changes[:, 0] < 0
    from_above = comm.sendrecv(changes[down], dest=below, source=above)
    if from_above is not None:  # they landed in this process's highest layer
        from_above[:, 0] = slab.layers - 1
        changes = np.concatenate([changes[~down], from_above])
    else:
        changes = changes[~down]
    if changes.size:
        z, y, x, values = changes.T
        slab.write(z, y, x, values.astype(np.uint8))
