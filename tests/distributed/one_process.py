"""Run by the tests under ``mpirun``: a distributed run against one process's, cell for cell.

``mpirun -n R python one_process.py SCENE SIZE STEPS BACKEND SEED [STRETCH] [--momentum]``
exits 1 (rank 0 says where) when the grid, its aux bytes (``--momentum``: the scene's table with
momentum), the counts or the emitters' totals differ from a single process's run of the same
scene on the cpu backend (itself equal to the reference: the backend suite), half-way or at
the end.
``STRETCH`` lowers the cells that scenes and the levelling pass handle at once
(``grainfall.core.STRETCH_CELLS``), so that small grids go through many stretches too, and
has the levelling pass keep no stretch's labels but the last one's between its two walks
over them (it labels the others again, as it does on large parts).
"""

import dataclasses
import sys

import numpy as np
from mpi4py import MPI

from grainfall import core, scenes
from grainfall.distributed import DistributedSimulation, levelling
from grainfall.materials import Kind, Material, default
from grainfall.scenes import Box, Flow, Scene


def flows(n: int) -> Scene:
    """Water poured and sand drained through columns that reach across every slab."""
    nx, ny, nz = n, n // 2 + 3, n
    return Scene(
        (nx, ny, nz),
        shapes=[
            Box("sand", lo=(0, 0, 0), hi=(nx / 2, ny, nz / 2)),
            Box("gas", lo=(nx / 2, 0, 0), hi=(nx, ny / 2, nz / 3)),
        ],
        emitters=[Flow(Box("water", lo=(nx - 3, 0, 2), hi=(nx, 3, nz - 2)), "water", every=3)],
        drains=[Flow(Box("sand", lo=(0, ny - 2, 0), hi=(2, ny, nz)), "sand", every=5)],
        name="flows",
    )


def heaps(n: int) -> Scene:
    """Two columns of grains with angles of repose (30 and 60 degrees) as tall as the grid
    collapse over a pool of water into heaps whose slopes reach across every slab, while a
    spout pours more of the first."""
    materials = (
        default()
        .with_material(Material("dry", Kind.GRANULAR, 1500.0, (230, 210, 150, 255), repose=30))
        .with_material(Material("clay", Kind.GRANULAR, 1800.0, (170, 95, 60, 255), repose=60))
    )
    nx, ny, nz = n, n // 2 + 4, n
    spout = Box("dry", lo=(nx / 2, ny / 2, nz - 2), hi=(nx / 2 + 2, ny / 2 + 2, nz))
    return Scene(
        (nx, ny, nz),
        materials,
        shapes=[
            Box("water", lo=(0, 0, 0), hi=(nx, ny, 3)),
            Box("dry", lo=(nx / 4 - 3, ny / 2 - 3, 0), hi=(nx / 4 + 3, ny / 2 + 3, nz - 2)),
            Box("clay", lo=(3 * nx / 4 - 2, ny / 2 - 2, 0), hi=(3 * nx / 4 + 2, ny / 2 + 2, nz)),
        ],
        emitters=[Flow(spout, "dry", every=2)],
        name="heaps",
    )


def main() -> int:
    args = [a for a in sys.argv[1:] if a != "--momentum"]
    name, size, steps, backend, seed = args[:5]
    size, steps, seed = int(size), int(steps), int(seed)
    if len(args) > 5:
        core.STRETCH_CELLS = int(args[5])
        levelling._KEEP_BYTES = 0
    made = {"flows": flows, "heaps": heaps}
    scene = made[name](size) if name in made else scenes.builtin(name, size)
    if "--momentum" in sys.argv:
        scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    comm = MPI.COMM_WORLD
    sim = DistributedSimulation.from_scene(scene, backend=backend, seed=seed, comm=comm)
    one = scene.simulation(backend="cpu", seed=seed) if comm.Get_rank() == 0 else None
    set_bytes = 0  # aux bytes set at the checks (with --momentum): cells in mid-fall compared
    for n in (steps // 2, steps - steps // 2):  # checked half-way too: a fall may end before
        sim.step(n)
        cells, aux, tally, totals = sim.cells, sim.aux, sim.counts(), sim.source_totals
        if one is None:
            continue
        one.step(n)
        where = np.argwhere(cells != one.cells)
        if aux is not None and not where.size:
            where = np.argwhere(aux != one.aux)
        if where.size or tally != one.counts() or totals != one.source_totals:
            print(f"{name} on {comm.Get_size()} processes differs from one process at step "
                  f"{sim.t}: {len(where)} cells, first at (z, y, x) {where[:3].tolist()}; "
                  f"counts {tally} against {one.counts()}; totals {totals} against "
                  f"{one.source_totals}")  # fmt: skip
            return 1
        set_bytes += 0 if aux is None else int(np.count_nonzero(aux))
    if one is not None:
        falling = f", {set_bytes} aux bytes set" if "--momentum" in sys.argv else ""
        print(f"{name}: equal after {steps} steps on {comm.Get_size()} processes{falling}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
