"""Runs across processes and machines with MPI: each process steps its own slab of the grid.

``mpirun -n 4 grainfall run SCENE`` (or ``srun grainfall run SCENE``) runs a scene on 4
processes; :class:`DistributedSimulation` is the same from Python. Launched without an MPI
launcher, nothing here is used and ``mpi4py`` is never imported.
"""

from __future__ import annotations

import os

from .parts import HALO, UNIT, Part, plan
from .simulation import DistributedSimulation

__all__ = ["HALO", "UNIT", "DistributedSimulation", "Part", "launched", "plan", "world"]

#: Variables an MPI launcher sets in each process it starts (Open MPI, MPICH/Hydra and Intel
#: MPI, PMIx, Slurm's srun).
_LAUNCHER_SIZES = ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS")


def launched() -> bool:
    """Whether this process was started by an MPI launcher with more than one process
    (read from the environment: ``mpi4py`` is not imported to find out)."""
    for name in _LAUNCHER_SIZES:
        value = os.environ.get(name, "")
        if value.isdigit() and int(value) > 1:
            return True
    steps = os.environ.get("SLURM_STEP_NUM_TASKS", "")
    return "SLURM_STEP_ID" in os.environ and steps.isdigit() and int(steps) > 1


def world():
    """``MPI.COMM_WORLD`` (imports ``mpi4py``; a clear error where it is missing)."""
    try:
        from mpi4py import MPI
    except ImportError as exc:
        from ..errors import InputError

        raise InputError(
            f"this process was started by an MPI launcher, but mpi4py is missing ({exc}): "
            "pip install mpi4py (it builds against the system's MPI, e.g. apt-get install "
            "libopenmpi-dev)"
        ) from None
    return MPI.COMM_WORLD
