import numpy as np
import pytest

from grainfall import Simulation, scenes
from grainfall.scenes import Box, Flow, Scene
from grainfall.sources import Source


def feeder_scene(every=1):
    return Scene(
        (10, 10, 16),
        shapes=[Box("water", lo=(0, 0, 0), hi=(10, 10, 2))],
        emitters=[Flow(Box("sand", lo=(4, 4, 14), hi=(6, 6, 16)), "sand", every=every)],
        drains=[Flow(Box("sand", lo=(0, 0, 0), hi=(10, 10, 1)), "sand")],
    )


def test_emitters_and_drains_change_counts_by_exactly_what_they_report(backend):
    sim = feeder_scene().simulation(backend=backend, seed=2)
    before = sim.counts()
    for _ in range(12):
        sim.step(10)
        now = sim.counts()
        assert now["sand"] - before["sand"] == sim.source_totals["sand"]
        assert now["void"] - before["void"] == -sim.source_totals["sand"]
        assert now["water"] == before["water"]
    added = sim.source_totals["sand"]
    assert added > 0  # the spout filled faster than sand reached the drain at first


def test_emitters_act_after_every_nth_step_only():
    sim = feeder_scene(every=5).simulation(backend="reference")
    sim.sources = sim.sources[:1]  # the emitter alone
    emitted = []
    for _ in range(10):
        sim.step()
        emitted.append(sim.source_totals["sand"])
    # the 2x2x2 spout fills at step 5, and at step 10 refills what has fallen out of it
    assert emitted[:4] == [0] * 4 and emitted[4:9] == [8] * 5 and emitted[9] > 8


def test_stepping_with_sources_in_one_call_equals_step_by_step(backend):
    one = feeder_scene(every=3).simulation(backend=backend, seed=1)
    one.step(40)
    many = feeder_scene(every=3).simulation(backend=backend, seed=1)
    for _ in range(40):
        many.step()
    assert np.array_equal(one.cells, many.cells) and one.source_totals == many.source_totals


def test_source_validation():
    region = (slice(0, 2),) * 3
    with pytest.raises(ValueError, match="'emit' or 'drain'"):
        Source("pour", 4, region, np.ones((2, 2, 2), bool))
    with pytest.raises(ValueError, match=r"every' must be an integer in 1..2\*\*62"):
        Source("emit", 4, region, np.ones((2, 2, 2), bool), every=0)
    with pytest.raises(ValueError, match="material id 9"):
        Simulation(scenes.bowl(8), sources=[Source("emit", 9, region, np.ones((2, 2, 2), bool))])
