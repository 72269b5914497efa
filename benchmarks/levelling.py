"""How fast water finds its level, and what the levelling pass costs, measured in one run.

1. Steps until a column over a quarter of an L x L floor is level within one cell, for
   L = 32, 64, 128, 256, and the fitted exponent of steps ~ L^p (a wave gives 1, diffusion 2).
2. Outflow of a tank through a 2x2 hole in its floor against the head above it.
3. The pass's share of a step: built-in scenes with fluids at 128^3, settling and settled,
   stepped with and without the passes (the block steps alone are the kernel as it was).

    python benchmarks/levelling.py
    python benchmarks/levelling.py --widths 32 64 --backend reference
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import grainfall
from grainfall import backends, scenes
from grainfall.validate import draining, levelling


def pass_share(name: str, n: int, warm: int, steps: int, backend: str) -> tuple[float, float]:
    """Seconds per step of ``steps`` steps after ``warm`` steps, without and with the passes."""
    scene = scenes.builtin(name, n)
    sim = scene.simulation(backend=backend)
    sim.step(warm)
    cls = backends.get(sim.backend_name)
    timings = []
    for with_passes in (False, True):
        engine = cls(sim.cells, sim.rules)
        engine.run(sim.t, 4, sim.seed)  # compile
        start = time.perf_counter()
        if with_passes:
            engine.run(sim.t + 4, steps, sim.seed)
        else:
            engine.run_blocks(sim.t + 4, steps, sim.seed)
        engine.wait()  # a GPU backend may return with steps queued
        timings.append((time.perf_counter() - start) / steps)
    return timings[0], timings[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--widths", type=int, nargs="+", default=[32, 64, 128, 256])
    parser.add_argument("--backend", default="cpu")
    parser.add_argument("--size", type=int, default=128, help="grid of the cost measurements")
    args = parser.parse_args()
    print(f"grainfall {grainfall.__version__}, backend {args.backend}\n")

    print("1. levelling time: a column 16 deep over a quarter of an L x L floor")
    steps = []
    for width in args.widths:
        start = time.perf_counter()
        steps.append(levelling.steps_to_level(levelling.column_tank(width), args.backend))
        took = time.perf_counter() - start
        per_width = steps[-1] / width
        print(f"   L = {width:>4}: {steps[-1]:>6} steps = {per_width:.2f} L  ({took:.1f} s)")
    exponent = levelling.fit_exponent(args.widths, steps)
    print(f"   fitted exponent of steps ~ L^p: p = {exponent:.2f} (goal <= 1.2; a wave gives 1)\n")

    print("2. draining through a 2x2 hole in the floor (gravity alone: 2 cells/step)")
    heads, rates = draining.outflow(depth=32, hole=2, backend=args.backend)
    for h, q in list(zip(heads, rates, strict=True))[:: max(1, len(heads) // 8)]:
        print(f"   head {h:5.1f} cells: {q:.2f} cells/step")
    keep = heads >= 2
    p = np.polyfit(np.log(heads[keep]), np.log(np.maximum(rates[keep] - 2, 1e-3)), 1)[0]
    print(f"   rate - gravity ~ head^p: p = {p:.2f} (Torricelli: 0.5)\n")

    print(f"3. the levelling pass's cost at {args.size}^3 (seconds per step)")
    print(f"   {'scene':<22}{'blocks only':>12}{'with passes':>13}{'ratio':>8}")
    for name, warm in (("dam-break", 0), ("dam-break", 2000), ("layers", 0), ("layers", 3000)):
        state = "settled" if warm else "from the start"
        blocks, full = pass_share(name, args.size, warm, 64, args.backend)
        print(f"   {name + ', ' + state:<22}{blocks:>12.2e}{full:>13.2e}{blocks / full:>8.2f}")


if __name__ == "__main__":
    main()
