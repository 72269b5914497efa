"""Does saving a run slow stepping? The bowl scene, stepping alone against
``grainfall.recording.record`` (what ``grainfall run`` does) saving a frame every 8 steps,
alternated, best of several repeats (noisy machine).

    python benchmarks/run_overhead.py [--size 128] [--steps 800] [--every 8] [--repeats 5]

Target: saving every 8 steps runs at >= 80 % of the steps per second of stepping alone.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

from grainfall import recording, scenes


def stepping_alone(size: int, steps: int, backend: str) -> float:
    sim = scenes.builtin("bowl", size).simulation(backend=backend)
    sim.step(1)
    start = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - start)


def stepping_and_saving(size: int, steps: int, every: int, backend: str, folder: Path) -> float:
    """Steps per second of ``record``'s own timing (stepping and saving, start-up excluded)."""
    out = folder / "run.zarr"
    shutil.rmtree(out, ignore_errors=True)
    done = recording.record(
        scenes.builtin("bowl", size), out, steps, every, backend=backend, progress=False
    )
    return steps / done.seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=800)
    parser.add_argument("--every", type=int, default=8)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--backend", default="cpu")
    args = parser.parse_args()
    alone, saving = [], []
    with tempfile.TemporaryDirectory() as tmp:
        stepping_and_saving(args.size, 16, args.every, args.backend, Path(tmp))  # warm up
        for _ in range(args.repeats):
            alone.append(stepping_alone(args.size, args.steps, args.backend))
            saving.append(
                stepping_and_saving(args.size, args.steps, args.every, args.backend, Path(tmp))
            )
    best_alone, best_saving = max(alone), max(saving)
    print(f"bowl {args.size}^3, {args.steps} steps, {args.backend} backend, best of {args.repeats}")
    print(f"stepping alone:               {best_alone:8.1f} steps/s")
    print(f"saving a frame every {args.every:<3} steps: {best_saving:8.1f} steps/s")
    print(f"ratio: {best_saving / best_alone:.2f} (target >= 0.80)")


if __name__ == "__main__":
    main()
