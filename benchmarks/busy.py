"""The cpu backend's speed with one busy process beside it, as a share of its idle speed.

The bowl at 128^3, steps 1-256 (sand falling), in calls of 16 steps as a viewer makes them:
first on an idle machine, then beside a process that spins on one core. Each case runs with
the thread count chosen by :class:`grainfall.backends.cores.CoreShare` (the default) and
with every thread numba has (``GRAINFALL_THREADS``), each in a fresh process. Best of
``--repeats``.

    python benchmarks/busy.py
    python benchmarks/busy.py --size 64 --repeats 5
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import numba

CASE = """
import json, sys, time
import grainfall
from grainfall import scenes
from grainfall.backends.cpu import CpuBackend
n, repeats, sparse = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3] == "1"
cells = scenes.bowl(n)
rules = grainfall.rules.compile(grainfall.materials.default().without_repose())
best = float("inf")
for _ in range(repeats):
    engine = CpuBackend(cells, rules, sparse=sparse)
    engine.run(0, 1, 0)  # compiles
    start = time.perf_counter()
    for t in range(1, 257, 16):
        engine.run(t, 16, 0)
    best = min(best, time.perf_counter() - start)
print(json.dumps(cells.size * 256 / best))
"""


def rate(n: int, repeats: int, sparse: bool, threads: int | None) -> float:
    """Cell updates per second of one case, measured in a fresh process."""
    env = dict(os.environ)
    env.pop("GRAINFALL_THREADS", None)
    if threads is not None:
        env["GRAINFALL_THREADS"] = str(threads)
    args = [sys.executable, "-c", CASE, str(n), str(repeats), "1" if sparse else "0"]
    out = subprocess.run(args, env=env, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    most = numba.config.NUMBA_NUM_THREADS
    cases = [("chosen per call", True, None), (f"always {most}", True, most)]
    cases += [("chosen, dense", False, None), (f"always {most}, dense", False, most)]
    idle = {name: rate(args.size, args.repeats, s, th) for name, s, th in cases}
    spinner = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.5)
        busy = {name: rate(args.size, args.repeats, s, th) for name, s, th in cases}
    finally:
        spinner.kill()
    print(f"bowl {args.size}^3, steps 1-256, {os.cpu_count()} CPUs (cell updates/s)")
    print(f"{'threads':<24}{'idle':>10}{'busy':>10}{'busy/idle':>11}")
    for name, _, _ in cases:
        print(f"{name:<24}{idle[name]:>10.3g}{busy[name]:>10.3g}{busy[name] / idle[name]:>11.2f}")


if __name__ == "__main__":
    main()
