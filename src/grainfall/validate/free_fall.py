"""Free fall: how far a released grain falls against time.

A real body falls ``g t^2 / 2``: distance grows as time squared. With momentum
(``MaterialTable.momentum``) a falling cell accelerates at ``1 / FALL_AGE_MAX`` cell per step
squared until it moves one cell per step, the lattice's top speed, after ``FALL_AGE_MAX / 2``
cells of fall; the fitted exponent of ``distance ~ t^p`` over that span is reported against 2.
Without momentum a falling cell moves one cell per step from the start (``p = 1``), as the
seed paper's rules do: that is reported beside it.
"""

from __future__ import annotations

import numpy as np

from ..core import FALL_AGE_MAX
from ..materials import MaterialTable, default
from ..simulation import Simulation
from .result import Result

SAND = default().id("sand")
#: The fit starts here, 32 cells above the top speed's 40: a cell moves whole cells, so short
#: falls are rounded hard (the ideal lattice fall, ``t**2 // 160`` cells, fits 2.08 from 4
#: cells and 2.03 from 8).
FIT_FROM = 8


def fall(
    height: int = 60, backend: str = "auto", seed: int = 0, materials: MaterialTable | None = None
) -> tuple[list, list]:
    """Steps and distance fallen by one grain released at rest ``height`` cells above the
    floor, with ``materials`` (the default table with momentum if None)."""
    cells = np.zeros((height + 2, 4, 4), np.uint8)
    cells[height, 1, 1] = SAND
    table = default().with_momentum() if materials is None else materials
    sim = Simulation(cells, table, backend=backend, seed=seed)
    steps, fallen = [], []
    while True:
        sim.step()
        z = int(np.argmax((sim.cells[:, 1, 1] & 7) == SAND))
        steps.append(sim.t)
        fallen.append(height - z)
        if z == 0:
            return steps, fallen


def exponent(steps, fallen, lo: int, hi: int) -> float:
    """The exponent ``p`` of ``distance ~ t^p`` fitted to the points ``lo <= distance <= hi``."""
    t, d = np.asarray(steps, float), np.asarray(fallen, float)
    span = (d >= lo) & (d <= hi)
    return float(np.polyfit(np.log(t[span]), np.log(d[span]), 1)[0])


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    top = FALL_AGE_MAX // 2  # cells of fall at which the top speed is reached
    steps, fallen = fall(top + 20, backend)
    p = exponent(steps, fallen, FIT_FROM, top)
    paper_steps, paper_fallen = fall(top + 20, backend, materials=default())
    paper = exponent(paper_steps, paper_fallen, FIT_FROM, top)
    g = 1 / FALL_AGE_MAX

    def plot(ax):
        ax.plot(steps, fallen, "o", ms=3, label="with momentum")
        ax.plot(paper_steps, paper_fallen, "s", ms=2, label="without (the seed's rules)")
        ideal = [g * s * s / 2 if s <= FALL_AGE_MAX else top + s - FALL_AGE_MAX for s in steps]
        ax.plot(steps, ideal, "--", label=f"g t^2 / 2, g = 1/{FALL_AGE_MAX} cell/step^2")
        ax.set_xlabel("step")
        ax.set_ylabel("distance fallen (cells)")
        ax.legend()

    return Result(
        "free-fall",
        p,
        f"exponent of distance ~ t^p ({FIT_FROM}-{top} cells of fall)",
        2.0,
        0.1,
        "Galileo: d = g t^2 / 2 in a vacuum",
        note=(
            f"with momentum (g = 1/{FALL_AGE_MAX} cell per step squared, up to 1 cell per "
            f"step after {top} cells); without it the exponent is {paper:.2f}: a falling cell "
            "moves one cell per step from the start"
        ),
        plot=plot,
        data={"steps": steps, "fallen": fallen, "without": paper_fallen},
    )
