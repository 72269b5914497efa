"""Stepping a backend beside the reference, sparse and dense, checking each stretch."""

import numpy as np

from grainfall import Simulation


def step_beside_the_reference(cells, table, backend: str, seed: int, aux: bool) -> Simulation:
    """Step ``cells`` of ``table`` 72 steps on ``backend`` (sparse and dense) and on the
    reference, asserting every 12 steps that the cells (and with ``aux`` the aux bytes) are
    the reference's; returns the reference's simulation."""
    sparse = (True, False)
    sims = [Simulation(cells, table, backend="reference", seed=seed)]
    sims += [Simulation(cells, table, backend=backend, seed=seed, sparse=s) for s in sparse]
    for _ in range(6):
        for sim in sims:
            sim.step(12)
        for sim, s in zip(sims[1:], sparse, strict=True):
            assert np.array_equal(sim.cells, sims[0].cells), (sim.t, s)
            if aux:
                assert np.array_equal(sim.aux, sims[0].aux), (sim.t, s)
    return sims[0]
