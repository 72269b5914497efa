"""Distributed runs on real processes under Open MPI's mpirun, against one process's run."""

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zarr

from grainfall import scenes
from grainfall.distributed import HALO, UNIT, launched, plan
from grainfall.errors import InputError
from grainfall.io.runs import open_run

HERE = Path(__file__).parent
EXAMPLES = HERE.parents[1] / "examples" / "scenes"
MPIRUN = shutil.which("mpirun")


def mpi_env() -> dict[str, str]:
    env = dict(os.environ)
    # the tests run as root in CI containers; more processes than cores are fine here
    env.update(OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1", PYTHONUNBUFFERED="1")  # fmt: skip
    return env


def mpirun(n: int, *command: str, timeout: float = 300) -> subprocess.CompletedProcess:
    assert MPIRUN, "Open MPI's mpirun is missing: apt-get install openmpi-bin libopenmpi-dev"
    done = subprocess.run(
        [MPIRUN, "-n", str(n), "--oversubscribe", *command], env=mpi_env(), capture_output=True,
        text=True, timeout=timeout,
    )  # fmt: skip
    # mpirun gives its processes a terminal, and colorama (through numba) resets its colours
    # on it at exit: not the program's output
    done.stdout = done.stdout.replace("\x1b[0m", "")
    return done


@pytest.mark.parametrize(
    "processes, scene, size, steps, backend, seed, stretch",
    [
        (2, "layers", 24, 200, "cpu", 3, 0),  # liquids, oil and a rising gas: levelling
        (3, "layers", 37, 120, "cpu", 11, 0),  # an odd size: slabs of 16, 16 and 5 layers
        (3, "dam-break", 64, 160, "cpu", 0, 0),  # one body of water across every slab
        (2, "dam-break", 48, 120, "cpu", 4, 1000),  # and across stretches of 1 or 2 layers
        (3, "layers", 29, 80, "cpu", 6, 1700),
        (4, "flows", 35, 150, "cpu", 7, 0),  # emitters and drains through every slab
        (4, "hourglass", 33, 120, "cpu", 1, 0),
        (2, "layers", 24, 60, "wgpu", 5, 0),
        (3, "pile", 24, 24, "reference", 2, 0),
        (3, "heaps", 40, 240, "cpu", 8, 0),  # angles of repose: slopes across every slab
        (2, "heaps", 32, 160, "cpu", 9, 900),  # and across stretches of 1 or 2 layers
        (2, "heaps", 24, 60, "wgpu", 3, 0),
        (3, "volcano", 48, 160, "cpu", 5, 0),  # reactions in blocks across the slabs' borders
        (2, "volcano", 32, 120, "wgpu", 2, 0),
        (3, "sandcastle", 48, 240, "cpu", 4, 0),  # cohesive walls across the slabs' borders
        (3, "kettle", 48, 160, "cpu", 5, 0),  # heat through the halos, boiling across borders
        (2, "kettle", 32, 100, "wgpu", 2, 0),
    ],
)
def test_a_distributed_run_equals_one_process(processes, scene, size, steps, backend, seed,
                                              stretch):  # fmt: skip
    done = mpirun(processes, sys.executable, "-m", "mpi4py", str(HERE / "one_process.py"), scene,
                  str(size),
                  str(steps), backend, str(seed), *([str(stretch)] if stretch else []))  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    assert f"equal after {steps} steps on {processes} processes" in done.stdout


@pytest.mark.parametrize(
    "processes, scene, size, steps, backend, seed, stretch",
    [
        (3, "dam-break", 48, 160, "cpu", 0, 0),  # falling water: aux bytes through the halos
        (3, "heaps", 40, 240, "cpu", 8, 0),  # the sliding pass carries them
        (3, "layers", 29, 80, "cpu", 6, 1700),  # the levelling pass too, in many stretches
        (4, "flows", 35, 150, "cpu", 7, 0),  # emitters and drains reset them
        (2, "heaps", 24, 60, "wgpu", 3, 0),
        (3, "pile", 24, 24, "reference", 2, 0),
        (3, "volcano", 48, 120, "cpu", 5, 0),  # a cell that reacts comes to rest
    ],
)
def test_a_distributed_run_with_momentum_equals_one_process(processes, scene, size, steps,
                                                            backend, seed, stretch):  # fmt: skip
    done = mpirun(processes, sys.executable, "-m", "mpi4py", str(HERE / "one_process.py"), scene,
                  str(size), str(steps), backend, str(seed), *([str(stretch)] if stretch else []),
                  "--momentum")  # fmt: skip
    assert done.returncode == 0, done.stdout + done.stderr
    said = rf"equal after {steps} steps on {processes} processes, (\d+) aux bytes set"
    equal = re.search(said, done.stdout)
    assert equal and int(equal.group(1)) > 0, done.stdout  # cells in mid-fall were compared


def grainfall(*args: str) -> list[str]:
    return [sys.executable, "-m", "grainfall", *args]


def run_alone_and_apart(processes: int, alone, apart, *args: str) -> str:
    """``grainfall run *args`` into the run ``alone`` in one process and into ``apart`` on
    ``processes``; what mpirun printed."""
    subprocess.run(grainfall("run", *args, "--out", str(alone)), check=True, capture_output=True)
    done = mpirun(processes, *grainfall("run", *args, "--out", str(apart)))
    assert done.returncode == 0, done.stderr
    return done.stdout


def resume_alone_and_apart(processes: int, alone, apart, *args: str):
    """``grainfall run --resume`` of both runs with ``args`` (``apart`` on ``processes``):
    ``(apart, alone)``, opened again."""
    subprocess.run(grainfall("run", "--resume", str(alone), *args), check=True,
                   capture_output=True)  # fmt: skip
    done = mpirun(processes, *grainfall("run", "--resume", str(apart), *args))
    assert done.returncode == 0, done.stderr
    return open_run(apart), open_run(alone)


def test_mpirun_grainfall_run_writes_the_run_of_one_process_and_resumes_on_another_count(
    tmp_path,
):
    alone, apart = tmp_path / "alone.zarr", tmp_path / "apart.zarr"
    said = run_alone_and_apart(3, alone, apart, "layers", "--size", "24", "--steps", "40",
                               "--every", "20", "--backend", "cpu")  # fmt: skip
    assert "3 processes" in said and said.count("saved 3 frames") == 1
    # plain zarr reads it: chunks of UNIT layers, each process wrote its own
    frames = zarr.open_group(str(apart), mode="r")["frames"]
    assert frames.shape == (3, 24, 24, 24) and frames.chunks == (1, UNIT, 24, 24)
    assert np.array_equal(frames[-1], open_run(alone).frame(-1))
    # resumed on 2 processes (made on 3), and the other one on one
    a, b = resume_alone_and_apart(2, alone, apart, "--steps", "100", "--backend", "cpu")
    assert a.steps == b.steps == [0, 20, 40, 60, 80, 100]
    assert all(np.array_equal(a.frame(k), b.frame(k)) for k in range(len(a)))
    assert a.check() == []
    # a damaged chunk file is a damaged frame; the layers of the other chunks still read
    chunk = apart / "frames" / "2.1.0.0"
    chunk.write_bytes(chunk.read_bytes()[:-3] + b"xyz")
    assert open_run(apart).check() == [(2, "damaged (its checksum does not match)")]
    assert np.array_equal(open_run(apart).layers(2, 16, 24), b.frame(2)[16:24])


def test_mpirun_grainfall_run_with_momentum_saves_the_aux_bytes_and_resumes_them(tmp_path):
    alone, apart = tmp_path / "alone.zarr", tmp_path / "apart.zarr"
    run_alone_and_apart(3, alone, apart, "silo", "--momentum", "--size", "48", "--steps", "60",
                        "--every", "30", "--backend", "cpu")  # fmt: skip
    # plain zarr reads the aux bytes as each process wrote its layers
    stored = zarr.open_group(str(apart), mode="r")
    aux, frames = stored["aux"], stored["frames"]
    assert aux.shape == frames.shape and frames.shape[:2] == (3, 48)
    assert aux.chunks == frames.chunks == (1, UNIT, *frames.shape[2:])
    b = open_run(alone)
    assert np.count_nonzero(b.aux(1)) > 0  # grains in mid-fall
    assert np.array_equal(aux[1], b.aux(1)) and np.array_equal(aux[2], b.aux(2))
    # resumed on 2 processes, bit for bit as one process resumes its own run
    a, b = resume_alone_and_apart(2, alone, apart, "--steps", "90", "--backend", "cpu")
    assert a.steps == b.steps == [0, 30, 60, 90] and a.check() == []
    assert all(np.array_equal(a.frame(k), b.frame(k)) for k in range(len(a)))
    assert all(np.array_equal(a.aux(k), b.aux(k)) for k in range(len(a)))


def test_a_killed_distributed_run_keeps_every_committed_frame(tmp_path):
    out = tmp_path / "bowl.zarr"
    job = subprocess.Popen(
        [MPIRUN, "-n", "2", "--oversubscribe",
         *grainfall("run", "bowl", "--size", "32", "--steps", "100000", "--every", "8",
                    "--backend", "cpu", "--out", str(out))],
        env=mpi_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            if (out / "frames" / "zarr.json").exists() and len(open_run(out)) >= 4:
                break
            time.sleep(0.05)
        else:
            pytest.fail("the run saved no 4 frames in 2 minutes")
    finally:
        os.killpg(job.pid, signal.SIGKILL)
        job.wait()
    run = open_run(out)
    assert len(run) >= 4 and run.check() == []
    sim = scenes.builtin("bowl", 32).simulation(backend="cpu")
    sim.step(run.steps[-1])
    assert np.array_equal(run.frame(-1), sim.cells)


def test_errors_under_mpirun_are_one_line_and_end_every_process(tmp_path):
    done = mpirun(3, *grainfall("run", "pile", "--size", "8", "--steps", "4", "--out",
                                str(tmp_path / "p.zarr")), timeout=120)  # fmt: skip
    assert done.returncode != 0
    assert "grainfall: error: a grid of 8 layers splits into at most 1 slab" in done.stderr
    assert "Traceback" not in done.stderr
    alone = tmp_path / "alone.zarr"
    subprocess.run(grainfall("run", "pile", "--size", "16", "--steps", "4", "--out", str(alone)),
                   check=True, capture_output=True)  # fmt: skip
    done = mpirun(2, *grainfall("run", "--resume", str(alone), "--steps", "8"), timeout=120)
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert "stored in 1 chunk(s) of 16 layers" in done.stderr
    assert open_run(alone).steps == [0, 4]  # untouched


def test_slabs_are_whole_units_as_even_as_they_come():
    parts = plan(37, 3)
    assert [(p.lo, p.hi) for p in parts] == [(0, 16), (16, 32), (32, 37)]
    # halos reach HALO layers into the neighbours, or to the grid's floor and ceiling
    assert [(p.below, p.above) for p in parts] == [(0, HALO), (HALO, 5), (HALO, 0)]
    assert all(p.first % 2 == 0 for p in parts)
    assert [(p.lo, p.hi) for p in plan(64, 3)] == [(0, 24), (24, 48), (48, 64)]
    with pytest.raises(InputError, match="at most 2 slab"):
        plan(16, 3)
    with pytest.raises(InputError, match="must be even"):
        plan(30, 2, unit=5)


def test_no_launcher_means_no_mpi(monkeypatch):
    for name in ("OMPI_COMM_WORLD_SIZE", "PMI_SIZE", "PMIX_SIZE", "MPI_LOCALNRANKS",
                 "SLURM_STEP_ID"):  # fmt: skip
        monkeypatch.delenv(name, raising=False)
    assert not launched()
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "1")
    assert not launched()  # mpirun -n 1: a plain run
    monkeypatch.setenv("OMPI_COMM_WORLD_SIZE", "4")
    assert launched()
    code = "import sys, grainfall.cli, grainfall.distributed; print('mpi4py' in sys.modules)"
    clean = {k: v for k, v in os.environ.items() if not k.startswith(("OMPI_", "PMI"))}
    shown = subprocess.run([sys.executable, "-c", code], env=clean, capture_output=True,
                           text=True, check=True)  # fmt: skip
    assert shown.stdout.strip() == "False"


def test_the_example_runs_on_two_processes():
    example = HERE.parent.parent / "examples" / "distributed.py"
    done = mpirun(2, sys.executable, "-m", "mpi4py", str(example))
    assert done.returncode == 0, done.stderr
    water = scenes.builtin("dam-break", 128).simulation(backend="cpu").counts()["water"]
    assert f"step 200: {water:,} water cells in all" in done.stdout
    # each process's last report of the water in its layers (the processes' lines may
    # interleave: each print's text arrives whole, its newline apart)
    last = dict(re.findall(r"process (\d): layers \S+, ([\d,]+) of them here", done.stdout))
    assert len(last) == 2 and sum(int(v.replace(",", "")) for v in last.values()) == water


def test_a_run_of_layers_not_a_multiple_of_its_chunks_reads_with_plain_zarr(tmp_path):
    alone, apart = tmp_path / "alone.zarr", tmp_path / "apart.zarr"
    run_alone_and_apart(3, alone, apart, "hourglass", "--size", "33", "--steps", "16", "--every",
                        "8", "--backend", "cpu")  # fmt: skip
    frames = zarr.open_group(str(apart), mode="r")["frames"]
    assert frames.shape == (3, 33, 33, 33) and frames.chunks == (1, UNIT, 33, 33)
    expected = open_run(alone)
    for k in range(3):  # the edge chunk (layer 32 alone) is stored whole, as zarr reads it
        assert np.array_equal(frames[k], expected.frame(k))
        assert np.array_equal(open_run(apart).frame(k), expected.frame(k))
    _, b = resume_alone_and_apart(2, alone, apart, "--steps", "24")
    assert np.array_equal(zarr.open_group(str(apart), mode="r")["frames"][-1], b.frame(-1))
