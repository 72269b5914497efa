"""Draining a tank through a hole in its floor: outflow against head (Torricelli).

A tank of water with a square hole in its floor; what falls through is removed by a drain in
the hole. Torricelli's law gives an outflow speed ``sqrt(2 g h)``, so the rate grows as the
square root of the head ``h``. In the model gravity alone passes at most half a cell per step
per column through any plane; the levelling pass adds what pressure pushes through the
opening, with a probability that grows as ``sqrt(h)``. With the gravity part (half a cell per
step per cell of the hole) subtracted, the fitted exponent of ``rate - gravity ~ h**p`` is
compared with 1/2.
"""

from __future__ import annotations

import numpy as np

from ..materials import default
from ..simulation import Simulation
from ..sources import Source
from .result import Result

SOLID, WATER = default().id("solid"), default().id("water")


def tank(width: int = 16, depth: int = 32, hole: int = 2, floor: int = 4):
    """A ``(floor + depth + 4, width, width)`` grid: a solid floor at ``z = floor`` with a
    ``hole x hole`` opening in the middle, water ``depth`` deep above it, and a drain that
    empties the opening and everything under it. Returns the grid and the drain."""
    cells = np.zeros((floor + depth + 4, width, width), np.uint8)
    cells[floor] = SOLID
    lo = width // 2 - hole // 2
    opening = (slice(0, floor + 1), slice(lo, lo + hole), slice(lo, lo + hole))
    cells[opening] = 0
    cells[floor + 1 : floor + 1 + depth] = WATER
    drain = Source("drain", WATER, opening, np.ones((floor + 1, hole, hole), bool))
    return cells, drain


def outflow(width=16, depth=32, hole=2, floor=4, window=200, backend="auto", seed=0):
    """Mean head (cells of water above the floor) and outflow (cells per step) over windows
    of ``window`` steps until the tank holds less than one layer."""
    cells, drain = tank(width, depth, hole, floor)
    sim = Simulation(cells, backend=backend, seed=seed, sources=[drain])
    area = width * width
    water = int(((cells[floor + 1 :] & 7) == WATER).sum())
    heads, rates = [], []
    while water > area:
        sim.step(window)
        now = int(((sim.cells[floor + 1 :] & 7) == WATER).sum())
        heads.append((water + now) / 2 / area)
        rates.append((water - now) / window)
        water = now
    return np.array(heads), np.array(rates)


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    heads, rates = outflow(depth=32, hole=2, backend=backend)  # cheap: quick too
    keep = heads >= 2  # under two layers of head, the film flows to the hole: not Torricelli
    hole = 2
    gravity = hole * hole / 2  # the lattice passes at most half a cell per column per step
    h, q = heads[keep], rates[keep]
    pushed = q - gravity
    exponent = float(np.polyfit(np.log(h), np.log(np.maximum(pushed, 1e-3)), 1)[0])

    def plot(ax):
        ax.plot(heads, rates, "o", label="measured")
        ax.axhline(gravity, ls="--", c="gray", label="gravity alone")
        ax.set_xlabel("head above the floor (cells)")
        ax.set_ylabel("outflow (cells per step)")
        ax.legend()

    return Result(
        "torricelli",
        float(exponent),
        "exponent of (rate - gravity part) ~ head^p",
        0.5,
        0.25,
        "Torricelli's law: outflow speed sqrt(2 g h)",
        note=(
            f"outflow {q[-1]:.2f} cells/step at head {h[-1]:.1f}, {q[0]:.2f} at {h[0]:.1f}; "
            f"gravity alone passes {gravity:.2f}: fall speed is capped at 1 cell per step"
        ),
        plot=plot,
        data={"head": heads.tolist(), "rate": rates.tolist(), "gravity": gravity},
    )
