"""What the levelling and sliding passes cost where the grid lives, with the default rules.

For each backend present and each built-in scene, one run from step 0 with the scene's
default materials (angles of repose and all): the time of the block steps and the time of
the passes, each measured on the very cells the other produced, so that ``blocks / (blocks
+ passes)`` is the speed with the passes over the speed of the same block steps without them
(a second run without the passes would step other cells: water that does not level falls
asleep as a staircase, a heap without an angle stands at 45 degrees). A GPU backend is
waited for after each part, and the cost of one such wait (timed on an idle queue) is taken
off each part. Also, per scene and backend: the bytes that moved between host and device per
step (grid cells, against what its sources' regions allow, and control words), the steps per
second of that run (on a GPU backend slower than a plain run's: every part is waited for),
and, with ``passes=False`` for comparison, the block rules alone
(``MaterialTable.without_repose()``, the paper's rules).

Then the sorted ``layers`` (run until every brick sleeps): steps/s with sparse stepping
against every block stepped, on the cpu backend; and the page on the browser's WebGPU
adapter (Debian's headless Chromium: SwiftShader), bowl, its block steps' and passes' time as
above (``PageSimulation.timing``).

    python benchmarks/passes.py                          # cpu and wgpu at 96^3 and 128^3
    python benchmarks/passes.py --backends cpu --sizes 64 --steps 200 --no-page
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import grainfall
from grainfall import backends, scenes
from grainfall.backends.layered import LayeredBackend
from grainfall.core import padded_shape


def _sync_cost(backend) -> float:
    """Seconds one wait costs on ``backend`` with nothing queued (zero on the host)."""
    if not isinstance(backend, LayeredBackend):
        return 0.0
    backend.wait()
    start = time.perf_counter()
    for _ in range(20):
        backend.wait()
    return (time.perf_counter() - start) / 20


def split(name: str, n: int, steps: int, backend: str) -> dict:
    """One run of built-in ``name`` at size ``n`` for ``steps`` steps from step 0: seconds in
    the block steps and in the passes, the steps per second (on a GPU backend each part is
    waited for), and the bytes moved per step after the first pass."""
    sim = scenes.builtin(name, n).simulation(backend=backend)
    engine = sim._backend
    wait = _sync_cost(engine)
    spent = {"blocks": 0.0, "passes": 0.0}
    run_blocks, passes = engine.run_blocks, engine.passes

    def timed(part, work):
        def run(*args):
            start = time.perf_counter()
            work(*args)
            engine.wait()
            spent[part] += max(0.0, time.perf_counter() - start - wait)

        return run

    engine.run_blocks, engine.passes = timed("blocks", run_blocks), timed("passes", passes)
    sim.step(8)  # compiles, and the grid's first write is behind
    spent.update(blocks=0.0, passes=0.0)
    cells0, control0, t0 = sim.traffic.cells, sim.traffic.control, sim.t
    start = time.perf_counter()
    sim.step(steps - 8)
    elapsed = time.perf_counter() - start
    _, ny, nx = padded_shape(sim.shape)
    allowed = sum(
        (sim.t // s.every - t0 // s.every) * 2 * len(range(sim.shape[0])[s.region[0]]) * ny * nx
        for s in sim.sources
    )  # each action of a source reads its region's layers and writes them
    sim.close()
    return {
        **spent,
        "steps_per_s": (steps - 8) / elapsed,
        "cells_per_step": (sim.traffic.cells - cells0) / (sim.t - t0),
        "allowed_per_step": allowed / (sim.t - t0),
        "control_per_step": (sim.traffic.control - control0) / (sim.t - t0),
    }


def block_rules_alone(name: str, n: int, steps: int, backend: str) -> float:
    """Steps/s of ``name`` with the paper's rules (no angle of repose: no sliding pass)."""
    scene = scenes.builtin(name, n)
    scene = dataclasses.replace(scene, materials=scene.materials.without_repose())
    sim = scene.simulation(backend=backend)
    sim.step(8)
    start = time.perf_counter()
    sim.step(steps - 8)
    sim.close()
    return (steps - 8) / (time.perf_counter() - start)


def sorted_layers(n: int) -> tuple[float, float, int]:
    """``layers`` at ``n`` once it sleeps: steps/s sparse and dense (cpu), and its step."""
    sim = scenes.builtin("layers", n).simulation(backend="cpu")
    while sim.awake_fraction > 0 and sim.t < 20_000:
        sim.step(100)
    cells, t = sim.cells, sim.t
    rates = []
    for sparse in (True, False):
        other = grainfall.Simulation(cells, sim.materials, backend="cpu", t=t, sparse=sparse)
        other.step(400)  # sparse: it falls asleep again (every brick wakes at a write)
        steps = 100_000 if sparse else 200
        start = time.perf_counter()
        other.step(steps)
        rates.append(steps / (time.perf_counter() - start))
    return rates[0], rates[1], t


