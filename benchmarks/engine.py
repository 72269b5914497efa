"""Cell updates per second of the backends, as ratios measured in one run.

For each grid: the backend under test, the reference backend (at the smallest size, it is
slow) and a numpy copy of the same grid. The random fill holds water and gas: its main figure
is the block steps alone (the dense kernel), and up to ``--pass-sizes`` ``passes`` is the rate
with the levelling pass and ``x blocks`` its ratio to the block steps (the pass's cost while a
random mix sorts, the worst case; ``benchmarks/levelling.py`` measures settled scenes). A
step reads and writes every cell once at most, so the copy is the memory-bandwidth bound; a
backend can beat it where it skips blocks that cannot change (it reads them and writes nothing).
A grid larger than the last-level cache measures DRAM; smaller ones measure the cache, and the
output says which. Every case runs the block rules alone (``MaterialTable.without_repose()``:
the paper's rules, no sliding pass); ``benchmarks/repose.py`` measures what angles of repose
add.

Then, sparse stepping (``Simulation(..., sparse=True)``, the default) against every block
stepped (``sparse=False``) from the same cells, on the cpu backend: the hourglass while its
sand flows and after the flow has ended, the sorted ``layers`` and the random fill (where
nothing sleeps), with the share of bricks awake at the end and the activity map's size, on
the backends of ``--sparse-backends``.

    python benchmarks/engine.py                      # 128^3, 256^3, 512^3 and a grid > 1 GiB
    python benchmarks/engine.py --sizes 64 128 --backends cpu reference
    python benchmarks/engine.py --sizes --sparse-backends cpu wgpu   # only the sparse tables
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

import grainfall
from grainfall import scenes
from grainfall.backends.cpu import CpuBackend

GIB = 1 << 30
#: The block rules alone: the default materials without angles of repose.
BLOCK_RULES = grainfall.materials.default().without_repose()


def last_level_cache_bytes() -> int | None:
    """Size of the largest CPU cache, from sysfs (None where unknown)."""
    sizes = []
    root = "/sys/devices/system/cpu/cpu0/cache"
    for entry in os.listdir(root) if os.path.isdir(root) else []:
        try:
            with open(os.path.join(root, entry, "size")) as f:
                text = f.read().strip()
        except OSError:
            continue
        units = {"K": 1 << 10, "M": 1 << 20, "G": 1 << 30}
        sizes.append(int(text[:-1]) * units[text[-1]] if text[-1] in units else int(text))
    return max(sizes) if sizes else None


def rate_of_steps(
    cells: np.ndarray, backend: str, steps: int, repeats: int = 3, blocks_only: bool = False
) -> float:
    """Cell updates per second over steps 4..steps+3 (steps 0-3 are untimed: they compile),
    best of ``repeats`` runs from the same start (this machine is noisy). ``blocks_only``:
    without the levelling passes."""
    best = float("inf")
    for _ in range(repeats):
        sim = grainfall.Simulation(cells, BLOCK_RULES, backend=backend)
        engine = grainfall.backends.get(sim.backend_name)(cells, sim.rules)
        engine.run(0, 4, 0)
        start = time.perf_counter()
        if blocks_only:
            engine.run_blocks(4, steps, 0)
        else:
            engine.run(4, steps, 0)
        engine.wait()  # a GPU backend may return with steps queued
        best = min(best, time.perf_counter() - start)
    return cells.size * steps / best


def rate_of_copy(cells: np.ndarray, repeats: int) -> float:
    """Cells per second of ``np.copyto`` of the grid into another buffer, best of repeats."""
    out = np.empty_like(cells)
    np.copyto(out, cells)
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        np.copyto(out, cells)
        best = min(best, time.perf_counter() - start)
    return cells.size / best


def sparse_against_dense(
    backend: str, cells: np.ndarray, rules, t: int, steps: int, repeats: int, blocks_only: bool
) -> tuple[float, float, float, int]:
    """Seconds per step of ``steps`` steps from step ``t + 32`` with and without sparse
    stepping (best of ``repeats``; the first 32 steps let settled bricks fall asleep), the
    share of bricks awake at the end, and the bytes of the activity map."""
    cls = grainfall.backends.get(backend)
    best = {True: float("inf"), False: float("inf")}
    for _ in range(repeats):
        for sparse in (False, True):
            engine = cls(cells, rules, sparse=sparse)
            engine.run(t, 32, 0)
            start = time.perf_counter()
            if blocks_only:
                engine.run_blocks(t + 32, steps, 0)
            else:
                engine.run(t + 32, steps, 0)
            engine.wait()  # a GPU backend may return with steps queued
            best[sparse] = min(best[sparse], (time.perf_counter() - start) / steps)
            if sparse:
                awake, map_bytes = engine.awake_fraction, engine.activity_bytes
            engine.close()
    return best[False], best[True], awake, map_bytes


def block_rules(scene) -> grainfall.Simulation:
    """A cpu simulation of ``scene`` with its materials' block rules alone."""
    return grainfall.Simulation(scene.cells(), scene.materials.without_repose(), "cpu")


