"""What angles of repose cost per step, and what their table costs to compile.

    python benchmarks/repose.py [--size 128] [--steps 64] [--backends cpu wgpu]

Two cases, each stepped twice on each backend beside each other: with the block rules alone
(``MaterialTable.without_repose()``: every granular material topples in the table, no sliding
pass) and with the angles of repose (the default sand at 33 degrees; the sliding pass every
4 steps). The ratio is steps/s with the angles over steps/s without.

- a random fill of every material of the default table plus one more granular material at 35
  degrees (the worst case for the block steps: almost every block moves);
- the bowl, the default scene, for its first ``4 * steps`` steps (sparse: sand falling onto a
  bowl, most of the grid asleep, so the pass weighs the most), and for ``32 * steps`` once
  its heap rests (every brick asleep: what is left is the cost of looking).

Then the compile time of that 6-material table, cold (empty cache) and cached, each in a
fresh process.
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


def random_fill_table():
    grains = Material("grains", Kind.GRANULAR, 1700.0, (200, 160, 90, 255), repose=35.0)
    return default().with_material(grains)


def steps_per_second(backend: str, cells, materials, steps: int, settled: bool) -> float:
    """Steps/s over ``steps`` steps from step 4 (steps 0-3 compile), or, with ``settled``,
    from the first multiple of 200 steps after which every brick sleeps (at most 20,000)."""
    sim = Simulation(cells, materials, backend)
    sim.step(4)  # compile and warm up
    while settled and sim.t < 20_000 and (sim.t < 200 or sim.awake_fraction > 0):
        sim.step(200)
    start = time.perf_counter()
    sim.step(steps)
    return steps / (time.perf_counter() - start)


def cases(n: int, steps: int):
    """``(name, cells, table with angles, steps, settled)`` of each case."""
    table = random_fill_table()
    fill = scenes.random_fill((n, n, n), table, seed=1)
    yield "random fill (6 materials)", fill, table, steps, False
    yield "bowl (sparse)", scenes.bowl(n), default(), 4 * steps, False
    yield "bowl once its heap rests", scenes.bowl(n), default(), 32 * steps, True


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
        for name, cells, table, steps, settled in cases(args.size, args.steps):
            plain = steps_per_second(backend, cells, table.without_repose(), steps, settled)
            sliding = steps_per_second(backend, cells, table, steps, settled)
            print(
                f"{backend}, {name} {args.size}^3, {steps} steps: {plain:.1f} steps/s with the "
                f"block rules alone, {sliding:.1f} with the angles: {sliding / plain:.2f} of "
                "that speed"
            )
    with tempfile.TemporaryDirectory() as cache:
        cold, cached = compile_seconds(cache), compile_seconds(cache)
    print(
        f"table with an angle of repose: {cold['bytes'] / 2**20:.1f} MiB; import and compile "
        f"{cold['s']:.2f} s cold, {cached['s']:.2f} s cached (fresh processes)"
    )


if __name__ == "__main__":
    main()
