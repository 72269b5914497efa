"""Exact conservation: every cell value, tags included, keeps its count over a long mixed run."""

from __future__ import annotations

import numpy as np

from ..scenes import builtin
from .result import Result


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    scene = builtin("layers", 32 if quick else 48)
    cells = scene.cells()
    rng = np.random.default_rng(0)
    cells |= (rng.integers(0, 32, cells.shape, dtype=np.uint8) << 3).astype(np.uint8)
    sim = scene.simulation(backend=backend)
    sim.cells = cells
    before = np.bincount(cells.ravel(), minlength=256)
    steps, worst = [], []
    for _ in range(10):
        sim.step(100 if quick else 400)
        now = np.bincount(sim.cells.ravel(), minlength=256)
        steps.append(sim.t)
        worst.append(int(np.abs(now - before).max()))

    def plot(ax):
        ax.plot(steps, worst, "o-")
        ax.set_xlabel("step")
        ax.set_ylabel("largest change of a cell value's count")

    return Result(
        "conservation",
        float(max(worst)),
        "cells gained or lost",
        0.0,
        0.0,
        "mass conservation: cells only move (every transition is a permutation)",
        note=f"{len(before.nonzero()[0])} distinct cell values over {steps[-1]} steps",
        plot=plot,
        data={"steps": steps, "worst": worst},
    )
