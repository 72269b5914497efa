"""Communicating vessels: water poured into one arm of a U-tube ends at one level in both.

Two chambers joined under a wall; the left one is filled, the right one holds only what the
passage holds. Hydrostatics puts both free surfaces at the same height.
"""

from __future__ import annotations

import numpy as np

from ..materials import default
from ..simulation import Simulation
from .result import Result

SOLID, WATER = default().id("solid"), default().id("water")


def u_tube(width: int = 24, depth: int = 8, height: int = 24, fill: int = 20, gap: int = 3):
    """A ``(height, depth, width)`` grid: a 2-cell wall in the middle from ``z = gap`` up, the
    left chamber filled to ``fill``, the passage under the wall full. Returns the grid and the
    x slices of the two chambers."""
    cells = np.zeros((height, depth, width), np.uint8)
    mid = width // 2
    cells[gap:, :, mid - 1 : mid + 1] = SOLID
    cells[:fill, :, : mid - 1] = WATER
    cells[:gap, :, mid - 1 :] = WATER
    return cells, slice(0, mid - 1), slice(mid + 1, width)


def joined_tanks(width: int = 24, depth: int = 8, height: int = 24, fill: int = 20):
    """Two tanks side by side, joined only by a 1-cell-high pipe along the floor under a wall
    that is 2 cells thick; the left one filled. Returns the grid and the chambers' x slices."""
    cells = np.zeros((height, depth, width), np.uint8)
    mid = width // 2
    cells[:, :, mid - 1 : mid + 1] = SOLID
    cells[0, depth // 2, mid - 1 : mid + 1] = 0  # the pipe: one cell wide
    cells[:fill, :, : mid - 1] = WATER
    return cells, slice(0, mid - 1), slice(mid + 1, width)


def levels(cells: np.ndarray, left: slice, right: slice) -> tuple[float, float]:
    """Mean water column height in the two chambers."""
    height = ((cells & 7) == WATER).sum(axis=0)
    return float(height[:, left].mean()), float(height[:, right].mean())


def settle(cells, left, right, backend="auto", seed=0, steps=4000, every=100):
    """Run ``steps`` steps; return the series of ``(t, left level, right level)``."""
    sim = Simulation(cells, backend=backend, seed=seed)
    series = [(0, *levels(sim.cells, left, right))]
    while sim.t < steps:
        sim.step(every)
        series.append((sim.t, *levels(sim.cells, left, right)))
    return series


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    cells, left, right = u_tube()
    series = settle(cells, left, right, backend, steps=1000 if quick else 4000)
    t, hl, hr = zip(*series, strict=True)
    difference = hl[-1] - hr[-1]

    def plot(ax):
        ax.plot(t, hl, label="poured arm")
        ax.plot(t, hr, label="other arm")
        ax.set_xlabel("step")
        ax.set_ylabel("mean water level (cells)")
        ax.legend()

    return Result(
        "u-tube",
        difference,
        "cells (level difference)",
        0.0,
        1.0,
        "hydrostatics: connected vessels share one free-surface height (Stevin's law)",
        note=f"levels {hl[-1]:.2f} and {hr[-1]:.2f} after {t[-1]} steps",
        plot=plot,
        data={"t": list(t), "poured": list(hl), "other": list(hr)},
    )
