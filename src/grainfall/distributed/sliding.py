"""The sliding pass of :func:`grainfall.backends.sliding.slide` on a grid cut into slabs.

A grain's move reads the layer under it and the runs of open cells down from its own layer
in the columns around it: runs that may reach down through many slabs.
Per material with an angle of repose (in id order, each on the grid the one before left it):

1. each process sends its highest layer up, so that every process holds the layer just
   under its own as it is now (after the levelling pass);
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
from ..core import cells_of, slide_key, stretches
from ..rules import Rules, Sliding
from .levelling import OwnedLayers
from .parts import Part


def slide(slab: OwnedLayers, part: Part, nz: int, rules: Rules, present: np.ndarray, t: int,
          seed: int, comm) -> None:  # fmt: skip
    """The sliding pass after step ``t`` over this process's owned layers (after the
    levelling pass); ``present``: as :func:`grainfall.distributed.levelling.present` gives.
    Collective over ``comm``."""
    key = slide_key(t, seed)
    for material in rules.sliding:
        if present[material.material]:
            _slide_material(slab, part, nz, material, key, comm)


def _slide_material(slab: OwnedLayers, part: Part, nz: int, material: Sliding, key: int,
                    comm) -> None:  # fmt: skip
    from mpi4py import MPI

    has_under, has_over = part.lo > 0, part.hi < nz
    below = part.rank - 1 if has_under else MPI.PROC_NULL
    above = part.rank + 1 if has_over else MPI.PROC_NULL
    top = slab.read(slab.layers - 1, slab.layers)
    under = np.zeros_like(top)
    comm.Sendrecv(top, dest=above, recvbuf=under, source=below)
    layer_size = top[0].size

    def layers(a: int, b: int) -> np.ndarray:
        """Layers ``a .. b - 1`` counted from the first owned one, where ``-1`` is the layer
        just received from below."""
        return np.concatenate([under, slab.read(0, b)]) if a < 0 else slab.read(a, b)

    lowest = -1 if has_under else 0  # the lowest layer this process reads
    base = np.zeros(top.shape[1:], dtype=np.uint8)  # the run under that layer
    if has_over:  # the run down from the second-highest owned layer, through these layers
        stack = reversed(list(stretches(lowest, slab.layers - 1, layer_size)))
        run, through = _runs_down((layers(a, b) for a, b in stack), top.shape[1:], material)
    comm.Recv(base, source=below)
    if has_over:
        comm.Send(_reaching(run, through, base), dest=above)

    ny, nx = top.shape[1:]
    layer = ny * nx
    found = []  # per stretch: grains, targets (flat, owned-layer numbering), hashes, values
    for a, b in stretches(0, slab.layers, layer_size):
        start = a - 1 if a > lowest else a
        cells = layers(start, b)  # with aux bytes, where the table has them: moves carry them
        grains, targets, hashes = sliding.moves(
            cells_of(cells), base, material, key, first=a - start, z_origin=part.lo + start
        )
        # the run under the next stretch's first layer (b - 1)
        run, through = _runs_down([cells[: b - 1 - start]], base.shape, material)
        base = _reaching(run, through, base)
        flat = cells.reshape(-1)
        found.append((grains + start * layer, targets + start * layer, hashes, flat[grains],
                      flat[targets]))  # fmt: skip
    grains, targets, hashes, grain_values, target_values = (
        np.concatenate(f) for f in zip(*found, strict=True)
    )
    # a target rests on the layer under it: the grains there that would move, from below too
    top_movers = grains[grains >= (slab.layers - 2) * layer] - slab.layers * layer
    leaving = comm.sendrecv(top_movers, dest=above, source=below)
    moving = sliding.winners(grains, targets, hashes, layer, leaving, fast=True)
    z, rest = np.divmod(np.concatenate([grains[moving], targets[moving]]), layer)
    values = np.concatenate([target_values[moving], grain_values[moving]])
    changes = np.stack([z, rest // nx, rest % nx, values.astype(np.int64)], axis=1)
    down = changes[:, 0] < 0
    from_above = comm.sendrecv(changes[down], dest=below, source=above)
    if from_above is not None:  # they landed in this process's highest layer
        from_above[:, 0] = slab.layers - 1
        changes = np.concatenate([changes[~down], from_above])
    else:
        changes = changes[~down]
    if changes.size:
        z, y, x, values = changes.T
        slab.write(z, y, x, values.astype(top.dtype))


def _runs_down(stack, columns: tuple[int, int], material: Sliding):
    """Per column, the open cells from the top of ``stack`` (arrays of layers, the highest
    first) down, and whether all of them are: ``(run, through)``, ``columns`` (ny, nx)."""
    run = np.zeros(columns, dtype=np.int64)
    through = np.ones(columns, dtype=bool)
    for cells in stack:
        sliding.open_run_down(cells_of(cells), material.enters, sliding.RUN_CAP, run, through)
    return run, through


def _reaching(run: np.ndarray, through: np.ndarray, base: np.ndarray) -> np.ndarray:
    """The runs that reach through every layer continue with ``base``: ``uint8``."""
    return np.where(through, np.minimum(run + base, sliding.RUN_CAP), run).astype(np.uint8)
