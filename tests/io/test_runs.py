import numpy as np
import pytest
import zarr

from grainfall import Simulation, scenes
from grainfall.io.runs import RunError, RunWriter, open_run


def write_run(path, frames=4, every=3):
    sim = Simulation(scenes.bowl(12), seed=1)
    attrs = {"seed": 1, "every": every, "steps": frames * every}
    with RunWriter.create(path, sim.shape, attrs) as writer:
        writer.append(0, sim.cells, sim.source_totals)
        expected = [sim.cells]
        for _ in range(frames - 1):
            sim.step(every)
            writer.append(sim.t, sim.cells, sim.source_totals)
            expected.append(sim.cells)
    return expected


def test_frames_and_attributes_read_back_with_plain_zarr(tmp_path):
    expected = write_run(tmp_path / "r.zarr")
    group = zarr.open_group(str(tmp_path / "r.zarr"), mode="r")
    frames = group["frames"]
    assert frames.shape == (4, 12, 12, 12) and frames.dtype == np.uint8
    assert frames.chunks == (1, 12, 12, 12)
    assert frames.attrs["steps"] == [0, 3, 6, 9]
    assert group.attrs["grainfall"]["seed"] == 1
    assert group.attrs["grainfall"]["grid"] == [12, 12, 12]
    codecs = [c["name"] for c in frames.metadata.to_dict()["codecs"]]
    assert "zstd" in codecs
    for k, cells in enumerate(expected):
        assert np.array_equal(frames[k], cells)


def test_every_frame_stores_only_the_totals_that_are_not_zero(tmp_path):
    sim = scenes.builtin("pile", 16).simulation(backend="cpu")
    attrs = {"seed": 0, "every": 4, "steps": 4}
    with RunWriter.create(tmp_path / "p.zarr", sim.shape, attrs,
                          first=(sim.t, sim.cells, sim.source_totals)) as writer:  # fmt: skip
        sim.step(4)
        writer.append(sim.t, sim.cells, sim.source_totals)
    run = open_run(tmp_path / "p.zarr")
    assert run.source_totals == [{}, {"sand": sim.source_totals["sand"]}]


def test_open_run_gives_frames_and_checks_indices(tmp_path):
    expected = write_run(tmp_path / "r.zarr")
    run = open_run(tmp_path / "r.zarr")
    assert len(run) == 4 and run.steps == [0, 3, 6, 9] and run.shape == (12, 12, 12)
    assert np.array_equal(run.frame(-1), expected[-1])
    with pytest.raises(RunError, match="frame 4 is out of range \\(the run has 4 frames\\)"):
        run.frame(4)


def test_not_a_run_and_missing_runs_are_named(tmp_path):
    with pytest.raises(RunError, match="no such run"):
        open_run(tmp_path / "missing.zarr")
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "zarr.json").write_text("{not json")
    with pytest.raises(RunError, match="junk: not a grainfall run"):
        open_run(tmp_path / "junk")


def test_existing_runs_are_never_overwritten_by_accident(tmp_path):
    write_run(tmp_path / "r.zarr")
    with pytest.raises(RunError, match="already exists"):
        RunWriter.create(tmp_path / "r.zarr", (12, 12, 12), {})
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "keep.txt").write_text("precious")
    with pytest.raises(RunError, match="not a grainfall run"):
        RunWriter.create(tmp_path / "notes", (12, 12, 12), {}, overwrite=True)
    assert (tmp_path / "notes" / "keep.txt").read_text() == "precious"


def test_resume_appends_after_the_last_frame(tmp_path):
    write_run(tmp_path / "r.zarr")
    writer, run = RunWriter.resume(tmp_path / "r.zarr")
    with writer:
        writer.append(12, run.frame(-1), {"sand": 5})
    again = open_run(tmp_path / "r.zarr")
    assert again.steps == [0, 3, 6, 9, 12] and again.source_totals[-1] == {"sand": 5}


def momentum_scene(name="hourglass", n=17):
    import dataclasses

    scene = scenes.builtin(name, n)
    return dataclasses.replace(scene, materials=scene.materials.with_momentum())


def test_a_run_with_momentum_keeps_every_frames_aux_bytes_and_plain_zarr_reads_them(tmp_path):
    from grainfall import recording

    recording.record(momentum_scene(), tmp_path / "m.zarr", 60, 20, backend="cpu",
                     progress=False)  # fmt: skip
    run = open_run(tmp_path / "m.zarr")
    assert run.has_aux and len(run) == 4 and run.materials.momentum
    group = zarr.open_group(str(tmp_path / "m.zarr"), mode="r")
    assert group["aux"].shape == group["frames"].shape == (4, 17, 17, 17)
    sim = momentum_scene().simulation(backend="reference")
    for k in range(4):
        assert np.array_equal(group["aux"][k], run.aux(k))
        assert np.array_equal(group["aux"][k], sim.aux) and np.array_equal(run.frame(k), sim.cells)
        sim.step(20)
    assert run.aux(-1).any(), "no grain kept a fall in a saved frame"


def test_a_resumed_run_with_momentum_equals_one_made_in_one_go(tmp_path):
    from grainfall import recording

    recording.record(momentum_scene(), tmp_path / "whole.zarr", 80, 20, backend="cpu",
                     progress=False)  # fmt: skip
    recording.record(momentum_scene(), tmp_path / "part.zarr", 40, 20, backend="cpu",
                     progress=False)  # fmt: skip
    recording.resume(tmp_path / "part.zarr", 80, backend="reference", progress=False)
    whole, part = open_run(tmp_path / "whole.zarr"), open_run(tmp_path / "part.zarr")
    assert part.steps == whole.steps == [0, 20, 40, 60, 80]
    for k in range(len(whole)):
        assert np.array_equal(part.frame(k), whole.frame(k))
        assert np.array_equal(part.aux(k), whole.aux(k))
    recording.resume(tmp_path / "part.zarr", 100, backend="cpu", from_frame=1, progress=False)
    part = open_run(tmp_path / "part.zarr")
    assert part.steps == [0, 20, 40, 60, 80, 100]
    assert zarr.open_group(str(tmp_path / "part.zarr"), mode="r")["aux"].shape[0] == 6
    assert np.array_equal(part.aux(4), whole.aux(4))


def test_a_damaged_aux_chunk_is_named_and_a_run_without_aux_bytes_has_none(tmp_path):
    from grainfall import recording

    recording.record(momentum_scene(), tmp_path / "m.zarr", 40, 20, backend="cpu",
                     progress=False)  # fmt: skip
    chunk = tmp_path / "m.zarr" / "aux" / "1.0.0.0"
    chunk.write_bytes(chunk.read_bytes()[:-3] + b"xyz")
    run = open_run(tmp_path / "m.zarr")
    assert run.check() == [(1, "damaged (its checksum does not match)")]
    assert run.last_good() == 2
    with pytest.raises(RunError, match="frame 1 is damaged"):
        run.aux(1)
    write_run(tmp_path / "plain.zarr")
    plain = open_run(tmp_path / "plain.zarr")
    assert not plain.has_aux and "aux" not in zarr.open_group(str(tmp_path / "plain.zarr"))
    with pytest.raises(RunError, match="keeps no aux bytes"):
        plain.aux(0)
