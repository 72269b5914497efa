"""What an emitter costs a step: the built-in pile (a spout that pours every step) against the
same grid stepped without its spout, and against the pile with every block stepped
(``sparse=False``), in one run, on one backend. Timed after ``--warm`` steps, when the
heap has formed and the empty grid around it has fallen asleep.

    python benchmarks/sources.py [--backend wgpu] [--sizes 64 128] [--steps 100] [--warm 100]

Emitters and drains read and write their region between steps; on the GPU backends that moves
only the layers the region spans (the pile's spout: 2 of 128 layers), and on wgpu the bricks
it wrote are woken on the device.
"""

from __future__ import annotations

import argparse
import functools
import time

import grainfall
from grainfall import scenes


def seconds_per_step(
    scene, backend: str, warm: int, steps: int, with_sources: bool, sparse: bool = True
) -> float:
    sources = scene.sources() if with_sources else ()
    with grainfall.Simulation(
        scene.cells(), scene.materials, backend=backend, sources=sources, sparse=sparse
    ) as sim:
        sim.step(warm)  # compiles; the heap forms
        start = time.perf_counter()
        sim.step(steps)
        sim.get_region((slice(0, 1), slice(0, 1), slice(0, 1)))  # waits for a GPU
        return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="wgpu")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--warm", type=int, default=100)
    args = parser.parse_args()
    print(f"{args.backend}: {grainfall.backends.available().get(args.backend, '?')}")
    print(
        f"{'grid':>8}{'with spout':>13}{'without':>10}{'spout costs':>13}"
        f"{'dense, spout':>14}{'x dense':>9}  (ms per step)"
    )
    for n in args.sizes:
        scene = scenes.builtin("pile", n)
        timing = functools.partial(seconds_per_step, scene, args.backend, args.warm, args.steps)
        with_spout, without, dense = timing(True), timing(False), timing(True, sparse=False)
        print(f"{n:>7}^3{with_spout * 1e3:>13.2f}{without * 1e3:>10.2f}"
              f"{(with_spout - without) * 1e3:>13.2f}{dense * 1e3:>14.2f}"
              f"{dense / with_spout:>9.1f}")  # fmt: skip


if __name__ == "__main__":
    main()
