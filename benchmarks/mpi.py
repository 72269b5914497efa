"""Distributed runs at R = 1, 2 and 4 processes on this machine, and a model of larger ones.

Weak scaling: every process owns the same slab (``--layers`` layers of ``--side``^2 cells),
so the grid grows with R. Two fills, each built per process (a seeded mix): ``sand`` (sand
and void: the sliding pass every 4 steps, for the sand's angle of repose) and ``mixed``
(sand, water, gas, void: the levelling pass too), each pass followed by an exchange. Each run
steps ``--warm`` untimed steps, then ``--steps`` timed ones; per process it records the step
time, the time and bytes of halo exchanges, the time of the passes, and its peak memory; the
slowest process counts.

The model: a step costs ``cells / rate`` (``rate``: cell updates per second of one process,
measured at R = 1) plus the exchange, ``2 * HALO * layer`` bytes each way every ``k`` steps
(``k`` = 4: a pass every 4 steps, for fluids and for the default sand's angle of repose; 7
with the block rules alone), at ``latency + bytes / bandwidth``; the redundant stepping
of halo layers is counted too. Fitted here (latency and bandwidth of this machine's shared
memory, from R = 2 and 4) it is checked against the measured exchange share; then it is
evaluated for a cluster at 512^3 and 1024^3 cells per process, cubic grids cut into slabs,
with ``--bandwidth`` and ``--latency`` of its network and ``--rate`` of its devices.

    python benchmarks/mpi.py
    python benchmarks/mpi.py --side 256 --layers 64 --rates 2e10 --bandwidth 25e9
    python benchmarks/mpi.py --memory bowl 640 dam-break 768    # peak bytes per cell
    python benchmarks/mpi.py --momentum    # each fill at R = 1 and 2 with momentum and without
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
    from grainfall.distributed import HALO, DistributedSimulation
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
    table = materials.default().with_momentum() if args.momentum else materials.default()
    scene = Scene((side, side, nz), materials=table, shapes=[mix], name=args.fill)
    # the kernels compile (or load) on a small grid first: their memory is not the grid's
    small = Scene((16, 16, 16 * size), materials=scene.materials, shapes=[mix], name="small")
    DistributedSimulation.from_scene(small, backend=args.backend, comm=comm).step(16)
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
    # the exchange alone, every process starting together (no waiting for a slower one)
    exchanges = 20
    comm.Barrier()
    start = time.perf_counter()
    for _ in range(exchanges):
        sim._exchange()
    mine["exchange_s"] = (time.perf_counter() - start) / exchanges
    pings = _pingpong(comm, side * side * HALO) if size > 1 else []
    # the host work of an exchange: read the layers sent, and compare those received with
    # what is there (twice each: up and down)
    sent = sim.local_cells()[:HALO]
    start = time.perf_counter()
    for _ in range(exchanges):
        for _ in range(2):
            (sent.copy() != sent.copy()).any()
    mine["copies_s"] = (time.perf_counter() - start) / exchanges
    if size == 1:  # the same run as a plain Simulation of one process
        plain = scene.simulation(backend=args.backend)
        plain.step(args.warm)
        start = time.perf_counter()
        plain.step(args.steps)
        mine["plain_step_s"] = (time.perf_counter() - start) / args.steps
    every = comm.gather(mine, root=0)
    if comm.Get_rank() == 0:
        worst = {k: max(m.get(k, 0) for m in every) for k in mine}
        result = {"step_s": seconds / args.steps, "cells": owned, **worst, "pingpong": pings}
        print(json.dumps(result))


def memory_worker(args) -> None:
    """Peak memory of each process beyond its start-up (kernels compiled on a small grid),
    per cell of its own part, for a built-in scene built and stepped 40 steps."""
    from mpi4py import MPI

    from grainfall import scenes
    from grainfall.distributed import DistributedSimulation

    comm = MPI.COMM_WORLD
    name, size = args.memory_worker[0], int(args.memory_worker[1])
    DistributedSimulation.from_scene(scenes.builtin(name, 32), backend=args.backend).step(16)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sim = DistributedSimulation.from_scene(scenes.builtin(name, size), backend=args.backend)
    built = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    sim.step(40)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    owned = (sim.part.hi - sim.part.lo) * sim.shape[1] * sim.shape[2]
    every = comm.gather(((built - before) / owned, (peak - before) / owned, owned), root=0)
    if comm.Get_rank() == 0:
        print(json.dumps(every))


def _pingpong(comm, largest: int) -> list[tuple[int, float]]:
    """Seconds per message of each size between ranks 0 and 1 (half a round trip)."""
    out = []
    for size in (2**10, 2**14, 2**18, largest):
        buffer = np.zeros(size, dtype=np.uint8)
        comm.Barrier()
        start = time.perf_counter()
        for _ in range(10):
            if comm.Get_rank() == 0:
                comm.Send(buffer, dest=1)
                comm.Recv(buffer, source=1)
            elif comm.Get_rank() == 1:
                comm.Recv(buffer, source=0)
                comm.Send(buffer, dest=0)
        out.append((size, (time.perf_counter() - start) / 20))
    return out


def launch(args, processes: int, fill: str, momentum: bool = False) -> dict:
    command = [
        # unbound: one process gets every core, as a plain Simulation beside it does
        shutil.which("mpirun") or "mpirun", "-n", str(processes), "--oversubscribe",
        "--bind-to", "none", sys.executable, __file__, "--worker", "--fill", fill,
        "--side", str(args.side),
        "--layers", str(args.layers), "--steps", str(args.steps), "--warm", str(args.warm),
        "--backend", args.backend, *(["--momentum"] if momentum else []),
    ]  # fmt: skip
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    done = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
    return json.loads([line for line in _output(done) if line.startswith("{")][-1])


def _output(done: subprocess.CompletedProcess) -> list[str]:
    """Lines of what mpirun's processes printed: mpirun gives them a terminal, and colorama
    (through numba) resets its colours on it at exit, which is not their output."""
    return done.stdout.replace("\x1b[0m", "").splitlines()


def memory(args) -> None:
    env = dict(os.environ, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1")
    print("scene  size  process  cells of its part  B/cell built  B/cell after 40 steps")
    for name, size in zip(args.memory[::2], args.memory[1::2], strict=True):
        command = [shutil.which("mpirun") or "mpirun", "-n", "2", sys.executable, __file__,
                   "--memory-worker", name, size, "--backend", args.backend]  # fmt: skip
        done = subprocess.run(command, env=env, capture_output=True, text=True, check=True)
        result = [line for line in _output(done) if line.startswith("[")]
        for rank, (built, stepped, cells) in enumerate(json.loads(result[-1])):
            print(f"{name:9} {size:>5}  {rank:7}  {cells:17,}  {built:12.2f}  {stepped:21.2f}")


def momentum(args) -> None:
    """Each fill at R = 1 and 2 with momentum (the aux bytes through halos, passes and all)
    and without, one after the other."""
    print(f"{args.layers} layers of {args.side}^2 cells per process, {args.backend} backend, "
          f"{args.steps} steps timed; step ms of the slowest process")  # fmt: skip
    print("fill       R  without ms  with ms  with / without (speed)")
    for fill in ("sand", "mixed"):
        for processes in (1, 2):
            runs = [launch(args, processes, fill, momentum=on) for on in (False, True)]
            kinds = [("step_s", str(processes))]
            if processes == 1:
                kinds.append(("plain_step_s", "plain"))
            for key, label in kinds:
                without, with_ = (r[key] for r in runs)
                print(f"{fill:6} {label:>5}  {without * 1e3:10.2f}  {with_ * 1e3:7.2f}  "
                      f"{without / with_:6.2f}")  # fmt: skip
    print("plain: a plain Simulation of the same grid as R = 1's, in the same process")


def exchange_seconds(layer_bytes: float, neighbours: int, latency: float, bandwidth: float):
    """Seconds of one halo exchange: ``HALO`` layers to and from each neighbour (up, then
    down: two rounds whatever the count)."""
    from grainfall.distributed import HALO

    return 2 * (latency + HALO * layer_bytes / bandwidth) * (1 if neighbours else 0)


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
        "--rates",
        type=float,
        nargs="+",
        default=[1e9, 2e10],
        help="cell updates/s of one process in the model: a CPU node "
        "(about this machine's cpu backend) and a GPU (1e9 2e10)",
    )
    parser.add_argument(
        "--bandwidth",
        type=float,
        default=12.5e9,
        help="network bytes/s per process for the model (12.5e9: 100 Gb/s)",
    )
    parser.add_argument("--latency", type=float, default=2e-6,
                        help="network latency in s for the model (2e-6)")  # fmt: skip
    parser.add_argument(
        "--memory",
        nargs="+",
        metavar="SCENE SIZE",
        help="instead: peak memory per cell of each of 2 processes for "
        "built-in scenes at sizes (say: bowl 640 dam-break 768)",
    )
    parser.add_argument("--memory-worker", nargs=2, help=argparse.SUPPRESS)  # fmt: skip
    parser.add_argument(
        "--momentum", action="store_true",
        help="instead: each fill at R = 1 and 2 with momentum against the same without",
    )  # fmt: skip
    args = parser.parse_args()
    if args.worker:
        worker(args)
        return
    if args.memory_worker:
        memory_worker(args)
        return
    if args.memory:
        memory(args)
        return
    if args.momentum:
        momentum(args)
        return
    from grainfall.core import LEVEL_EVERY
    from grainfall.distributed import HALO

    print(f"weak scaling: {args.layers} layers of {args.side}^2 cells per process, "
          f"{args.backend} backend, {os.cpu_count()} cores; {args.steps} steps timed; the "
          "slowest process's figures")  # fmt: skip
    print("fill   R  step ms  exchanges ms (%)     passes ms  halo KiB/step  efficiency  "
          "of ideal  peak MiB  B/cell")  # fmt: skip
    measured = {}
    for fill in ("sand", "mixed"):
        for processes in (1, 2, 4):
            m = launch(args, processes, fill)
            measured[fill, processes] = m
            base = measured[fill, 1]["step_s"]
            peak = m["peak_bytes_per_cell"] * m["cells"]
            print(f"{fill:6} {processes}  {m['step_s'] * 1e3:7.2f}  {m['halo_s'] * 1e3:8.3f} "
                  f"({100 * m['halo_s'] / m['step_s']:4.1f})  {m['level_s'] * 1e3:12.2f}  "
                  f"{m['halo_bytes'] / 1024:13.0f}  {base / m['step_s']:10.2f}  "
                  f"{base / m['step_s'] * processes:8.2f}  "
                  f"{peak / 2**20:8.1f}  {m['peak_bytes_per_cell']:6.2f}")  # fmt: skip
            if processes == 1:
                print(f"{fill:6} 1  {m['plain_step_s'] * 1e3:7.2f}  (a plain Simulation of "
                      "the same grid)")  # fmt: skip
    print(
        "efficiency: the step time at R = 1 over that at R; of ideal: over 1/R, the best "
        "when R = 1 already uses every core (each of R processes gets 1/R of them)"
    )
    pings = measured["sand", 2]["pingpong"]
    a = np.array([[1.0, size] for size, _ in pings])
    (latency, per_byte), *_ = np.linalg.lstsq(a, np.array([t for _, t in pings]), rcond=None)
    latency, bandwidth = max(latency, 0.0), 1 / per_byte
    print(
        f"\nmessages between two processes here: latency {latency * 1e6:.1f} us, bandwidth "
        f"{bandwidth / 1e9:.2f} GB/s (shared memory)"
    )
    print("the exchange alone (every process starting together), per exchange:")
    print("fill   R  measured ms  model ms (messages + host copies, measured apart)")
    for (fill, processes), m in measured.items():
        if processes > 1:
            model = exchange_seconds(args.side**2, 2, latency, bandwidth) + m["copies_s"]
            print(f"{fill:6} {processes}  {m['exchange_s'] * 1e3:11.3f}  {model * 1e3:8.3f}")
    print(f"(R = 4 runs 4 processes on {os.cpu_count()} cores: its exchanges wait for time slices)")

    print(f"\nmodel for a cluster: network {args.bandwidth / 1e9:g} GB/s and "
          f"{args.latency * 1e6:g} us; cubic grids in slabs; an exchange every {LEVEL_EVERY} "
          f"steps (at each pass; {HALO - 1} with the block rules alone: x {LEVEL_EVERY}/"
          f"{HALO - 1})")  # fmt: skip
    print("cells/process  processes  grid side  layers/process  "
          + "  ".join(f"exchange % at {rate:.0e}/s" for rate in args.rates)
          + "  halo stepping %")  # fmt: skip
    for per_side in (512, 1024):
        cells = per_side**3
        for processes in (64, 128, 256, 512, 1024):
            side = round((cells * processes) ** (1 / 3))
            layers = side / processes
            exchange = exchange_seconds(side**2, 2, args.latency, args.bandwidth) / LEVEL_EVERY
            shares = [100 * exchange / (cells / rate + exchange) for rate in args.rates]
            # halo layers are stepped too (where awake): 2 * HALO layers beside the owned ones
            redundant = min(2 * HALO, side - layers) / layers
            fits = "" if layers >= 8 else "  (under 8 layers: slabs cannot be this thin)"
            print(f"{per_side:9}^3  {processes:9}  {side:9}  {layers:14.1f}  "
                  + "  ".join(f"{share:22.2f}" for share in shares)
                  + f"  {100 * redundant:15.0f}{fits}")  # fmt: skip


if __name__ == "__main__":
    main()
