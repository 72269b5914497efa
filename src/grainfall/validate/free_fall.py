"""Free fall: how far a released grain falls against time.

A real body falls ``g t^2 / 2``: distance grows as time squared. The lattice moves a falling
cell exactly one cell per step, so distance grows linearly; the fitted exponent of
``distance ~ t^p`` is reported against 2.
"""

from __future__ import annotations

import numpy as np

from ..materials import default
from ..simulation import Simulation
from .result import Result

SAND = default().id("sand")


def fall(height: int = 40, backend: str = "auto", seed: int = 0) -> tuple[list, list]:
    """Steps and distance fallen by one grain released ``height`` cells above the floor."""
    cells = np.zeros((height + 2, 4, 4), np.uint8)
    cells[height, 1, 1] = SAND
    sim = Simulation(cells, backend=backend, seed=seed)
    steps, fallen = [], []
    while True:
        sim.step()
        z = int(np.argmax((sim.cells[:, 1, 1] & 7) == SAND))
        steps.append(sim.t)
        fallen.append(height - z)
        if z == 0:
            return steps, fallen


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    steps, fallen = fall(40 if quick else 120, backend)
    half = len(steps) // 2  # from mid-fall: the first steps may find the grain mid-block
    t, d = np.array(steps[half:]), np.array(fallen[half:])
    exponent = float(np.polyfit(np.log(t), np.log(d), 1)[0])
    speed = (d[-1] - d[0]) / (t[-1] - t[0])

    def plot(ax):
        ax.plot(steps, fallen, "o", ms=3, label="measured")
        ax.plot(steps, [s * s * fallen[-1] / steps[-1] ** 2 for s in steps], "--", label="t^2")
        ax.set_xlabel("step")
        ax.set_ylabel("distance fallen (cells)")
        ax.legend()

    return Result(
        "free-fall",
        exponent,
        "exponent of distance ~ t^p",
        2.0,
        0.1,
        "Galileo: d = g t^2 / 2 in a vacuum",
        note=(
            f"the model cannot accelerate: a falling cell moves exactly {speed:.2f} cell per "
            "step (the block rules move a cell at most one cell per step)"
        ),
        plot=plot,
        data={"steps": steps, "fallen": fallen},
    )
