"""Rendering and video encoding times, measured in one run.

    python benchmarks/render.py

Targets on 2 cores: a 128^3 bowl frame at 640x480 in at most 0.3 s, a 256^3 frame in at
most 1 s; encoding a video no slower than rendering its frames (encoding runs in ffmpeg's
own process, beside the renderer).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from grainfall import Simulation, render, scenes


def best_render_seconds(cells, repeats: int = 5) -> float:
    render.image(cells)  # compiles on first use
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        render.image(cells)
        best = min(best, time.perf_counter() - start)
    return best


def main() -> None:
    for n, steps in ((128, 300), (256, 300)):
        sim = Simulation(scenes.bowl(n))
        sim.step(steps)
        seconds = best_render_seconds(sim.cells)
        print(f"bowl {n}^3 at step {steps}, 640x480: {seconds:.3f} s per frame")

    sim = Simulation(scenes.bowl(128))
    frames = []
    for _ in range(24):
        sim.step(25)
        frames.append(sim.cells)
    start = time.perf_counter()
    images = [render.image(c) for c in frames]
    rendering = time.perf_counter() - start
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        render.save_video(iter(images), Path(tmp) / "v.mp4")
        encoding = time.perf_counter() - start
        start = time.perf_counter()
        render.save_video((render.image(c) for c in frames), Path(tmp) / "w.mp4")
        both = time.perf_counter() - start
    print(
        f"24 frames at 640x480: rendering {rendering:.2f} s, encoding alone {encoding:.2f} s "
        f"(ratio {encoding / rendering:.2f}), rendering and encoding together {both:.2f} s"
    )


if __name__ == "__main__":
    main()
