"""Dam break: the surge front of a collapsing water column against Martin and Moyce (1952).

A column of water ``a`` wide and ``2 a`` high (their ``n^2 = 2``) stands at one end of a
channel; released at rest, it collapses and its front runs along the floor. Martin and Moyce
measured the front's distance ``x`` from the far wall of the column against time, as ``Z = x /
a`` against ``T = t sqrt(2 g / a)``: the same curve at every size. The model's ``g`` is the fall
of momentum (``1 / FALL_AGE_MAX`` cell per step squared), so the column collapses with
momentum on; the largest relative departure of the model's ``Z`` from theirs at their times
over the first three column widths of run (``Z`` up to 4) is compared with 15%.
"""

from __future__ import annotations

import numpy as np

from ..core import FALL_AGE_MAX, LEVEL_EVERY
from ..materials import MaterialTable, default
from ..simulation import Simulation
from .result import Result

WATER = default().id("water")
#: Martin and Moyce (1952), their figure 3, ``n^2 = 2``, ``a = 2.25`` in: ``(T, Z)`` of the
#: front over its first three column widths (``T = t sqrt(2 g / a)``, ``Z = x / a``).
MARTIN_MOYCE = np.array(
    [(0.0, 1.0), (0.83, 1.22), (1.22, 1.47), (2.0, 2.29), (2.55, 3.0), (3.35, 4.13)]
)
#: Cells across the channel (its walls hold the flow in two dimensions, as their tank did).
CHANNEL = 6


def column(width: int) -> np.ndarray:
    """A ``(2 width + 4, CHANNEL, 5 width)`` channel with water ``2 width`` high over ``x <
    width``: uint8 material ids, z up."""
    cells = np.zeros((2 * width + 4, CHANNEL, 5 * width), np.uint8)
    cells[: 2 * width, :, :width] = WATER
    return cells


def front(cells: np.ndarray) -> float:
    """The front's distance from the column's far wall (x = 0), in cells: the median over the
    channel's rows of the farthest water on the floor, counted to its cell's far face."""
    on_floor = (cells[0] & 7) == WATER  # (y, x)
    reach = [np.flatnonzero(row).max() + 1 if row.any() else 0 for row in on_floor]
    return float(np.median(reach))


def surge(
    width: int, backend: str = "auto", seed: int = 0, materials: MaterialTable | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """``(T, Z)`` of the collapse of a column ``width`` wide (:func:`column`), after every
    levelling pass until the front has run three widths or for ``T`` up to 12; ``materials``:
    the default table with momentum if None."""
    table = default().with_momentum() if materials is None else materials
    sim = Simulation(column(width), table, backend=backend, seed=seed)
    scale = np.sqrt(2 / FALL_AGE_MAX / width)  # T per step
    times, fronts = [0.0], [1.0]
    while fronts[-1] < 4 and times[-1] < 12:
        sim.step(LEVEL_EVERY)
        times.append(sim.t * scale)
        fronts.append(front(sim.cells) / width)
    return np.array(times), np.array(fronts)


def departure(times: np.ndarray, fronts: np.ndarray) -> float:
    """The largest ``|Z / Z_ref - 1|`` at Martin and Moyce's times (the model's ``Z``
    interpolated; past its last time, its last ``Z``)."""
    t_ref, z_ref = MARTIN_MOYCE.T
    return float(np.max(np.abs(np.interp(t_ref, times, fronts) / z_ref - 1)))


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    widths = [16] if quick else [8, 16]  # a front at 1.4 sqrt(2 g a) passes 1 cell
    # per step, the lattice's top speed, past a = 20
    runs = {w: surge(w, backend) for w in widths}
    paper = surge(widths[-1], backend, materials=default())
    times, fronts = runs[widths[-1]]
    worst = departure(times, fronts)

    def speed(t: np.ndarray, z: np.ndarray, width: int) -> float:
        """Cells per step over the last half of the run."""
        steps = t * np.sqrt(FALL_AGE_MAX * width / 2)
        half = len(t) // 2
        return float((z[-1] - z[half]) * width / (steps[-1] - steps[half]))

    def plot(ax):
        for w, (t, z) in runs.items():
            ax.plot(t, z, "-", label=f"with momentum, a = {w}")
        ax.plot(*paper, ":", label=f"without momentum, a = {widths[-1]}")
        ax.plot(*MARTIN_MOYCE.T, "ko", label="Martin and Moyce (1952), n^2 = 2")
        ax.set_xlabel("T = t sqrt(2 g / a)")
        ax.set_ylabel("Z = front / a")
        ax.set_xlim(0, 6)
        ax.set_ylim(1, 4.5)
        ax.legend()

    paces = ", ".join(f"{speed(t, z, w):.2f} at a = {w}" for w, (t, z) in runs.items())
    ideal = 1.4 * np.sqrt(2 * widths[-1] / FALL_AGE_MAX)
    return Result(
        "dam-break",
        worst,
        f"largest relative departure of the front, Z = 1-4 (a = {widths[-1]})",
        0.0,
        0.15,
        "the collapse of a water column, n^2 = 2: the front Z = x / a against T = t sqrt(2 g "
        "/ a) (Martin and Moyce, Phil. Trans. R. Soc. A 244, 1952)",
        note=(
            f"with momentum (g = 1/{FALL_AGE_MAX} cell per step squared), a channel "
            f"{CHANNEL} cells across; the front reaches Z = {fronts[-1]:.2f} at T = "
            f"{times[-1]:.2f} and runs at {paces} cells per step, where theirs runs at about "
            f"{ideal:.2f} (dZ/dT = 1.4) at a = {widths[-1]} (past a = 20, faster than the "
            "lattice's top speed of 1 cell per step): a liquid keeps no sideways speed, "
            "so the front moves at the levelling pass's pace, whatever the head behind it"
        ),
        plot=plot,
        data={
            "widths": widths,
            "T": {w: t.tolist() for w, (t, z) in runs.items()},
            "Z": {w: z.tolist() for w, (t, z) in runs.items()},
        },
    )
