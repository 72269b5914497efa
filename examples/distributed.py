"""A dam break shared by several processes::

    mpirun -n 4 python -m mpi4py examples/distributed.py

Every process runs this same script (``-m mpi4py`` ends every process when one fails, where
the others would wait for it forever). Each builds and steps only its own slab of layers, and
the result is the one a single process would give, bit for bit (run it with ``-n 1`` to see).
"""

import numpy as np

from grainfall import scenes
from grainfall.distributed import DistributedSimulation

scene = scenes.builtin("dam-break", 128)
with DistributedSimulation.from_scene(scene, backend="cpu", seed=1) as sim:
    for _ in range(4):
        sim.step(50)
        counts = sim.counts()  # collective: every process asks, every process gets the total
        mine = sim.local_cells()  # this process's layers part.lo .. part.hi - 1
        water = int(np.count_nonzero(mine == scene.materials.id("water")))
        if sim.comm.Get_rank() == 0:
            print(f"step {sim.t}: {counts['water']:,} water cells in all")
        print(f"  process {sim.comm.Get_rank()}: layers {sim.part.lo}..{sim.part.hi - 1}, "
              f"{water:,} of them here", flush=True)  # fmt: skip
