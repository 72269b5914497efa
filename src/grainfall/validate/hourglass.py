"""Hourglass: the built-in scene's emptying time and how steady its flow stays.

A real hourglass runs at a constant rate until nearly empty (Beverloo; the Janssen effect
makes the rate independent of the sand above), which is what makes it a clock.
"""

from __future__ import annotations

import numpy as np

from ..scenes import builtin
from .result import Result


def emptying(n: int = 48, window: int = 50, backend: str = "auto", seed: int = 0):
    """Steps and grains left in the upper chamber of ``hourglass(n)``, every ``window`` steps,
    until it holds under 2 percent of its start."""
    scene = builtin("hourglass", n)
    sim = scene.simulation(backend=backend, seed=seed)
    sand = scene.materials.id("sand")
    upper = slice(n // 2, None)
    start = left = int(((sim.cells[upper] & 7) == sand).sum())
    steps, grains = [0], [left]
    while left > 0.02 * start and sim.t < 200 * n:
        sim.step(window)
        left = int(((sim.cells[upper] & 7) == sand).sum())
        steps.append(sim.t)
        grains.append(left)
    return np.array(steps), np.array(grains)


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    steps, grains = emptying(48 if quick else 64, backend=backend)
    rate = -np.diff(grains) / np.diff(steps)
    full = rate[: max(1, rate.size // 3)].mean()
    late = rate[rate.size // 3 : 2 * rate.size // 3].mean()

    def plot(ax):
        ax.plot(steps, grains)
        ax.set_xlabel("step")
        ax.set_ylabel("grains in the upper chamber")

    return Result(
        "hourglass",
        float(late / full),
        "rate in the middle third / first third",
        1.0,
        0.1,
        "hourglasses run at a constant rate (Beverloo 1961; Janssen 1895)",
        note=f"empties in {steps[-1]} steps; {full:.1f} then {late:.1f} grains per step",
        plot=plot,
        data={"steps": steps.tolist(), "grains": grains.tolist()},
    )
