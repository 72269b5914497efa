"""GPU measurements for ``benchmarks/gpu.sh``: the cuda and wgpu backends on the bowl and a
random fill at several sizes, side by side with a device-to-device copy of the same bytes on
the same device (the bandwidth bound: a step reads and writes every cell once at most) and with
the cpu backend.

    python benchmarks/gpu.py --out results.txt [--sizes 256 512 1024] [--large 2048]

Every figure is cell updates (or copied cells) per second, measured in this one run. The block
steps are timed (``Backend.run_blocks``): the random fill holds water and gas, whose levelling
pass runs on the host and is measured by ``benchmarks/levelling.py``. Steps per case are chosen
to fill about ``--seconds`` after a 4-step warm-up (which also compiles).
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np

import grainfall
from grainfall import backends, rules, scenes

PAPER = 1.05e8  # the seed paper's cell updates per second (GTX 960M)


def timed_blocks(backend, cells: np.ndarray, seconds: float) -> tuple[int, float]:
    """``(steps, best seconds)`` of block steps from step 4 of ``cells``."""
    backend.set_cells(cells)
    backend.run_blocks(0, 4, 0)
    backend.wait()
    start = time.perf_counter()
    backend.run_blocks(4, 4, 0)
    backend.wait()
    per_step = max((time.perf_counter() - start) / 4, 1e-6)
    steps = int(min(512, max(8, seconds / per_step)))
    best = float("inf")
    for _ in range(2):
        backend.set_cells(cells)
        backend.run_blocks(0, 4, 0)
        backend.wait()
        start = time.perf_counter()
        backend.run_blocks(4, steps, 0)
        backend.wait()  # the GPU backends return with steps queued
        best = min(best, time.perf_counter() - start)
    return steps, best


def cuda_copy_rate(backend, seconds: float) -> float:
    """Cells per second of a device-to-device copy of the cuda backend's padded grid."""
    from numba import cuda

    src = backend._grid
    dst = cuda.device_array_like(src)
    best, deadline = 0.0, time.perf_counter() + seconds
    while time.perf_counter() < deadline:
        start = time.perf_counter()
        for _ in range(4):
            dst.copy_to_device(src)
        cuda.synchronize()
        best = max(best, 4 * src.size / (time.perf_counter() - start))
    return best


def wgpu_copy_rate(backend, seconds: float) -> float:
    """Cells per second of copy_buffer_to_buffer of the wgpu backend's grid buffers."""
    device, wgpu = backend.device, backend._wgpu
    sizes = [b.size for b in backend._buffers]
    usage = wgpu.BufferUsage.COPY_DST | wgpu.BufferUsage.COPY_SRC
    targets = [device.create_buffer(size=s, usage=usage) for s in sizes]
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
        best = max(best, repeats * sum(sizes) / (time.perf_counter() - start))
        if time.perf_counter() > deadline:
            break
        repeats *= 2
    return best  # bytes per second = cells per second (4 cells to a 4-byte word)


COPY = {"cuda": cuda_copy_rate, "wgpu": wgpu_copy_rate}


def fits(n: int) -> bool:
    """Whether an n^3 grid (and a copy of it) fits the CUDA device's free memory."""
    try:
        from numba import cuda

        free, _ = cuda.current_context().get_memory_info()
    except Exception:
        return n <= 1024
    return 3 * n**3 < free


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[256, 512, 1024])
    parser.add_argument("--large", type=int, nargs="*", default=[2048], help="bowl only")
    parser.add_argument("--cpu-sizes", type=int, nargs="+", default=[256])
    parser.add_argument("--seconds", type=float, default=2.0, help="time per case")
    parser.add_argument("--out", required=True)
    args = parser.parse_args()

    found = backends.available()
    gpus = [b for b in ("cuda", "wgpu") if b in found]
    lines = [
        f"grainfall {grainfall.__version__} on {platform.node()} ({platform.processor()})",
        f"backends: {found}",
        "",
        f"{'scene':<8}{'grid':>8}{'backend':>9}{'steps':>7}{'seconds':>9}{'updates/s':>12}"
        f"{'copy/s':>11}{'x copy':>8}{'x paper':>9}",
    ]
    print("\n".join(lines), flush=True)
    table = rules.compile(grainfall.materials.default().without_repose())  # the block rules
    cases = [(n, s) for n in args.sizes for s in ("bowl", "random")]
    cases += [(n, "bowl") for n in args.large if fits(n)]
    for n, scene in cases:
        cells = scenes.bowl(n) if scene == "bowl" else scenes.random_fill((n, n, n), seed=1)
        names = gpus + (["cpu"] if n in args.cpu_sizes else [])
        for name in names:
            engine = backends.get(name)(cells, table, sparse=False)  # every block: the kernel
            copy = COPY[name](engine, 1.0) if name in COPY else None
            steps, elapsed = timed_blocks(engine, cells, args.seconds)
            rate = n**3 * steps / elapsed
            row = f"{scene:<8}{n:>7}^3{name:>9}{steps:>7}{elapsed:>9.2f}{rate:>12.3g}"
            row += f"{copy:>11.3g}{rate / copy:>8.2f}" if copy else f"{'':>19}"
            row += f"{rate / PAPER:>9.0f}"
            lines.append(row)
            print(row, flush=True)
            del engine
        del cells
    lines += ["", f"x paper: against the paper's {PAPER:.3g} cell updates/s (GTX 960M)."]
    with open(args.out, "w") as f:
        f.write("\n".join(lines) + "\n")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