def sparse_table(n: int, backends: list[str], repeats: int) -> None:
    """Print the sparse-against-dense table at ``n``^3 (see the module docstring)."""
    cases = []
    hourglass = block_rules(scenes.builtin("hourglass", n))
    engine, t = CpuBackend(hourglass.cells, hourglass.rules), n * 8
    engine.run(0, t, 0)
    cases.append(("hourglass flowing", engine.get_cells(), hourglass.rules, t, False))
    while engine.awake_bricks and t < n * 400:  # until every brick sleeps: the flow has ended
        engine.run(t, 500, 0)
        t += 500
    cases.append(("hourglass settled", engine.get_cells(), hourglass.rules, t, False))
    layers = block_rules(scenes.builtin("layers", n))
    engine, t = CpuBackend(layers.cells, layers.rules), n * 24
    engine.run(0, t, 0)
    cases.append(("layers sorted", engine.get_cells(), layers.rules, t, False))
    random = grainfall.Simulation(scenes.random_fill((n, n, n), seed=1), BLOCK_RULES, "cpu")
    cases.append(("random fill (blocks)", random.cells, random.rules, 0, True))
    for backend in backends:
        print(f"\nsparse stepping on {backend} at {n}^3 (ms per step, best of {repeats})")
        print(f"{'case':<22}{'from step':>10}{'dense':>9}{'sparse':>9}{'speed-up':>10}{'awake':>8}")
        for name, cells, rules, t, blocks_only in cases:
            dense, sparse, awake, map_bytes = sparse_against_dense(
                backend, cells, rules, t, 128, repeats, blocks_only
            )
            print(
                f"{name:<22}{t:>10}{dense * 1e3:>9.3f}{sparse * 1e3:>9.3f}"
                f"{dense / sparse:>10.2f}{awake:>8.1%}"
            )
        print(f"activity map: {map_bytes} bytes, {map_bytes / n**3:.2%} of the grid's")


def steps_for(n_cells: int, budget_cell_updates: float) -> int:
    return int(max(16, min(256, budget_cell_updates // n_cells)))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="*", default=[128, 256, 512, 1032])
    parser.add_argument(
        "--sparse-size", type=int, default=128, help="grid of the sparse table (0: none)"
    )
    parser.add_argument("--sparse-backends", nargs="+", default=["cpu"])
    parser.add_argument("--backends", nargs="+", default=["cpu"])
    parser.add_argument("--reference-size", type=int, default=128)
    parser.add_argument("--budget", type=float, default=4e9, help="cell updates per timing")
    parser.add_argument("--repeats", type=int, default=3, help="timings per case (best kept)")
    parser.add_argument(
        "--pass-sizes", type=int, nargs="*", default=[128, 256],
        help="sizes at which the random fill is timed with the levelling pass too",
    )  # fmt: skip
    args = parser.parse_args()

    llc = last_level_cache_bytes()
    print(f"grainfall {grainfall.__version__}; backends here: {grainfall.backends.available()}")
    print(f"last-level cache: {llc / 2**20:.0f} MiB" if llc else "last-level cache: unknown")
    ref_cells = scenes.bowl(args.reference_size)
    reference = rate_of_steps(ref_cells, "reference", 4, repeats=1)
    print(f"reference on bowl {args.reference_size}^3: {reference:.3g} cell updates/s\n")

    header = f"{'scene':<8}{'grid':>8}{'MiB':>7}{'regime':>8}{'backend':>10}{'steps':>7}"
    header += f"{'updates/s':>12}{'copy/s':>11}{'x copy':>8}{'x ref':>8}{'passes':>10}"
    header += f"{'x blocks':>9}"
    print(header)
    for n in args.sizes:
        for scene in ("bowl", "random"):
            if scene == "bowl":
                cells = scenes.bowl(n)
            else:
                cells = scenes.random_fill((n, n, n), seed=1)
            regime = "DRAM" if llc is None or cells.nbytes > llc else "cache"
            copy = rate_of_copy(cells, repeats=5)
            for backend in args.backends:
                steps = steps_for(cells.size, args.budget / (1 if scene == "bowl" else 8))
                random = scene == "random"
                rate = rate_of_steps(cells, backend, steps, args.repeats, blocks_only=random)
                line = (
                    f"{scene:<8}{n:>7}^3{cells.nbytes / 2**20:>7.0f}{regime:>8}{backend:>10}"
                    f"{steps:>7}{rate:>12.3g}{copy:>11.3g}{rate / copy:>8.2f}"
                    f"{rate / reference:>8.0f}"
                )
                if random and n in args.pass_sizes:
                    full = rate_of_steps(cells, backend, steps, 1)
                    line += f"{full:>10.3g}{full / rate:>9.2f}"
                print(line)
            del cells
    print(
        "\nsteps are timed from step 4 of the scene: the bowl's sand is falling, so later "
        "steps (more moving blocks) run slower than the first ones."
    )
    if args.sparse_size:
        sparse_table(args.sparse_size, args.sparse_backends, args.repeats)


if __name__ == "__main__":
    main()
