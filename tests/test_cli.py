"""The command line, run as a user would: in-process for speed, in real processes for signals."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from grainfall import scenes
from grainfall.backends import shaders
from grainfall.cli import main
from grainfall.io.runs import open_run


def grainfall(*args, cwd=None, **popen):
    """Start the real command in its own process."""
    cmd = [sys.executable, "-m", "grainfall.cli", *map(str, args)]
    return subprocess.Popen(
        cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **popen
    )


@pytest.mark.parametrize("name", list(scenes.BUILTIN))
def test_every_builtin_scene_runs_from_the_command_line(tmp_path, capsys, name):
    out = tmp_path / f"{name}.zarr"
    assert (
        main(["run", name, "--size", "16", "--steps", "12", "--every", "4", "--out", str(out)]) == 0
    )
    printed = capsys.readouterr().out
    assert "12 steps in" in printed and "cell updates/s" in printed and "counts:" in printed
    assert "of the grid awake at the end" in printed
    assert open_run(out).steps == [0, 4, 8, 12]


@pytest.mark.parametrize("name", list(scenes.BUILTIN))
def test_every_example_file_runs_from_the_command_line(tmp_path, examples, name):
    out = tmp_path / "run.zarr"
    assert main(["run", str(examples / f"{name}.toml"), "--steps", "3", "--out", str(out)]) == 0
    assert open_run(out).steps == [0, 3]


def test_the_main_job_runs_with_no_options(tmp_path):
    proc = grainfall("run", "--steps", "20", cwd=tmp_path)
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    assert "bowl: 128x128x128 cells" in out and "saved 2 frames to bowl.zarr" in out
    proc = grainfall("run", "--steps", "20", cwd=tmp_path)  # a second run never overwrites
    out, _ = proc.communicate(timeout=300)
    assert "bowl-2.zarr" in out and (tmp_path / "bowl.zarr").exists()


def test_every_is_honoured_and_the_last_step_is_saved(tmp_path):
    out = tmp_path / "r.zarr"
    main(["run", "bowl", "--size", "12", "--steps", "23", "--every", "5", "--out", str(out)])
    assert zarr.open_group(str(out))["frames"].attrs["steps"] == [0, 5, 10, 15, 20, 23]


def uninterrupted(tmp_path, total, every):
    out = tmp_path / "whole.zarr"
    main(
        [
            "run",
            "pile",
            "--size",
            "24",
            "--steps",
            str(total),
            "--every",
            str(every),
            "--out",
            str(out),
        ]
    )
    return open_run(out)


def wait_for_frames(path, n, proc, timeout=120):
    deadline = time.time() + timeout
    while time.time() < deadline:
        assert proc.poll() is None, proc.communicate()
        try:
            if len(open_run(path).steps) >= n:
                return
        except Exception:
            pass
        time.sleep(0.05)
    raise AssertionError("the run wrote no frames")


def test_a_killed_run_keeps_its_frames_and_resumes_bit_for_bit(tmp_path):
    path, total, every = tmp_path / "killed.zarr", 10**8, 10
    proc = grainfall(
        "run", "pile", "--size", "24", "--steps", total, "--every", every, "--out", path
    )
    wait_for_frames(path, 4, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    frames = zarr.open_group(str(path), mode="r")["frames"]
    steps = frames.attrs["steps"]
    assert 4 <= len(steps) == frames.shape[0] and steps[-1] < total
    assert steps == list(range(0, every * len(steps), every))
    # every kept frame is complete: what the emitter added is all there
    totals = frames.attrs["source_totals"]
    for k in range(len(steps)):
        assert np.count_nonzero(frames[k] == 4) == totals[k].get("sand", 0)

    end = steps[-1] + 95  # ends between two saved frames
    resumed = grainfall("run", "--resume", path, "--steps", end)
    out, err = resumed.communicate(timeout=300)
    assert resumed.returncode == 0, err
    assert f"resuming {path} at step {steps[-1]}" in out
    whole, again = uninterrupted(tmp_path, end, every), open_run(path)
    assert again.steps == whole.steps
    for k in range(len(whole)):
        assert np.array_equal(again.frame(k), whole.frame(k))
    assert again.source_totals == whole.source_totals


def test_ctrl_c_saves_the_current_frame_and_says_how_to_resume(tmp_path):
    path = tmp_path / "stopped.zarr"
    proc = grainfall("run", "pile", "--size", "24", "--steps", 10**7, "--every", 7, "--out", path)
    wait_for_frames(path, 2, proc)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130
    assert f"grainfall run --resume {path}" in err
    run = open_run(path)
    assert run.steps[-1] > 0 and f"saved {len(run)} frames" in out


def test_info_describes_a_run(tmp_path, capsys):
    out = tmp_path / "r.zarr"
    main(["run", "layers", "--size", "16", "--steps", "10", "--every", "5", "--out", str(out)])
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    text = capsys.readouterr().out
    assert "layers, 16x16x16" in text and "oil" in text and "frames     3 (every 5 steps)" in text
    assert "complete" in text


def test_info_names_the_reactions_of_a_run(tmp_path, capsys):
    out = tmp_path / "v.zarr"
    main(["run", "volcano", "--size", "16", "--steps", "4", "--out", str(out)])
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    said = "reactions  lava + water -> stone + steam (1), lava + void -> stone + void (0.05)"
    assert said in capsys.readouterr().out
    fire = Path(__file__).parents[1] / "examples" / "scenes" / "campfire-in-snow.toml"
    main(["run", str(fire), "--steps", "4", "--out", str(tmp_path / "f.zarr")])
    capsys.readouterr()
    assert main(["info", str(tmp_path / "f.zarr")]) == 0
    assert "fire + wood -> fire + fire (0.2, heat +120 units each)" in capsys.readouterr().out


def test_scenes_lists_and_writes_the_builtins(tmp_path, capsys):
    assert main(["scenes", "--write", str(tmp_path), "--size", "20"]) == 0
    listing = capsys.readouterr().out
    assert all(name in listing for name in scenes.BUILTIN)
    assert sorted(p.stem for p in tmp_path.glob("*.toml")) == sorted(scenes.BUILTIN)


def test_bench_at_tiny_sizes_writes_table_csv_and_plot(tmp_path, capsys):
    out = tmp_path / "bench"
    args = ["bench", "--sizes", "8", "12", "--trials", "2", "--seconds", "0.05", "--out", str(out)]
    assert main(args) == 0
    text = capsys.readouterr().out
    assert "steps/s" in text and "ns/cell" in text and "paper" in text
    rows = (out / "bench.csv").read_text().strip().splitlines()
    assert rows[0].startswith("n,cells,trial") and len(rows) == 5
    assert (out / "bench.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize(
    "args, message",
    [
        (["run", "castle"], "unknown scene 'castle'"),
        (["run", "nowhere.toml"], "nowhere.toml: cannot read the scene file"),
        (["run", "bowl", "--steps", "0"], "--steps: expected an integer in 1..2**62, got 0"),
        (["run", "bowl", "--backend", "abacus"], "unknown backend 'abacus'"),
        (["info", "missing.zarr"], "missing.zarr: no such run"),
        (["run", "--resume", "missing.zarr"], "missing.zarr: no such run"),
        (["run", "bowl", "--seed", str(2**32)], "--seed: expected an integer in 0..4294967295"),
        (["run", "bowl", "--seed", "-1"], "--seed: expected an integer in 0..4294967295"),
        (["view", "pile", "--port", "99999"], "--port: expected an integer in 0..65535"),
        (["view", "pile", "--port", "-1"], "--port: expected an integer in 0..65535"),
    ],
)
def test_user_errors_are_one_line_without_a_traceback(tmp_path, capsys, args, message):
    os.chdir(tmp_path)
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err and err.count("\n") == 1


@pytest.fixture
def small_run(tmp_path):
    out = tmp_path / "small.zarr"
    main(["run", "hourglass", "--size", "16", "--steps", "40", "--every", "8", "--out", str(out)])
    return out


def test_render_writes_a_png_and_an_mp4_of_every_frame(small_run, tmp_path, output_dir):
    import imageio.v3 as iio

    png, mp4 = output_dir / "frame.png", tmp_path / "run.mp4"
    args = ["render", str(small_run), "--png", str(png), "--video", str(mp4)]
    assert main([*args, "--width", "96", "--height", "64", "--frames", "0", "2"]) == 0
    assert iio.imread(png).shape == (64, 192, 3)  # two frames side by side
    import imageio_ffmpeg

    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert meta["size"] == (96, 64) and meta["codec"] == "h264"
    assert sum(1 for _ in reader) == 6


def test_run_ends_with_a_picture_and_a_video(tmp_path):
    import imageio.v3 as iio

    png, mp4 = tmp_path / "end.png", tmp_path / "all.mp4"
    args = ["run", "pile", "--size", "16", "--steps", "20", "--every", "10"]
    assert (
        main([*args, "--out", str(tmp_path / "r.zarr"), "--png", str(png), "--video", str(mp4)])
        == 0
    )
    assert iio.imread(png).shape == (480, 640, 3) and mp4.stat().st_size > 0


def test_export_writes_meshes_and_voxel_files(small_run, tmp_path):
    from grainfall.io import vox

    glb, vx, npy = tmp_path / "m.glb", tmp_path / "f.vox", tmp_path / "f.npy"
    assert (
        main(["export", str(small_run), "--mesh", str(glb), "--vox", str(vx), "--npy", str(npy)])
        == 0
    )
    last = open_run(small_run).frame(-1)
    assert np.array_equal(np.load(npy), last)
    assert np.array_equal(vox.read(vx), last & 7)
    assert glb.read_bytes()[:4] == b"glTF"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--frame", "99", "--png", "x.png"], "frame 99 is out of range (the run has 6 frames)"),
        (["--png", "x.jpg"], "must end in .png"),
        (["--video", "x.avi"], "must end in .mp4"),
        ([], "render needs --png"),
        (["--azimuth", "nan", "--png", "x.png"], "--azimuth: expected a number in"),
        (["--elevation", "inf", "--png", "x.png"], "--elevation: expected a number in"),
    ],
)
def test_render_errors_write_no_output(small_run, tmp_path, capsys, extra, message):
    os.chdir(tmp_path)
    assert main(["render", str(small_run), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("x.*")) and not list(tmp_path.glob(".*partial*"))


@pytest.mark.parametrize(
    "extra, message",
    [
        (["--mesh", "m.fbx"], "unknown format '.fbx'"),
        (["--vox", "m.txt"], "must end in .vox"),
        (["--frame", "-9", "--npy", "m.npy"], "frame -9 is out of range"),
    ],
)
def test_export_errors_write_no_output(small_run, tmp_path, capsys, extra, message):
    os.chdir(tmp_path)
    assert main(["export", str(small_run), *extra]) == 2
    assert message in capsys.readouterr().err
    assert not list(tmp_path.glob("m.*"))


def test_view_serves_the_page_and_stops_on_ctrl_c(tmp_path):
    import urllib.request

    proc = grainfall("view", "pile", "--size", "16", "--port", "0", "--backend", "cpu")
    line = ""
    deadline = time.time() + 120
    while "grainfall viewer:" not in line and time.time() < deadline:
        line = proc.stdout.readline()
    address = line.split("grainfall viewer: ")[1].split()[0]
    assert address.startswith("http://127.0.0.1:")
    page = urllib.request.urlopen(address).read().decode()
    assert "<canvas" in page and "main.js" in page
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0 and "viewer stopped" in out


def test_bench_reports_nanoseconds_per_cell(tmp_path, capsys, monkeypatch):
    from grainfall import bench

    def measure(n, trial, backend, seconds):  # 0.16 ns/cell: 0.16 ms a step at 1e6 cells
        return bench.Trial(n, n**3, trial, 1000, 1000 * 0.16e-9 * n**3 + 1000 * 1e-4)

    monkeypatch.setattr(bench, "measure", measure)
    assert main(["bench", "--sizes", "50", "100", "--trials", "1", "--out", str(tmp_path)]) == 0
    assert "time per step = 0.16 ns/cell * cells + 0.100 ms" in capsys.readouterr().out


def test_a_port_in_use_is_one_line(tmp_path, capsys):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        assert main(["view", "pile", "--size", "8", "--port", str(port)]) == 2
    err = capsys.readouterr().err
    assert f"cannot listen on 127.0.0.1:{port}" in err and err.count("\n") == 1


def test_probing_the_backends_is_silent_without_a_runtime_dir():
    env = {k: v for k, v in os.environ.items() if k != "XDG_RUNTIME_DIR"}
    done = subprocess.run(
        [sys.executable, "-c", "import grainfall; grainfall.backends.available()"],
        env=env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 0 and done.stderr == "", done.stderr


def test_web_writes_a_site_and_refuses_bad_input(tmp_path, capsys):
    import gzip
    import json

    assert main(["web", "pile", "--size", "16", "--seed", "3", "--out", str(tmp_path / "s")]) == 0
    site = tmp_path / "s"
    assert json.loads((site / "manifest.json").read_text())["bundle"] == "scene"
    scene = json.loads((site / "scene.json").read_text())
    assert scene["grid"] == [16, 16, 16] and scene["seed"] == 3 and len(scene["sources"]) == 1
    cells = np.frombuffer(gzip.decompress((site / "cells.bin.gz").read_bytes()), np.uint8)
    assert np.array_equal(cells, scenes.builtin("pile", 16).cells().ravel())
    for shader in shaders.SHADERS:  # the very sources the wgpu backend compiles
        assert (site / shader).read_text() == shaders.source(shader)
    capsys.readouterr()
    assert main(["web", "pile", "--seed", "-1", "--out", str(tmp_path / "t")]) == 2
    assert "--seed: expected an integer in 0..4294967295" in capsys.readouterr().err
    assert main(["web", str(tmp_path), "--size", "8", "--out", str(tmp_path / "u")]) == 2
    assert "--size applies to scenes" in capsys.readouterr().err
    assert not (tmp_path / "t").exists() and not (tmp_path / "u").exists()


def test_a_video_of_odd_sides_is_encoded(small_run, tmp_path, capsys):
    import imageio_ffmpeg

    mp4 = tmp_path / "odd.mp4"
    assert main(["render", str(small_run), "--video", str(mp4), "--width", "63",
                 "--height", "47"]) == 0  # fmt: skip
    reader = imageio_ffmpeg.read_frames(str(mp4))
    assert next(reader)["size"] == (64, 48) and sum(1 for _ in reader) == 6


def test_a_run_with_a_damaged_frame_cannot_go_on_the_web_and_says_why_once(small_run, capsys):
    (small_run / "frames" / "2.0.0.0").unlink()
    assert main(["web", str(small_run), "--out", str(small_run.parent / "site")]) == 2
    err = capsys.readouterr().err
    assert "frame 2 is missing (no file" in err and "is missing (missing" not in err


@pytest.mark.parametrize(
    "args, message",
    [
        (["bench", "--seconds", "nan"], "--seconds: expected a number in 0.01..3600, got nan"),
        (["bench", "--seconds", "inf"], "got inf"),
        (["render", "RUN", "--png", "x.png", "--fov", "nan"], "--fov: expected a number"),
        (["run", "bowl", "--steps", str(2**63)], "--steps: expected an integer in 1..2**62"),
        (["run", "bowl", "--every", "-3"], "--every: expected an integer in 1..2**62"),
        (["run", "bowl", "--size", "7"], "scene size must be an integer >= 8, got 7"),
        (["export", "RUN", "--frame", str(2**64), "--npy", "x.npy"], "--frame: expected"),
        (["scenes", "--size", "1e3"], "--size: expected an integer, got '1e3'"),
        ([], "the following arguments are required: command"),
    ],
)
def test_numbers_out_of_range_are_one_line(small_run, tmp_path, capsys, args, message):
    os.chdir(tmp_path)
    assert main([str(small_run) if a == "RUN" else a for a in args]) == 2
    err = capsys.readouterr().err
    assert message in err and err.count("\n") == 1 and not list(tmp_path.glob("x.*"))


def test_momentum_runs_saves_its_aux_bytes_and_resumes(tmp_path, capsys):
    out = tmp_path / "m.zarr"
    args = ["run", "hourglass", "--size", "16", "--steps", "40", "--every", "20", "--momentum"]
    assert main([*args, "--backend", "cpu", "--out", str(out)]) == 0
    run = open_run(out)
    assert run.materials.momentum and run.has_aux and run.steps == [0, 20, 40]
    assert main(["run", "--resume", str(out), "--steps", "60"]) == 0
    assert open_run(out).steps == [0, 20, 40, 60] and open_run(out).aux(-1).shape == (16, 16, 16)
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    assert "with momentum (aux bytes saved)" in capsys.readouterr().out
    assert main(["run", "--resume", str(out), "--momentum"]) == 2
    assert "--resume continues a run as it was" in capsys.readouterr().err


def test_speed_colours_the_pictures_of_a_run_with_momentum_refused_without(tmp_path, capsys):
    import imageio.v3 as iio

    plain, fast = tmp_path / "plain.png", tmp_path / "fast.png"
    out = tmp_path / "p.zarr"
    args = ["run", "pile", "--size", "24", "--steps", "60", "--every", "30", "--out", str(out)]
    assert main([*args, "--momentum", "--png", str(plain)]) == 0
    assert main(["render", str(out), "--speed", "--png", str(fast)]) == 0
    # the falling stream turns red, the heap keeps its colour
    reds = [(iio.imread(f)[..., :3].astype(int) @ [1, -1, -1] > 60).sum()
            for f in (plain, fast)]  # fmt: skip
    assert reds[0] == 0 and reds[1] > 20
    capsys.readouterr()
    refused = [
        (["run", "pile", "--size", "16", "--speed", "--png", str(tmp_path / "x.png"), "--out",
          str(tmp_path / "x.zarr")], "--speed: scene pile keeps no speeds"),
        (["render", str(tmp_path / "h.zarr"), "--speed", "--png", str(tmp_path / "x.png")],
         "keeps no speeds"),
        (["render", str(out), "--speed"], "--speed colours the pictures: give --png"),
    ]  # fmt: skip
    assert main(["run", "hourglass", "--size", "16", "--steps", "4", "--out",
                 str(tmp_path / "h.zarr")]) == 0  # fmt: skip
    capsys.readouterr()
    for command, message in refused:
        assert main(command) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.zarr").exists() and not (tmp_path / "x.png").exists()


def test_momentum_and_size_apply_to_scenes_not_to_saved_runs(tmp_path, capsys):
    out = tmp_path / "h.zarr"
    assert main(["run", "hourglass", "--size", "16", "--steps", "8", "--out", str(out)]) == 0
    capsys.readouterr()
    for command in (["view", str(out)], ["web", str(out), "--out", str(tmp_path / "site")]):
        for option in (["--momentum"], ["--size", "16"]):
            assert main([*command, *option]) == 2
            err = capsys.readouterr().err.strip()
            assert f"{option[0]} applies to scenes, not to saved runs" in err
            assert len(err.splitlines()) == 1
    assert not (tmp_path / "site").exists()


def test_temperature_colours_the_pictures_of_a_run_with_heat_refused_without(tmp_path, capsys):
    import imageio.v3 as iio

    plain, warm = tmp_path / "plain.png", tmp_path / "warm.png"
    out = tmp_path / "k.zarr"
    args = ["run", "kettle", "--size", "16", "--steps", "40", "--every", "20", "--out", str(out)]
    assert main([*args, "--png", str(plain)]) == 0
    assert main(["render", str(out), "--temperature", "--png", str(warm)]) == 0
    assert not np.array_equal(iio.imread(plain), iio.imread(warm))
    capsys.readouterr()
    assert main(["info", str(out)]) == 0
    said = capsys.readouterr().out
    assert "with heat (energies saved)" in said and "ice <-> water at 0 C" in said
    refused = [
        (["run", "pile", "--size", "16", "--temperature", "--png", str(tmp_path / "x.png"),
          "--out", str(tmp_path / "x.zarr")], "--temperature: scene pile keeps no temperatures"),
        (["run", "kettle", "--size", "16", "--momentum", "--out", str(tmp_path / "x.zarr")],
         "--momentum: scene kettle has heat"),
        (["render", str(out), "--temperature", "--speed", "--png", str(tmp_path / "x.png")],
         "a picture is coloured by one of them"),
    ]  # fmt: skip
    for command, message in refused:
        assert main(command) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    assert not (tmp_path / "x.zarr").exists() and not (tmp_path / "x.png").exists()
