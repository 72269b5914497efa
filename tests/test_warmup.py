"""A machine's first run: it says that it compiles, compiles beside itself, and caches the
kernels even where the package's folder is read-only (a system-wide install)."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from grainfall.io.runs import open_run

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "grainfall"


def test_a_first_run_says_it_compiles_and_caches_where_the_package_is_read_only(
    read_only, tmp_path
):
    folder, seal = read_only
    shutil.copytree(PACKAGE, folder / "grainfall", ignore=shutil.ignore_patterns("__pycache__"))
    seal()
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_CACHE_DIR"}
    env.update(PYTHONPATH=str(folder), XDG_CACHE_HOME=str(tmp_path / "cache"),
               GRAINFALL_CACHE_DIR=str(tmp_path / "tables"))  # fmt: skip

    def run(out: str) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "grainfall", "run", "pile", "--size", "8", "--steps", "12",
             "--every", "4", "--out", out, "--png", f"{out}.png"],
            cwd=tmp_path, env=env, capture_output=True, text=True, timeout=900,
        )  # fmt: skip

    first = run("first.zarr")
    assert first.returncode == 0, first.stderr
    assert "compiling the cpu kernels for this machine, once" in first.stderr
    assert not list(folder.rglob("__pycache__"))
    assert list((tmp_path / "cache" / "numba").rglob("*.nbi"))  # the user's cache instead
    second = run("second.zarr")
    assert second.returncode == 0, second.stderr
    assert "compiling" not in second.stderr  # everything it needs was cached
    a, b = open_run(tmp_path / "first.zarr"), open_run(tmp_path / "second.zarr")
    assert a.steps == b.steps and all(np.array_equal(a.frame(k), b.frame(k)) for k in range(4))