#: Run on the page: the block steps' and the passes' time over ``seconds``, each part waited
#: for (at 128^3 a wait costs far less than either part there).
PAGE_TIMING = """async (seconds) => {
  const sim = grainfall.source.sim;
  sim.timing = { blocks: 0, passes: 0 };
  const t0 = sim.t, start = performance.now();
  await new Promise((resolve) => setTimeout(resolve, 1000 * seconds));
  const elapsed = performance.now() - start, timing = sim.timing;
  sim.timing = null;
  return { steps: sim.t - t0, elapsed, blocks: timing.blocks, passes: timing.passes };
}"""


def page_split(n: int, seconds: float) -> str:
    """The bowl on the page's WebGPU: the passes' share of the time, as :func:`split`."""
    from playwright.sync_api import sync_playwright

    from grainfall.viewer.server import ViewerServer
    from grainfall.viewer.viewer import Viewer
    from viewer import ARGS  # benchmarks/viewer.py: Debian's Chromium with WebGPU

    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path="/usr/bin/chromium", args=ARGS)
        server = ViewerServer(Viewer(scenes.builtin("bowl", n), backend="cpu"), port=0)
        url = server.start_in_thread()
        page = browser.new_page(viewport={"width": 640, "height": 400})
        try:
            page.goto(url)
            page.wait_for_function("grainfall.error || grainfall.framesDrawn > 0",
                                   timeout=180_000)  # fmt: skip
            if page.evaluate("grainfall.mode") != "webgpu":
                return f"page: not run ({page.evaluate('grainfall.error')})"
            r = page.evaluate(PAGE_TIMING, seconds)
        finally:
            page.close()
            server.stop_thread()
            browser.close()
    blocks, passes = r["blocks"], r["passes"]
    return (
        f"page (WebGPU on SwiftShader), bowl {n}^3, {r['steps']} steps from the start: block "
        f"steps {blocks / 1e3:.2f} s, passes {passes / 1e3:.2f} s: {blocks / (blocks + passes):.2f}"
        f" ({1e3 * r['steps'] / r['elapsed']:.1f} steps/s, each part waited for)"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--backends", nargs="+", default=None, help="(every one present)")
    parser.add_argument("--sizes", type=int, nargs="+", default=[96, 128])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--gpu-steps", type=int, default=200, help="steps on a GPU backend")
    parser.add_argument("--layers-sizes", type=int, nargs="+", default=[64, 128])
    parser.add_argument("--page-size", type=int, default=128)
    parser.add_argument("--no-page", action="store_true")
    args = parser.parse_args()
    present = [b for b in backends.available() if b != "reference"]
    chosen = args.backends or present
    print(f"grainfall {grainfall.__version__}; backends {', '.join(chosen)}\n")
    print("1. the passes' cost: block steps / (block steps + passes), one run from step 0;")
    print("   bytes between host and device per step after the first pass: cells (what the")
    print("   sources' regions allow) and control; steps/s with the default rules (each part")
    print("   waited for on a GPU) and with the block rules alone (the paper's rules)\n")
    header = (f"   {'backend':<8}{'scene':<11}{'n':>4}{'steps':>6}{'blocks s':>10}"
              f"{'passes s':>10}{'ratio':>7}{'cells B/step':>18}{'control B/step':>16}"
              f"{'steps/s':>9}{'paper steps/s':>15}")  # fmt: skip
    print(header)
    for backend in chosen:
        steps = args.steps if backend == "cpu" else args.gpu_steps
        for n in args.sizes:
            for name in sorted(scenes.BUILTIN):
                r = split(name, n, steps, backend)
                paper = block_rules_alone(name, n, steps, backend)
                ratio = r["blocks"] / max(1e-12, r["blocks"] + r["passes"])
                cells = f"{r['cells_per_step']:.0f} ({r['allowed_per_step']:.0f})"
                print(f"   {backend:<8}{name:<11}{n:>4}{steps:>6}{r['blocks']:>10.3f}"
                      f"{r['passes']:>10.3f}{ratio:>7.2f}{cells:>18}{r['control_per_step']:>16.0f}"
                      f"{r['steps_per_s']:>9.1f}{paper:>15.1f}")  # fmt: skip
    print("\n2. the sorted `layers` asleep: cpu, steps/s sparse / dense")
    for n in args.layers_sizes:
        sparse, dense, t = sorted_layers(n)
        print(f"   {n}^3 (asleep at step {t}): {sparse:.0f} / {dense:.1f} = {sparse / dense:.0f}x")
    if not args.no_page:
        print("\n3. " + page_split(args.page_size, seconds=8.0))


if __name__ == "__main__":
    np.seterr(all="ignore")
    main()
