"""What momentum costs: steps per second of every built-in scene with momentum against the
same scene without it (the default table), on each backend present, and
the memory each adds per cell.

Each pair runs from step 0 for the same steps, alternately (without, with, without, with), on
an otherwise idle machine; a ratio of the medians below 1 is what momentum costs. The cells
differ between the two (with momentum, falls take longer), so this measures what a user gets
by turning it on, not the same cells stepped two ways.

    python benchmarks/momentum.py                           # 96^3, steps 0-600
    python benchmarks/momentum.py --sizes 64 --steps 200 --repeat 1
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

from grainfall import backends, scenes


def rate(name: str, n: int, steps: int, backend: str, momentum: bool) -> float:
    """Steps per second of built-in ``name`` at size ``n``, steps 0 to ``steps``."""
    scene = scenes.builtin(name, n)
    if momentum:
        scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    sim = scene.simulation(backend=backend)
    sim.step(1)  # kernels compiled, buffers made
    start = time.perf_counter()
    sim.step(steps - 1)
    return (steps - 1) / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[96])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--repeat", type=int, default=2, help="runs of each (median)")
    parser.add_argument("--backends", nargs="+", default=None)
    args = parser.parse_args()
    names = args.backends or list(backends.available())
    names = [b for b in names if b != "reference"]  # the specification: far too slow here
    print("momentum adds 1 byte per cell (the aux bytes) to the 1 of the grid")
    print("backend size scene        without (steps/s)  with (steps/s)  with / without")
    for backend in names:
        for n in args.sizes:
            for name in scenes.BUILTIN:
                runs = {False: [], True: []}
                for _ in range(args.repeat):
                    for momentum in (False, True):
                        runs[momentum].append(rate(name, n, args.steps, backend, momentum))
                plain, moving = (statistics.median(runs[m]) for m in (False, True))
                print(f"{backend:7} {n:4} {name:12} {plain:17.1f} {moving:15.1f} "
                      f"{moving / plain:15.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
