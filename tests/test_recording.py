"""Recording and resuming runs from Python (what ``grainfall run`` does)."""

import numpy as np
import pytest

from grainfall import Simulation, recording, scenes
from grainfall.errors import InputError
from grainfall.io.runs import open_run
from grainfall.sources import Source


def test_a_recorded_scene_resumes_to_the_run_it_would_have_been(tmp_path):
    whole = recording.record(scenes.builtin("hourglass", 16), tmp_path / "whole.zarr", 60, 20,
                             progress=False)  # fmt: skip
    part = recording.record(scenes.builtin("hourglass", 16), tmp_path / "part.zarr", 20, 20,
                            progress=False)  # fmt: skip
    assert (part.first_step, part.sim.t, part.interrupted) == (0, 20, False)
    resumed = recording.resume(part.path, steps=60, progress=False)
    assert (resumed.first_step, resumed.sim.t) == (20, 60)
    a, b = open_run(whole.path), open_run(resumed.path)
    assert a.steps == b.steps == [0, 20, 40, 60] and b.attrs["steps"] == 60
    for k in range(len(a)):
        assert np.array_equal(a.frame(k), b.frame(k))


@pytest.mark.parametrize("name", ["volcano", "sandcastle"])
def test_a_run_that_reacts_keeps_its_reactions_and_resumes_to_the_same_run(tmp_path, name):
    scene = scenes.builtin(name, 24)
    whole = recording.record(scene, tmp_path / "whole.zarr", 160, 80, progress=False)
    part = recording.record(scene, tmp_path / "part.zarr", 80, 80, progress=False)
    assert open_run(part.path).materials.reactions == scene.materials.reactions
    resumed = recording.resume(part.path, steps=160, progress=False)
    a, b = open_run(whole.path), open_run(resumed.path)
    assert np.array_equal(a.frame(-1), b.frame(-1))
    assert not np.array_equal(a.frame(0), a.frame(-1))


def test_a_run_with_heat_keeps_its_energies_and_resumes_to_the_same_run(tmp_path):
    scene = scenes.builtin("kettle", 24)
    whole = recording.record(scene, tmp_path / "whole.zarr", 240, 80, progress=False)
    part = recording.record(scene, tmp_path / "part.zarr", 160, 80, progress=False)
    assert open_run(part.path).materials == scene.materials
    resumed = recording.resume(part.path, steps=240, progress=False)
    a, b = open_run(whole.path), open_run(resumed.path)
    assert a.has_aux and np.array_equal(a.aux(-1), b.aux(-1))
    assert np.array_equal(a.frame(-1), b.frame(-1))
    assert not np.array_equal(a.aux(0), a.aux(-1)), "heat flowed"


def test_a_simulation_records_as_it_is_and_one_with_sources_is_refused(tmp_path):
    sim = Simulation(scenes.bowl(16), backend="cpu")
    sim.step(5)
    done = recording.record(sim, tmp_path / "sim.zarr", 15, 5, progress=False)
    run = open_run(done.path)
    assert done.sim is sim and run.steps == [5, 10, 15] and run.attrs["scene"] is None
    assert np.array_equal(run.frame(-1), sim.cells)
    region = (slice(12, 14), slice(6, 8), slice(6, 8))
    fed = Simulation(scenes.bowl(16), sources=[
        Source("emit", 4, region, np.ones((2, 2, 2), bool))
    ])  # fmt: skip
    with pytest.raises(InputError, match="record its Scene instead"):
        recording.record(fed, tmp_path / "fed.zarr", 10, 5, progress=False)
    with pytest.raises(InputError, match="takes a Scene or a Simulation, got str"):
        recording.record("pile", tmp_path / "x.zarr", 10, 5, progress=False)
    assert not (tmp_path / "x.zarr").exists()


@pytest.mark.parametrize("steps, every", [(0, 5), (10, 0), (2**62 + 1, 5), (10, 2.5)])
def test_a_schedule_out_of_range_is_refused_before_anything_is_written(tmp_path, steps, every):
    with pytest.raises(InputError, match=r"must be an integer in 1\.\.2\*\*62"):
        recording.record(scenes.builtin("pile", 16), tmp_path / "r.zarr", steps, every,
                         progress=False)  # fmt: skip
    assert not (tmp_path / "r.zarr").exists()


def test_stop_ends_a_recording_at_the_step_in_progress_and_saves_it(tmp_path):
    asked = []

    def stop() -> bool:
        asked.append(True)
        return len(asked) >= 3

    done = recording.record(scenes.builtin("pile", 16), tmp_path / "r.zarr", 10**6, 10**6,
                            progress=False, stop=stop)  # fmt: skip
    run = open_run(done.path)
    assert done.interrupted and 0 < done.sim.t < 10**6
    assert run.steps == [0, done.sim.t] and np.array_equal(run.frame(-1), done.sim.cells)
