"""Torricelli's jet: where water leaving a hole in a tank's side lands.

Water leaves a hole at depth ``h`` under a tank's surface at Torricelli's speed ``sqrt(2 g
h)`` and falls as a projectile from the hole's height ``H`` above the floor, so it lands ``2
sqrt(h H)`` from the wall. Here an emitter keeps the tank full (a steady head), a drain on the
floor outside keeps the landing clear, and the distance from the wall of the stream's water
just above the floor, averaged over the steady jet, is compared with ``2 sqrt(h H)`` (within
15%). The model's ``g`` is that of momentum, which is on.
"""

from __future__ import annotations

import numpy as np

from ..materials import MaterialTable, default
from ..simulation import Simulation
from ..sources import Source
from .result import Result

SOLID, WATER = default().id("solid"), default().id("water")
#: The tank's inner width (x) and the hole's side (y and z), in cells.
TANK, HOLE = 16, 2
#: Cells across the grid (y); the hole is in the middle.
ACROSS = 6


def tank(height: int, head: int, reach: int):
    """A grid with a tank of water ``TANK`` wide against a wall at ``x = TANK`` whose
    ``HOLE x HOLE`` hole's middle is ``height`` cells above the floor outside and ``head``
    under the surface, and ``reach`` cells of floor beyond the wall. Returns ``(cells, wall,
    sources)``: uint8 ``(z, y, x)``, the wall's x, and the tank's emitter and the floor's
    drain."""
    hole = height - HOLE // 2  # the hole's lowest layer
    surface = height + head  # the first layer above the water (the emitter's)
    cells = np.zeros((surface + 3, ACROSS, TANK + 1 + reach), np.uint8)
    cells[: hole - 2, :, :TANK] = SOLID  # the tank's floor, under the hole
    cells[hole - 2 : surface, :, :TANK] = WATER
    cells[:, :, TANK] = SOLID
    lo = ACROSS // 2 - HOLE // 2
    cells[hole : hole + HOLE, lo : lo + HOLE, TANK] = 0
    top = (slice(surface, surface + 1), slice(None), slice(0, TANK))
    floor = (slice(0, 1), slice(None), slice(TANK + 1, None))
    sources = [
        Source("emit", WATER, top, np.ones((1, ACROSS, TANK), bool)),
        Source("drain", WATER, floor, np.ones((1, ACROSS, reach), bool)),
    ]
    return cells, TANK, sources


def landing(
    height: int,
    head: int,
    steps: int,
    backend: str = "auto",
    seed: int = 0,
    materials: MaterialTable | None = None,
) -> tuple[float, np.ndarray]:
    """The mean distance from the wall's outer face of the water in the two layers above the
    outside floor over the second half of ``steps`` (every 4th step), and the histogram of
    those distances, ``(reach,)`` int64; ``materials``: the default table with momentum if
    None."""
    reach = 4 * (height + head)
    cells, wall, sources = tank(height, head, reach)
    table = default().with_momentum() if materials is None else materials
    sim = Simulation(cells, table, backend=backend, seed=seed, sources=sources)
    sim.step(steps // 2)
    seen = np.zeros(reach, np.int64)
    while sim.t < steps:
        sim.step(4)
        low = (sim.cells[1:3, :, wall + 1 :] & 7) == WATER
        seen += low.sum(axis=(0, 1))
    if not seen.any():
        return 0.0, seen
    distance = np.arange(reach) + 0.5  # to the middle of each cell
    return float((seen * distance).sum() / seen.sum()), seen


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    height, head = (12, 12) if quick else (24, 24)
    steps = 400 if quick else 800
    ideal = 2 * float(np.sqrt(head * height))
    lands, seen = landing(height, head, steps, backend)
    paper, paper_seen = landing(height, head, steps, backend, materials=default())

    def plot(ax):
        x = np.arange(len(seen)) + 0.5
        ax.plot(x, seen / max(seen.sum(), 1), "-", label="with momentum")
        ax.plot(x, paper_seen / max(paper_seen.sum(), 1), ":", label="without momentum")
        ax.axvline(ideal, ls="--", c="k", label="2 sqrt(h H)")
        ax.set_xlim(0, 1.5 * ideal)
        ax.set_xlabel("distance from the wall (cells)")
        ax.set_ylabel("share of the water just above the floor")
        ax.legend()

    return Result(
        "torricelli-jet",
        float(lands / ideal),
        "landing distance / 2 sqrt(h H)",
        1.0,
        0.15,
        "Torricelli's law and a projectile's fall: a jet from depth h at height H lands 2 "
        "sqrt(h H) from the wall",
        note=(
            f"h = {head}, H = {height} cells, with momentum; the water lands {lands:.1f} cells "
            f"from the wall ({paper:.1f} without momentum) where Torricelli's jet lands "
            f"{ideal:.1f}: momentum is a fall's speed alone, so water leaves the hole with no "
            "sideways speed; with momentum it heaps outside the hole while its cells gather "
            "speed, and the levelling pass spreads it over that heap, without it the water "
            "runs down the wall"
        ),
        plot=plot,
        data={"height": height, "head": head, "landing": lands, "without": paper},
    )
