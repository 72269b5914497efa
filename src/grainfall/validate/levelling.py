"""Water levelling time against the width of the tank.

A column of water over a quarter of an ``L x L`` floor is released; the time until its
surface is level within one cell everywhere is measured for several ``L``. Real water levels a
tank in the time a wave takes to cross it, so the time grows linearly with ``L``: the fitted
exponent of ``steps ~ L**p`` must be at most 1.2 (diffusion would give 2).
"""

from __future__ import annotations

import numpy as np

from ..core import LEVEL_EVERY
from ..materials import default
from ..simulation import Simulation
from .result import Result

WATER = default().id("water")


def column_tank(width: int, depth: int = 16) -> np.ndarray:
    """A ``(depth + 4, width, width)`` tank with water ``depth`` deep over ``x, y < width/2``."""
    cells = np.zeros((depth + 4, width, width), np.uint8)
    cells[:depth, : width // 2, : width // 2] = WATER
    return cells


def surface_range(cells: np.ndarray, material: int = WATER) -> int:
    """Largest minus smallest column height of ``material`` (cells per (y, x) column)."""
    height = ((cells & 7) == material).sum(axis=0)
    return int(np.ptp(height))


def steps_to_level(
    cells: np.ndarray, backend: str = "auto", seed: int = 0, max_steps: int = 100_000
) -> int:
    """Steps until every column of water is within one cell of every other (checked after
    each levelling pass); raises ``RuntimeError`` past ``max_steps``."""
    sim = Simulation(cells, backend=backend, seed=seed)
    while surface_range(sim.cells) > 1:
        if sim.t >= max_steps:
            raise RuntimeError(f"water not level after {max_steps} steps")
        sim.step(LEVEL_EVERY)
    return sim.t


def fit_exponent(widths, steps) -> float:
    """``p`` of the least-squares fit ``log steps = p log L + c``."""
    return float(np.polyfit(np.log(widths), np.log(steps), 1)[0])


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    widths = [32, 64, 128] if quick else [32, 64, 128, 256]
    steps = [steps_to_level(column_tank(w), backend) for w in widths]
    exponent = fit_exponent(widths, steps)

    def plot(ax):
        ax.loglog(widths, steps, "o-", label="measured")
        ax.loglog(widths, [steps[0] * w / widths[0] for w in widths], "--", label="linear")
        ax.set_xlabel("tank width L (cells)")
        ax.set_ylabel("steps until level within 1 cell")
        ax.legend()

    return Result(
        "levelling",
        exponent,
        "exponent of steps ~ L^p",
        1.0,
        0.2,
        "shallow-water waves cross a tank at a constant speed sqrt(g h): time ~ L",
        note=", ".join(
            f"L={w}: {s} steps ({s / w:.2f} L)" for w, s in zip(widths, steps, strict=True)
        ),
        plot=plot,
        data={"widths": widths, "steps": steps},
        side="at most",
    )
