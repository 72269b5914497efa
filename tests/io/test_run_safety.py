"""Runs that verify themselves and never lose what was saved: damaged and missing frames,
overwriting, resuming with other options, and scene files found wherever a resume runs."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from grainfall import recording, scenes
from grainfall.cli import main
from grainfall.io.runs import RunError, RunWriter, open_run


@pytest.fixture
def run_path(tmp_path):
    out = tmp_path / "hg.zarr"
    assert main(["run", "hourglass", "--size", "16", "--steps", "40", "--every", "8",
                 "--out", str(out)]) == 0  # fmt: skip
    return out


def damage(path, k):
    chunk = path / "frames" / f"{k}.0.0.0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 2] ^= 0xFF
    chunk.write_bytes(bytes(data))


def test_info_names_missing_and_damaged_frames(run_path, capsys):
    (run_path / "frames" / "2.0.0.0").unlink()
    damage(run_path, 4)
    missing = f"missing (no file {run_path / 'frames' / '2.0.0.0'})"
    damaged = "damaged (its checksum does not match)"
    assert open_run(run_path).check() == [(2, missing), (4, damaged)]
    assert main(["info", str(run_path)]) == 0
    out = capsys.readouterr().out
    assert "missing: frame 2" in out and "damaged: frame 4" in out


@pytest.mark.parametrize("command", [["render", "--frame", "2", "--png", "x.png"],
                                     ["export", "--frame", "2", "--npy", "x.npy"]])  # fmt: skip
def test_render_and_export_refuse_a_damaged_frame_in_one_line(run_path, tmp_path, capsys, command):
    os.chdir(tmp_path)
    damage(run_path, 2)
    assert main([command[0], str(run_path), *command[1:]]) == 2
    err = capsys.readouterr().err
    assert "frame 2 is damaged" in err and err.count("\n") == 1
    assert not list(tmp_path.glob("x.*"))


def test_resume_refuses_a_damaged_last_frame_and_continues_from_an_earlier_one(run_path, capsys):
    good = open_run(run_path)
    damage(run_path, len(good) - 1)
    assert main(["run", "--resume", str(run_path)]) == 2
    err = capsys.readouterr().err
    assert f"--from-frame {len(good) - 2}" in err
    assert main(["run", "--resume", str(run_path), "--from-frame", "2"]) == 0
    resumed = open_run(run_path)
    assert resumed.steps == good.steps and resumed.check() == []
    # bit for bit what the run gave before the damage, from frame 2 on
    for k in range(len(good) - 1):
        assert np.array_equal(resumed.frame(k), good.frame(k))


def test_overwrite_keeps_the_old_run_until_the_new_one_has_a_frame(run_path, monkeypatch):
    before = open_run(run_path).frame(-1)

    def broken_commit(self):
        raise OSError("disk full")

    monkeypatch.setattr(RunWriter, "_commit", broken_commit)
    with pytest.raises(RunError, match="cannot write the run's first frame: disk full"):
        recording.record(
            scenes.builtin("pile", 16), run_path, 16, 8, overwrite=True, progress=False
        )
    assert np.array_equal(open_run(run_path).frame(-1), before)
    monkeypatch.undo()
    recording.record(scenes.builtin("pile", 16), run_path, 16, 8, overwrite=True, progress=False)
    assert open_run(run_path).attrs["scene_name"] == "pile"
    assert sorted(p.name for p in run_path.parent.iterdir()) == ["hg.zarr"]  # nothing left over


def test_resume_keeps_the_seed_and_refuses_a_target_behind_it(run_path, capsys):
    assert main(["run", "--resume", str(run_path), "--seed", "3"]) == 2
    assert "keeps the run's own seed" in capsys.readouterr().err
    assert main(["run", "--resume", str(run_path), "--steps", "10"]) == 2
    assert "beyond --steps 10" in capsys.readouterr().err
    assert open_run(run_path).attrs["steps"] == 40  # the target is untouched


def test_a_resumed_emitter_finds_its_file_beside_the_scene(tmp_path, monkeypatch):
    folder = tmp_path / "scenes"
    folder.mkdir()
    spout = np.zeros((2, 2, 2), np.uint8)
    spout[1] = 4
    np.save(folder / "spout.npy", spout)
    (folder / "feed.toml").write_text(
        "[grid]\nsize = [8, 8, 12]\n[[emitters]]\nmaterial = 'sand'\n"
        "shape = { type = 'array', path = 'spout.npy', origin = [3, 3, 9] }\n"
    )
    monkeypatch.chdir(tmp_path)
    whole, split = tmp_path / "whole.zarr", tmp_path / "split.zarr"
    assert main(["run", str(folder / "feed.toml"), "--steps", "60", "--every", "10",
                 "--out", str(whole)]) == 0  # fmt: skip
    assert main(["run", str(folder / "feed.toml"), "--steps", "30", "--every", "10",
                 "--out", str(split)]) == 0  # fmt: skip
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    assert main(["run", "--resume", str(split), "--steps", "60"]) == 0
    assert np.array_equal(open_run(split).frame(-1), open_run(whole).frame(-1))


def test_a_resumed_emitter_of_a_custom_material_equals_an_uninterrupted_run(tmp_path):
    scene = tmp_path / "oily.toml"
    scene.write_text(
        "[grid]\nsize = [8, 8, 12]\n"
        "[[materials]]\nname = 'void'\nkind = 'void'\ndensity = 1.2\n"
        "[[materials]]\nname = 'solid'\nkind = 'solid'\ndensity = 2500\n"
        "[[materials]]\nname = 'oil'\nkind = 'liquid'\ndensity = 850\n"
        "[[emitters]]\nmaterial = 'oil'\n"
        "shape = { type = 'box', lo = [3, 3, 10], hi = [5, 5, 11] }\n"
    )
    whole, split = tmp_path / "whole.zarr", tmp_path / "split.zarr"
    assert main(["run", str(scene), "--steps", "40", "--every", "10", "--out", str(whole)]) == 0
    assert main(["run", str(scene), "--steps", "20", "--every", "10", "--out", str(split)]) == 0
    assert main(["run", "--resume", str(split), "--steps", "40"]) == 0
    assert np.array_equal(open_run(split).frame(-1), open_run(whole).frame(-1))
    assert main(["run", "--resume", str(split), "--from-frame", "99"]) == 2  # one line


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", "pile", "--size", "8", "--steps", "4", "--png", "nowhere/x.png"],
         "the folder nowhere does not exist"),
        (["run", "pile", "--size", "8", "--steps", "4", "--out", "afile/run.zarr"],
         "afile is a file, not a folder"),
        (["run", "bowl", "--size", "30000"], "not enough memory"),
        (["render", "RUN", "--width", "100000", "--png", "x.png"], "--width: expected an"),
        (["export", "RUN", "--mesh", "nowhere/x.glb"], "the folder nowhere does not exist"),
        (["run", "bad.toml"], "bad.toml: not a text file in UTF-8"),
    ],
)  # fmt: skip
def test_more_user_errors_are_one_line_before_any_work(run_path, tmp_path, capsys, args, message):
    os.chdir(tmp_path)
    (tmp_path / "afile").write_text("a file, not a folder")
    (tmp_path / "bad.toml").write_bytes(b"[grid]\nsize = [8, 8, 8] # \xff\xfe\n")
    args = [str(run_path) if a == "RUN" else a for a in args]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1
    assert not list(tmp_path.glob("pile*.zarr")) and not list(tmp_path.glob("x.*"))


def test_ctrl_c_at_any_moment_ends_without_a_traceback(tmp_path):
    # while loading, while compiling, while stepping: the sorted layers never settle (their
    # surfaces keep moving), so 100,000 steps take far longer than 2 s, where a settled bowl
    # sleeps and finishes them in under a second
    for delay in (0.2, 0.6, 2.0):
        process = subprocess.Popen(
            [sys.executable, "-m", "grainfall", "run", "layers", "--size", "48",
             "--steps", "100000", "--out", str(tmp_path / f"r{delay}.zarr")],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            # as a terminal's Ctrl-C finds it, even where the tests run in a background job
            # (which starts with SIGINT ignored, and Python then keeps it so while it loads)
            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
        )  # fmt: skip
        time.sleep(delay)
        process.send_signal(signal.SIGINT)
        _, err = process.communicate(timeout=120)
        outcome = (delay, process.returncode, err)
        assert process.returncode == 130 and "Traceback" not in err, outcome


def test_open_run_refuses_what_is_not_a_run(tmp_path):
    with pytest.raises(RunError, match="no such run"):
        open_run(tmp_path / "none.zarr")


def test_a_refused_resume_leaves_every_frame(run_path, capsys):
    before = open_run(run_path)
    for bad in (["--backend", "bogus"], ["--steps", "4"]):
        assert main(["run", "--resume", str(run_path), "--from-frame", "1", *bad]) == 2
        assert capsys.readouterr().err.count("\n") == 1
        after = open_run(run_path)
        assert after.steps == before.steps and after.attrs == before.attrs


def test_an_overwrite_swaps_the_runs_in_one_step(run_path, monkeypatch):
    def no_two_step_rename(src, dst):
        if ".old-" in str(dst):
            raise AssertionError("the old run was moved aside: a moment with no run there")
        return os.rename(src, dst)

    monkeypatch.setattr(os, "replace", no_two_step_rename)
    recording.record(scenes.builtin("pile", 16), run_path, 16, 8, overwrite=True, progress=False)
    assert open_run(run_path).attrs["scene_name"] == "pile"
    assert sorted(p.name for p in run_path.parent.iterdir()) == ["hg.zarr"]


def test_the_copies_of_an_interrupted_overwrite_are_named(run_path, capsys):
    old = run_path.with_name(f".{run_path.name}.old-4242")
    run_path.rename(old)  # where a system without an exchange of two paths stops between
    (run_path.parent / f".{run_path.name}.new-4242").mkdir()
    assert main(["info", str(run_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(old) in err and ".new-4242" in err


def test_run_files_follow_the_umask(tmp_path):
    os.chdir(tmp_path)
    before = os.umask(0o022)
    try:
        assert main(["run", "pile", "--size", "8", "--steps", "8", "--every", "4",
                     "--out", "r.zarr"]) == 0  # fmt: skip
        assert main(["export", "r.zarr", "--npy", "r.npy"]) == 0
        assert main(["scenes", "--write", "scenes"]) == 0
    finally:
        os.umask(before)
    written = [p for p in tmp_path.rglob("*") if p.is_file()]
    assert any(p.name == "zarr.json" and p.parent.name == "frames" for p in written)
    modes = {str(p.relative_to(tmp_path)): oct(p.stat().st_mode & 0o777) for p in written}
    assert set(modes.values()) == {"0o644"}, modes


HOLD = """import sys, time
from grainfall.io.runs import RunWriter
writer, _ = RunWriter.resume(sys.argv[1])
print("held", flush=True)
time.sleep(120)
"""


def test_a_run_has_one_writer_and_a_killed_one_leaves_no_lock(run_path, capsys):
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(run_path)],
                              stdout=subprocess.PIPE, text=True)  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        assert main(["run", "--resume", str(run_path), "--steps", "48"]) == 2
        err = capsys.readouterr().err
        assert "another process is writing this run" in err and err.count("\n") == 1
        assert main(["run", "hourglass", "--size", "16", "--steps", "8", "--out",
                     str(run_path), "--overwrite"]) == 2  # fmt: skip
        assert "another process is writing" in capsys.readouterr().err
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()
    assert main(["run", "--resume", str(run_path), "--steps", "48"]) == 0
    assert open_run(run_path).steps[-1] == 48


def test_sigterm_between_frames_far_apart_saves_the_step_in_progress(tmp_path):
    out = tmp_path / "p.zarr"
    process = subprocess.Popen(
        [sys.executable, "-m", "grainfall", "run", "pile", "--size", "32", "--steps", "200000",
         "--every", "200000", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (out / "frames" / "0.0.0.0").exists():  # frame 0 is saved: it steps
        assert time.monotonic() < deadline and process.poll() is None
        time.sleep(0.05)
    time.sleep(1.0)
    process.send_signal(signal.SIGTERM)
    began = time.monotonic()
    _, err = process.communicate(timeout=60)
    assert process.returncode == 130, err
    assert time.monotonic() - began < 10  # not at the next frame, 200,000 steps away
    run = open_run(out)
    assert len(run) == 2 and 0 < run.steps[-1] < 200_000 and f"--resume {out}" in err


FIELDS = [
    ("seed", None), ("seed", "3"), ("seed", -1), ("every", 0), ("every", 2.5),
    ("steps", None), ("steps", "many"), ("grid", [16, 16]), ("grid", [16, 16, 17]),
    ("materials", None), ("materials", {"materials": [{"name": "x"}]}), ("scene", 5),
    ("backend", 3),
]  # fmt: skip


@pytest.mark.parametrize("field, value", FIELDS)
def test_a_run_with_a_bad_field_is_refused_by_every_command_naming_it(
    run_path, tmp_path, capsys, field, value
):
    import zarr

    os.chdir(tmp_path)
    group = zarr.open_group(str(run_path), mode="r+")
    attrs = dict(group.attrs["grainfall"])
    if value is None:
        del attrs[field]
    else:
        attrs[field] = value
    group.attrs["grainfall"] = attrs
    for command in (["info", str(run_path)], ["export", str(run_path), "--npy", "x.npy"],
                    ["render", str(run_path), "--png", "x.png"],
                    ["run", "--resume", str(run_path)]):  # fmt: skip
        assert main(command) == 2, command
        err = capsys.readouterr().err
        assert f"'{field}'" in err and err.count("\n") == 1, (command, err)


@pytest.mark.parametrize(
    "field, value",
    [("steps", [0, 8, "16", 24, 32, 40]), ("steps", [0, 16, 8, 24, 32, 40]),
     ("source_totals", [[]] * 6), ("checksums", ["x"] * 6),
     ("steps", [0, 8, 16, 24, 32, 2**70])],
)  # fmt: skip
def test_a_run_with_bad_frame_fields_is_refused_naming_them(run_path, field, value):
    import json

    meta_path = run_path / "frames" / "zarr.json"
    meta = json.loads(meta_path.read_text())
    meta["attributes"][field] = value
    meta_path.write_text(json.dumps(meta))
    with pytest.raises(RunError, match=f"'{field}'|frame steps recorded"):
        open_run(run_path)


def test_read_only_destinations_are_refused_in_one_line_before_any_work(
    run_path, read_only, capsys
):
    import shutil

    folder, seal = read_only
    shutil.copytree(run_path, folder / "hg.zarr")
    seal()
    for command in (
        ["run", "--resume", str(folder / "hg.zarr"), "--steps", "48"],
        ["run", "pile", "--size", "8", "--steps", "4", "--out", str(folder / "new.zarr")],
        ["export", str(run_path), "--npy", str(folder / "x.npy")],
        ["render", str(run_path), "--png", str(folder / "x.png")],
        ["web", str(run_path), "--out", str(folder / "site")],
        ["scenes", "--write", str(folder)],
    ):
        assert main(command) == 2, command
        err = capsys.readouterr().err
        assert "Traceback" not in err and err.count("\n") == 1, (command, err)
        assert str(folder) in err, (command, err)
    assert open_run(folder / "hg.zarr").steps == open_run(run_path).steps


def test_a_disk_full_before_the_first_frame_is_one_line_and_leaves_nothing(tiny_disk, capsys):
    out = tiny_disk / "r.zarr"  # a random mix compresses to far more than 64 KiB
    assert main(["run", "layers", "--size", "64", "--steps", "4", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "first frame" in err and "No space left" in err and err.count("\n") == 1
    assert not out.exists() and os.listdir(tiny_disk) == []


def test_bad_threads_setting_is_refused_before_the_run_folder_is_made(tmp_path):
    done = subprocess.run(
        [sys.executable, "-m", "grainfall", "run", "pile", "--size", "8", "--steps", "4",
         "--out", str(tmp_path / "r.zarr")],
        env=dict(os.environ, GRAINFALL_THREADS="abc"), capture_output=True, text=True,
    )  # fmt: skip
    assert done.returncode == 2 and "GRAINFALL_THREADS" in done.stderr
    assert done.stderr.count("\n") == 1 and not (tmp_path / "r.zarr").exists()
