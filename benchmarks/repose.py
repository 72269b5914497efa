"""What an angle of repose costs per step, and what its table costs to compile.

    python benchmarks/repose.py [--size 128] [--steps 64] [--backends cpu wgpu]

A random fill of every material of the default table plus one more granular material (the
worst case: almost every block moves), stepped twice on each backend beside each other: with
that material plain (today's rules: the block steps and the levelling pass) and with
``repose=35`` (it no longer topples in the table; the sliding pass moves it every 4 steps).
The ratio is steps/s with the angle over steps/s without. Then the compile time of the
6-material table with the angle, cold (empty cache) and cached, each in a fresh process.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

from grainfall import Simulation, backends, scenes
from grainfall.materials import Kind, Material, default


def table(repose: float | None):
    grains = Material("grains", Kind.GRANULAR, 1700.0, (200, 160, 90, 255), repose=repose)
    return default().with_material(grains)


def steps_per_second(backend: str, n: int, steps: int, repose: float | None) -> float:
    materials = table(repose)
    sim = Simulation(scenes.random_fill((n, n, n), materials, seed=1), materials, backend)
    sim.step(4)  # compile and warm up
    start = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - start)


COMPILE = """
import json, sys, time
t0 = time.perf_counter()
from grainfall import rules
from grainfall.materials import Kind, Material, default
grains = Material("grains", Kind.GRANULAR, 1700.0, repose=35.0)
r = rules.compile(default().with_material(grains))
print(json.dumps({"s": time.perf_counter() - t0, "bytes": int(r.table.nbytes)}))
"""


def compile_seconds(cache: str) -> dict:
    env = {**os.environ, "GRAINFALL_CACHE_DIR": cache}
    done = subprocess.run([sys.executable, "-c", COMPILE], env=env, capture_output=True,
                          text=True, check=True)  # fmt: skip
    return json.loads(done.stdout)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--steps", type=int, default=64)
    parser.add_argument("--backends", nargs="+", default=["cpu", "wgpu"])
    args = parser.parse_args()
    for backend in args.backends:
        if backend not in backends.available():
            print(f"{backend}: not available here")
            continue
        plain = steps_per_second(backend, args.size, args.steps, None)
        sliding = steps_per_second(backend, args.size, args.steps, 35.0)
        print(
            f"{backend}, random fill {args.size}^3 (6 materials): {plain:.1f} steps/s plain, "
            f"{sliding:.1f} with repose=35: {sliding / plain:.2f} of the plain speed"
        )
    with tempfile.TemporaryDirectory() as cache:
        cold, cached = compile_seconds(cache), compile_seconds(cache)
    print(
        f"table with an angle of repose: {cold['bytes'] / 2**20:.1f} MiB; import and compile "
        f"{cold['s']:.2f} s cold, {cached['s']:.2f} s cached (fresh processes)"
    )


if __name__ == "__main__":
    main()
