"""A new user's first run: install the package into a fresh virtual environment, then time the
README's first command (``grainfall run --png bowl.png --video bowl.mp4``) twice, with numba's
cache empty and then full, against the same command once its kernels are compiled without the
warm-up process beside it (``GRAINFALL_WARMUP=0``, caches emptied again).

    python benchmarks/first_run.py            # pip install . into a fresh venv (minutes)
    python benchmarks/first_run.py --here     # this environment, a fresh copy of the package

Target: the first run takes at most 30 s on the project's 2-core machine; the second stays as
fast as before.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
COMMAND = ["run", "--png", "bowl.png", "--video", "bowl.mp4"]


def fresh_environment(folder: Path) -> tuple[list[str], dict[str, str], float]:
    """A venv with the package installed (not editable): its grainfall command, environment
    and the install's seconds."""
    venv = folder / "venv"
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    python = venv / "bin" / "python"
    start = time.perf_counter()
    subprocess.run([str(python), "-m", "pip", "install", "--quiet", str(ROOT)], check=True)
    return [str(python), "-m", "grainfall"], dict(os.environ), time.perf_counter() - start


def copied_package(folder: Path) -> tuple[list[str], dict[str, str], float]:
    """This interpreter with a copy of the package's sources (no compiled kernels in it)."""
    shutil.copytree(ROOT / "src" / "grainfall", folder / "src" / "grainfall",
                    ignore=shutil.ignore_patterns("__pycache__"))  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(folder / "src"))
    return [sys.executable, "-m", "grainfall"], env, 0.0


def timed(grainfall: list[str], env: dict[str, str], folder: Path) -> tuple[float, str]:
    """Seconds of the README's first command in an empty folder, and what it printed."""
    work = Path(tempfile.mkdtemp(dir=folder))
    start = time.perf_counter()
    done = subprocess.run([*grainfall, *COMMAND], cwd=work, env=env, capture_output=True,
                          text=True, check=True)  # fmt: skip
    return time.perf_counter() - start, done.stderr


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--here", action="store_true", help="this environment, no install")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        grainfall, env, install = (copied_package if args.here else fresh_environment)(folder)
        # numba's and grainfall's caches in the folder: empty, as on a new machine
        env.update(XDG_CACHE_HOME=str(folder / "cache"), NUMBA_CACHE_DIR=str(folder / "numba"),
                   GRAINFALL_CACHE_DIR=str(folder / "tables"))  # fmt: skip
        first, said = timed(grainfall, env, folder)
        second, _ = timed(grainfall, env, folder)
        for cache in ("cache", "numba", "tables"):
            shutil.rmtree(folder / cache, ignore_errors=True)
        alone, _ = timed(grainfall, {**env, "GRAINFALL_WARMUP": "0"}, folder)
    where = "this environment" if args.here else f"a fresh venv (pip install: {install:.0f} s)"
    print(f"grainfall {' '.join(COMMAND)}, {where}, {os.cpu_count()} CPUs")
    print(f"first run:  {first:6.1f} s   (caches empty; target <= 30 s)")
    print(f"second run: {second:6.1f} s   (caches full)")
    print(f"first run without the warm-up process: {alone:6.1f} s")
    line = next((s for s in said.splitlines() if "compiling" in s), "(no line about compiling)")
    print(f"it said: {line}")


if __name__ == "__main__":
    main()
