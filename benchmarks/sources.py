"""What an emitter costs a step: the built-in pile (a spout that pours every step) against the
same grid stepped without its spout, in one run, on one backend.

    python benchmarks/sources.py [--backend wgpu] [--sizes 64 128] [--steps 40]

Emitters and drains read and write their region between steps; on the GPU backends that moves
only the layers the region spans (the pile's spout: 2 of 128 layers).
"""

from __future__ import annotations

import argparse
import time

import grainfall
from grainfall import scenes


def seconds_per_step(scene, backend: str, steps: int, with_sources: bool) -> float:
    sources = scene.sources() if with_sources else ()
    with grainfall.Simulation(
        scene.cells(), scene.materials, backend=backend, sources=sources
    ) as sim:
        sim.step(4)  # compiles, warms
        start = time.perf_counter()
        sim.step(steps)
        return (time.perf_counter() - start) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backend", default="wgpu")
    parser.add_argument("--sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--steps", type=int, default=40)
    args = parser.parse_args()
    print(f"{args.backend}: {grainfall.backends.available().get(args.backend, '?')}")
    print(f"{'grid':>8}{'with spout':>13}{'without':>10}{'spout costs':>13}  (ms per step)")
    for n in args.sizes:
        scene = scenes.builtin("pile", n)
        with_spout = seconds_per_step(scene, args.backend, args.steps, True)
        without = seconds_per_step(scene, args.backend, args.steps, False)
        print(f"{n:>7}^3{with_spout * 1e3:>13.2f}{without * 1e3:>10.2f}"
              f"{(with_spout - without) * 1e3:>13.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
