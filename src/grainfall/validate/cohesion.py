"""Cohesion: a wall of wet sand stands where a wall of dry sand slumps to its angle of repose.

Wet sand holds vertical faces because the water between its grains binds them; a cut in moist
soil stands up to a critical height (Terzaghi: ``4 c / gamma`` for a cohesion ``c``), and a
sandcastle's walls stand, where dry sand runs down to its angle of repose (30-35 degrees).
The model's wet sand (``WET_SAND``: ``Material(..., cohesion=12)``) holds faces 12 cells high.
A wall 16 cells high and 4 thick, across the box, is released in dry sand and in wet sand;
the measurement is the wet wall's height when it has come to rest.
"""

from __future__ import annotations

import numpy as np

from ..materials import WET_SAND, default
from ..simulation import Simulation
from .repose import heightmap
from .result import Result

#: The wall: its height and thickness (cells), and the box's length across it.
HEIGHT, THICKNESS, LENGTH = 16, 4, 40


def wall(material: str, width: int = 8, backend: str = "auto", seed: int = 1) -> np.ndarray:
    """Heights (``(width, LENGTH)``, cells) of a wall of ``material`` (``"sand"`` or
    ``"wet sand"``) :data:`HEIGHT` high and :data:`THICKNESS` thick across a box ``width``
    cells wide, after it has come to rest."""
    table = default().with_material(WET_SAND)
    m = table.id(material)
    cells = np.zeros((HEIGHT + 4, width, LENGTH), np.uint8)
    lo = LENGTH // 2 - THICKNESS // 2
    cells[:HEIGHT, :, lo : lo + THICKNESS] = m
    sim = Simulation(cells, materials=table, backend=backend, seed=seed)
    sim.step(40 * HEIGHT)
    return heightmap(sim.cells, m)


def standing(height: np.ndarray) -> float:
    """A wall's height: the median over its length of each row's highest column."""
    return float(np.median(height.max(axis=1)))


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    width = 4 if quick else 8
    heights = {name: wall(name, width, backend) for name in ("sand", "wet sand")}
    wet, dry = standing(heights["wet sand"]), standing(heights["sand"])

    def plot(ax, heights=heights):
        x = np.arange(LENGTH)
        for name, height in heights.items():
            ax.plot(x, height.mean(axis=0), label=name)
        ax.axhline(HEIGHT, color="grey", linestyle=":", label="released")
        ax.set_xlabel("x (cells)")
        ax.set_ylabel("height (cells)")
        ax.legend()

    return Result(
        "cohesion",
        wet,
        "cells (height of a wet-sand wall at rest)",
        8,
        0,
        "wet sand holds vertical faces (Terzaghi's critical height 4 c / gamma); dry sand "
        "slumps to its angle of repose",
        note=(
            f"a wall {HEIGHT} high and {THICKNESS} thick released; of dry sand it slumps to "
            f"{dry:g} cells; WET_SAND holds faces {WET_SAND.cohesion} cells high"
        ),
        plot=plot,
        data={"wet sand": wet, "sand": dry},
        side="at least",
    )
