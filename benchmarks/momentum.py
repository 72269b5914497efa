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
import functools
import statistics
import time
from collections.abc import Callable, Iterable

from grainfall import Simulation, backends, scenes
from grainfall.scenes import Scene


def steps_per_second(
    scene: Scene, steps: int, backend: str, prepare: Callable[[Simulation], None] | None = None
) -> float:
    """Steps per second of ``scene`` from step 0 to ``steps`` (the first step, which compiles
    kernels and makes buffers, untimed); ``prepare`` changes the simulation first."""
    sim = scene.simulation(backend=backend)
    if prepare is not None:
        prepare(sim)
    sim.step(1)
    start = time.perf_counter()
    sim.step(steps - 1)
    return (steps - 1) / (time.perf_counter() - start)


#: The built-in scenes whose tables may have momentum (a table has momentum or heat).
MOMENTUM_SCENES = [n for n in scenes.BUILTIN if not scenes.builtin(n).materials.has_heat]


def without_and_with(
    scene_with: Callable[[bool], Scene],
    steps: int,
    backend: str,
    repeat: int,
    prepare: Callable[[Simulation], None] | None = None,
) -> tuple[float, float]:
    """Median steps per second of ``scene_with(False)`` and ``scene_with(True)``, ``repeat``
    runs of each, alternately (``prepare``: as :func:`steps_per_second`'s)."""
    runs: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(repeat):
        for on in (False, True):
            runs[on].append(steps_per_second(scene_with(on), steps, backend, prepare))
    return statistics.median(runs[False]), statistics.median(runs[True])


def with_momentum(name: str, n: int) -> Callable[[bool], Scene]:
    """Built-in ``name`` at size ``n``, with momentum or without."""

    def scene(on: bool) -> Scene:
        scene = scenes.builtin(name, n)
        if on:
            scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
        return scene

    return scene


def compare(
    description: str,
    names: Iterable[str],
    pair: Callable[[str, int], Callable[[bool], Scene]],
    sizes: list[int],
    steps: int,
    note: str | None = None,
    prepare: Callable[[str, Simulation], None] | None = None,
) -> None:
    """The command line of a benchmark of each scene ``name`` of ``names`` without and with
    what it measures (``pair(name, n)``, :func:`without_and_with`; ``prepare(name, sim)``
    changes each simulation first) on each backend present, printed as a table (after
    ``note``); ``sizes`` and ``steps`` are its defaults."""
    parser = argparse.ArgumentParser(description=description)
    parser.add_argument("--sizes", type=int, nargs="+", default=sizes)
    parser.add_argument("--steps", type=int, default=steps)
    parser.add_argument("--repeat", type=int, default=2, help="runs of each (median)")
    parser.add_argument("--backends", nargs="+", default=None)
    args = parser.parse_args()
    chosen = args.backends or list(backends.available())
    chosen = [b for b in chosen if b != "reference"]  # the specification: far too slow here
    if note:
        print(note)
    print("backend size scene            without (steps/s)  with (steps/s)  with / without")
    for backend in chosen:
        for n in args.sizes:
            for name in names:
                ready = functools.partial(prepare, name) if prepare else None
                plain, on = without_and_with(pair(name, n), args.steps, backend, args.repeat, ready)
                print(f"{backend:7} {n:4} {name:16} {plain:17.1f} {on:15.1f} "
                      f"{on / plain:15.2f}")  # fmt: skip


def main() -> None:
    compare(
        __doc__.splitlines()[0], MOMENTUM_SCENES, with_momentum, [96], 600,
        note="momentum adds 1 byte per cell (the aux bytes) to the 1 of the grid",
    )  # fmt: skip


if __name__ == "__main__":
    main()
