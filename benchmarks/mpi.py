"""Distributed runs at R = 1, 2 and 4 processes on this machine, and a model of larger ones.

Weak scaling: every process owns the same slab (``--layers`` layers of ``--side``^2 cells),
so the grid grows with R. Two fills, each built per process (a seeded mix): ``sand`` (sand
and void: 7 block steps per halo exchange) and ``mixed`` (sand, water, gas, void: the
levelling pass every 4 steps, and an exchange after each). Each run steps ``--warm`` untimed
steps, then ``--steps`` timed ones; per process it records the step time, the time and bytes
of halo exchanges, the time of levelling passes, and its peak memory; the slowest process
counts.

The model: a step costs ``cells / rate`` (``rate``: cell updates per second of one process,
measured at R = 1) plus the exchange, ``2 * HALO * layer`` bytes each way every ``k`` steps
(``k`` = 7, or 4 with fluids), at ``latency + bytes / bandwidth``; the redundant stepping
of halo layers is counted too. Fitted here (latency and bandwidth of this machine's shared
memory, from R = 2 and 4) it is checked against the measured exchange share; then it is
evaluated for a cluster at 512^3 and 1024^3 cells per process, cubic grids cut into slabs,
with ``--bandwidth`` and ``--latency`` of its network and ``--rate`` of its devices.

    python benchmarks/mpi.py
    python benchmarks/mpi.py --side 256 --layers 64 --rate 2e10 --bandwidth 25e9
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import time

import numpy as np


def worker(args) -> None:
    from mpi4py import MPI

    from grainfall import materials
    from grainfall.distributed import DistributedSimulation
    from grainfall.scenes import Mix, Scene

    comm = MPI.COMM_WORLD
    size = comm.Get_size()
    side, layers = args.side, args.layers
    fills = {
        "sand": (("sand", "void"), (0.4, 0.6)),
        "mixed": (("sand", "water", "gas", "void"), (0.3, 0.2, 0.1, 0.4)),
    }
    names, weights = fills[args.fill]
    nz = layers * size
    mix = Mix(names[0], lo=(0, 0, 0), hi=(side, side, nz), materials=names, weights=weights, seed=1)
    scene = Scene((side, side, nz), materials=materials.default(), shapes=[mix], name=args.fill)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sim = DistributedSimulation.from_scene(scene, backend=args.backend, comm=comm)
    sim.step(args.warm)
    bytes0, halo0, level0 = sim.halo_bytes, sim.halo_seconds, sim.level_seconds
    comm.Barrier()
    start = time.perf_counter()
    sim.step(args.steps)
    comm.Barrier()
    seconds = time.perf_counter() - start
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    owned = (sim.part.hi - sim.part.lo) * side * side
    mine = {
        "halo_s": (sim.halo_seconds - halo0) / args.steps,
        "level_s": (sim.level_seconds - level0) / args.steps,
        "halo_bytes": (sim.halo_bytes - bytes0) / args.steps,
        "peak_bytes_per_cell": (peak - before) / owned,
    }
    every = comm.gather(mine, root=0)
    if comm.Get_rank() == 0:
        worst = {k: max(m[k] for m in every) for k in mine}
        print(json.dumps({"step_s": seconds / args.steps, "cells": owned, **worst}))


def launch(args, processes: int, fill: str) -> dict:
    command = [
        shutil.which("mpirun") or "mpirun", "-n", str(processes), "--oversubscribe",
        sys.executable, __file__, "--worker", "--fill", fill, "--side", str(args.side),
        "--layers", str(args.layers), "--steps", str(args.steps), "--warm", str(args.warm),
        "--backend", args.backend,
    ]  # fmt: skip
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def exchange_model(layer_bytes: float, steps_per_exchange: int, latency: float,
                   bandwidth: float) -> float:  # fmt: skip
    """Seconds per step of the halo exchange: two messages of ``HALO`` layers each way."""
    from grainfall.distributed import HALO

    return 2 * (latency + HALO * layer_bytes / bandwidth) / steps_per_exchange


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--fill", default="sand", help=argparse.SUPPRESS)
    parser.add_argument("--side", type=int, default=128, help="cells along x and y (128)")
    parser.add_argument("--layers", type=int, default=64, help="layers per process (64)")
    parser.add_argument("--steps", type=int, default=56, help="timed steps (56)")
    parser.add_argument("--warm", type=int, default=14, help="untimed steps first (14)")
    parser.add_argument("--backend", default="cpu", help="backend of every process (cpu)")
    parser.add_argument(
        "--rate",
        type=float,
        default=2e10,
        help="cell updates/s of one cluster device for the model (2e10)",
    )
    parser.add_argument(
        "--bandwidth",
        type=float,
        default=12.5e9,
        help="network bytes/s per process for the model (12.5e9: 100 Gb/s)",
    )
    parser.add_argument("--latency", type=float, default=2e-6,
                        help="network latency in s for the model (2e-6)")  # fmt: skip
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    from grainfall.distributed import HALO

    print(f"weak scaling: {args.layers} layers of {args.side}^2 cells per process, "
          f"{args.backend} backend, {os.cpu_count()} cores; {args.steps} steps timed")  # fmt: skip
    print("fill   R  step ms  halo ms  halo %  level ms  halo KiB/step  efficiency  peak B/cell")
    measured = {}
    for fill in ("sand", "mixed"):
        for processes in (1, 2, 4):
            m = launch(args, processes, fill)
            measured[fill, processes] = m
            base = measured[fill, 1]["step_s"]
            print(f"{fill:6} {processes}  {m['step_s'] * 1e3:7.2f}  {m['halo_s'] * 1e3:7.3f}  "
                  f"{100 * m['halo_s'] / m['step_s']:6.2f}  {m['level_s'] * 1e3:8.2f}  "
                  f"{m['halo_bytes'] / 1024:13.0f}  {base / m['step_s']:10.2f}  "
                  f"{m['peak_bytes_per_cell']:11.2f}")  # fmt: skip
    # fit latency and bandwidth of this machine from the exchanges at R = 2 and 4
    layer = args.side**2
    points = [(measured[f, r]["halo_bytes"], measured[f, r]["halo_s"],
               7 if f == "sand" else 4) for f in ("sand", "mixed") for r in (2, 4)]  # fmt: skip
    a = np.array([[2 / k, b] for b, _, k in points])
    seconds = np.array([s for _, s, _ in points])
    (latency, per_byte), *_ = np.linalg.lstsq(a, seconds, rcond=None)
    latency = max(latency, 0.0)
    bandwidth = 1 / per_byte if per_byte > 0 else float("inf")
    print(
        f"\nfit on this machine: latency {latency * 1e6:.1f} us, bandwidth "
        f"{bandwidth / 1e9:.2f} GB/s (shared memory, with waiting for the slowest process)"
    )
    print("fill   R  measured halo %  model halo %")
    for (fill, processes), m in measured.items():
        if processes == 1:
            continue
        k = 7 if fill == "sand" else 4
        model = exchange_model(layer, k, latency, bandwidth)
        print(f"{fill:6} {processes}  {100 * m['halo_s'] / m['step_s']:15.2f}  "
              f"{100 * model / m['step_s']:12.2f}")  # fmt: skip

    print(
        f"\nmodel for a cluster: devices at {args.rate:.3g} cell updates/s, network "
        f"{args.bandwidth / 1e9:g} GB/s and {args.latency * 1e6:g} us; cubic grids in slabs"
    )
    print("cells/process  processes  grid side  layers/process  exchange %  halo stepping %")
    for per_side in (512, 1024):
        cells = per_side**3
        for processes in (64, 128, 256, 512, 1024):
            side = round((cells * processes) ** (1 / 3))
            layers = side / processes
            step = cells / args.rate
            exchange = exchange_model(side**2, 7, args.latency, args.bandwidth)
            # halo layers are stepped too (where awake): 2 * HALO layers beside the owned ones
            redundant = min(2 * HALO, side - layers) / layers
            fits = "" if layers >= 8 else "  (under 8 layers: slabs cannot be cut this thin)"
            print(
                f"{per_side:9}^3  {processes:9}  {side:9}  {layers:14.1f}  "
                f"{100 * exchange / (step + exchange):10.2f}  {100 * redundant:15.0f}{fits}"
            )


if __name__ == "__main__":
    main()
