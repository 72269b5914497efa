"""The paper's evaluation (its Figures 4.1 and 4.3): steps per second and milliseconds per
step of the bowl scene against grid size, several trials per size, as a table, a CSV file
and a PNG plot with the paper's own figure and a line fit of time per step against cells.
The bowl runs with the paper's rules (:data:`PAPER_RULES`: the default sand topples in the
table, as the paper's does, instead of standing at its angle of repose).
"""

from __future__ import annotations

import csv
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import scenes
from .materials import default
from .simulation import Simulation

#: The paper's result: about 1 million cells at about 105 steps per second (GTX 960M).
PAPER_CELLS, PAPER_STEPS_PER_S = 1.0e6, 105.0
#: The paper's rules: the default materials, every granular one toppling in the table (no
#: angle of repose, so no sliding pass).
PAPER_RULES = default().without_repose()


@dataclass
class Trial:
    n: int
    cells: int
    trial: int
    steps: int
    seconds: float

    @property
    def steps_per_s(self) -> float:
        return self.steps / self.seconds

    @property
    def ms_per_step(self) -> float:
        return 1e3 * self.seconds / self.steps


def measure(n: int, trial: int, backend: str, seconds: float, min_steps: int = 8) -> Trial:
    """Step a fresh bowl of size ``n`` for about ``seconds`` from step 1 (step 0, which may
    compile, is not timed), as the paper counted the steps of its first seconds."""
    sim = Simulation(scenes.bowl(n), PAPER_RULES, backend=backend, seed=trial)
    sim.step(1)
    steps, start = 0, time.perf_counter()
    chunk = 1
    while True:
        sim.step(chunk)
        steps += chunk
        elapsed = time.perf_counter() - start
        if elapsed >= seconds and steps >= min_steps:
            return Trial(n, n**3, trial, steps, elapsed)
        chunk = min(64, chunk * 2)


NS_PER_MS = 1e6  # the fit's slope is in milliseconds per cell


def linear_fit(trials: list[Trial]) -> tuple[float, float, float]:
    """Least-squares ``ms_per_step = a * cells + b``; returns ``(a, b, r_squared)``: ``a`` in
    milliseconds per cell (``a * NS_PER_MS`` nanoseconds), ``b`` in milliseconds."""
    x = np.array([t.cells for t in trials], dtype=np.float64)
    y = np.array([t.ms_per_step for t in trials])
    a, b = np.polyfit(x, y, 1)
    residual = y - (a * x + b)
    total = ((y - y.mean()) ** 2).sum()
    return float(a), float(b), float(1 - (residual**2).sum() / total) if total > 0 else 1.0


def table(trials: list[Trial]) -> str:
    """Mean and spread per size, as aligned text."""
    lines = [f"{'n':>6}{'cells':>12}{'trials':>8}{'steps/s':>12}{'+-':>8}{'ms/step':>10}"]
    for n in sorted({t.n for t in trials}):
        rows = [t for t in trials if t.n == n]
        rate = np.array([t.steps_per_s for t in rows])
        ms = np.mean([t.ms_per_step for t in rows])
        lines.append(
            f"{n:>6}{n**3:>12,}{len(rows):>8}{rate.mean():>12.1f}{rate.std():>8.1f}{ms:>10.3f}"
        )
    return "\n".join(lines)


def write_csv(trials: list[Trial], path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["n", "cells", "trial", "steps", "seconds", "steps_per_s", "ms_per_step"])
        for t in trials:
            writer.writerow(
                [
                    t.n,
                    t.cells,
                    t.trial,
                    t.steps,
                    f"{t.seconds:.6f}",
                    f"{t.steps_per_s:.3f}",
                    f"{t.ms_per_step:.6f}",
                ]
            )
    tmp.replace(path)


def plot(trials: list[Trial], path: Path, backend: str) -> None:
    """Two panels: steps/s against cells (Figure 4.1), ms/step against cells (Figure 4.3)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cells = np.array([t.cells for t in trials])
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.2))
    left.plot(cells, [t.steps_per_s for t in trials], "o", label=f"grainfall ({backend})")
    left.plot([PAPER_CELLS], [PAPER_STEPS_PER_S], "r*", ms=12, label="paper (GTX 960M)")
    left.set(xscale="log", yscale="log", xlabel="cells", ylabel="steps per second")
    left.set_title("Steps per second against grid size")
    right.plot(cells, [t.ms_per_step for t in trials], "o", label=f"grainfall ({backend})")
    a, b, r2 = linear_fit(trials)
    xs = np.linspace(0, cells.max(), 50)
    right.plot(xs, a * xs + b, "-", label=f"fit: {a * NS_PER_MS:.3g} ns/cell, R² = {r2:.3f}")
    right.plot([PAPER_CELLS], [1e3 / PAPER_STEPS_PER_S], "r*", ms=12, label="paper (GTX 960M)")
    right.set(xlabel="cells", ylabel="milliseconds per step")
    right.set_title("Time per step against grid size")
    for ax in (left, right):
        ax.grid(True, alpha=0.3)
        ax.legend()
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
