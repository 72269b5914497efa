"""GPU measurements for ``benchmarks/gpu.sh``: the wgpu backend on the bowl scene at several
sizes, side by side with a device-to-device copy of the same bytes (the bandwidth bound: a
step reads and writes every cell once at most) and with the cpu backend on the same machine.

    python benchmarks/gpu.py --out results.txt [--sizes 256 512 1024] [--steps 256]

Every figure is cell updates (or copied cells) per second, measured in this one run; both
backends time the same steps (1 to --steps) of the same scene, so they meet the same mix of
falling and settled blocks.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

import grainfall
from grainfall import backends, rules, scenes
from grainfall.backends.webgpu import WgpuBackend


def timed_steps(backend, cells: np.ndarray, steps: int, repeats: int) -> float:
    """Best seconds for steps 1..steps of ``cells`` (step 0 is untimed: compiles, warms)."""
    best = float("inf")
    for _ in range(repeats):
        backend.set_cells(cells)
        backend.run(0, 1, 0)
        start = time.perf_counter()
        backend.run(1, steps, 0)
        best = min(best, time.perf_counter() - start)
    return best


def copy_rate(backend: WgpuBackend, seconds: float) -> float:
    """Cells per second of copy_buffer_to_buffer of the backend's grid buffers."""
    device, wgpu = backend.device, backend._wgpu
    sizes = [b.size for b in backend._buffers]
    targets = [
        device.create_buffer(size=s, usage=wgpu.BufferUsage.COPY_DST | wgpu.BufferUsage.COPY_SRC)
        for s in sizes
    ]
    repeats, best = 4, 0.0
    deadline = time.perf_counter() + seconds
    while True:
        encoder = device.create_command_encoder()
        for _ in range(repeats):
            for src, dst, size in zip(backend._buffers, targets, sizes, strict=True):
                encoder.copy_buffer_to_buffer(src, 0, dst, 0, size)
        start = time.perf_counter()
        device.queue.submit([encoder.finish()])
        device.queue.read_buffer(targets[0], 0, 4)
        elapsed = time.perf_counter() - start
        best = max(best, repeats * sum(sizes) / elapsed)
        if time.perf_counter() > deadline:
            break
        repeats *= 2
    # the buffers hold padded rows: count only the grid's cells
    nz, ny, nx = backend._shape
    padded = backend._padded
    return best * (nz * ny * nx) / (padded[0] * padded[1] * padded[2])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--cpu-sizes", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--steps", type=int, default=256, help="steps timed per case")
    parser.add_argument("--repeats", type=int, default=3, help="timings per case (best kept)")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    lines = [
        f"grainfall {grainfall.__version__} on {platform.node()} ({platform.processor()})",
        f"backends: {backends.available()}",
        "",
        f"{'grid':>8}{'backend':>9}{'steps':>8}{'seconds':>9}{'updates/s':>12}"
        f"{'copy/s':>11}{'x copy':>8}{'x paper':>9}",
    ]
    print("\n".join(lines), flush=True)
    table = rules.compile(grainfall.materials.default())

    def report(n, name, steps, elapsed, copy):
        rate = n**3 * steps / elapsed
        row = f"{n:>7}^3{name:>9}{steps:>8}{elapsed:>9.2f}{rate:>12.3g}"
        row += f"{copy:>11.3g}{rate / copy:>8.2f}" if copy else f"{'':>19}"
        row += f"{rate / 1.05e8:>9.0f}"
        lines.append(row)
        print(row, flush=True)

    for n in args.sizes:
        cells = scenes.bowl(n)
        gpu = WgpuBackend(cells, table)
        copy = copy_rate(gpu, 2.0)
        report(n, "wgpu", args.steps, timed_steps(gpu, cells, args.steps, args.repeats), copy)
        if n in args.cpu_sizes:
            cpu = backends.get("cpu")(cells, table)
            report(n, "cpu", args.steps, timed_steps(cpu, cells, args.steps, 1), None)
        del gpu, cells
    lines += [
        "",
        "x paper: against the paper's 1.05e8 cell updates/s (GTX 960M).",
        f"wgpu device: {backends.available().get('wgpu', 'none')}",
    ]
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
