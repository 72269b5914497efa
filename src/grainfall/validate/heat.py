"""Heat: energy conserved exactly, conduction along a bar against the heat equation, and a
freezing front against the Stefan solution.

Heat moves between touching cells in the block steps (:data:`grainfall.core.HEAT_SALT`):
a pair of cells of one material of conductivity ``r`` along an axis lies in one block in half
the steps (as the partition offsets cycle), that block draws the pair's axis in a third of
them, and then the pair evens out a share ``r / 2`` of its temperature difference, the random
rounding unbiased; so heat diffuses with ``D`` a little above ``r / 12`` cells squared per
step (a pair that lies in one block two steps running evens out again what it just evened
out), which :func:`diffusivity` computes from the offsets, not from a fit.

* **energy**: a closed box of the kettle's materials (its plates not held at their
  temperatures) melts, boils, condenses and freezes; ``sum(e + base[m])`` over its cells
  (``Heat.energy``) must not change at all.
* **conduction**: a bar 64 cells long, 4 x 4 across, at -100 degrees, its end held at 900
  degrees by a plate of the same conductivity; the temperature midway along it when the
  heat equation (a semi-infinite bar held at its end, ``erfc``, with the image of the far end
  that does not conduct) puts it halfway between the two, against that.
* **stefan**: water at 0 degrees over a plate held at -100 degrees freezes from the plate
  up; the depth of the ice against the one-phase Stefan solution ``s = 2 lambda sqrt(D t)``,
  ``lambda exp(lambda**2) erf(lambda) = St / sqrt(pi)``, ``St = c (T_m - T_plate) / L``.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
from scipy.optimize import brentq
from scipy.special import erf, erfc

from ..core import heat_units, offset
from ..materials import ICE, MELTING, THERMAL_WATER, VOID, Kind, Material, MaterialTable
from ..materials import SOLID as BOUNDARY
from ..scenes import builtin, random_fill
from ..simulation import Simulation
from .result import Result

#: The bar: its material's conductivity, length (cells) and cross-section.
BAR_CONDUCTIVITY, BAR_LENGTH, BAR_SIDE = 0.25, 64, 4
#: The bar's start and its hot end, degrees Celsius.
BAR_COLD, BAR_HOT = -100.0, 900.0
#: The plate under the freezing water, degrees Celsius.
STEFAN_PLATE = -100.0


@functools.cache
def diffusivity(conductivity: float) -> float:
    """The model's thermal diffusivity, cells squared per step, of a material of
    ``conductivity``: the variance growth of heat released in one cell of a line of cells that
    pass on, in each step, a share ``conductivity / 6`` of their difference across each pair
    of a block (the exchange's expectation: a share ``conductivity / 2`` along the block's
    axis, one of three; on the partition offsets of :data:`grainfall.core.OFFSETS`)."""
    steps, n = 12000, 801
    heat = np.zeros(n)
    heat[n // 2] = 1.0
    share = conductivity / 6
    for t in range(steps):
        first = offset(t)[2]  # a block's cells 2 j - ox and 2 j - ox + 1: pairs from ox
        left = np.arange(first, n - 1, 2)
        flow = share * (heat[left] - heat[left + 1])
        heat[left] -= flow
        heat[left + 1] += flow
    x = np.arange(n) - n // 2
    return float((heat * x * x).sum() / (2 * steps))


def closed_box(quick: bool = False, backend: str = "auto") -> tuple[list[int], list[int], dict]:
    """Steps, energies and the largest change of a material's count of a closed box of the
    kettle's materials (no material held at its temperature)."""
    table = builtin("kettle").materials
    table = dataclasses.replace(
        table,
        materials=tuple(dataclasses.replace(m, fixed_temperature=False) for m in table),
    )
    cells = random_fill((16, 16, 24) if quick else (24, 24, 32), table, seed=5)
    sim = Simulation(cells, table, backend=backend, seed=5)
    start = sim.counts()
    steps, energies, changed = [0], [sim.energy], 0
    for _ in range(8):
        sim.step(50 if quick else 200)
        steps.append(sim.t)
        energies.append(sim.energy)
        changed = max(changed, sum(abs(v - start[k]) for k, v in sim.counts().items()) // 2)
    return steps, energies, {"cells changed phase": changed}


def bar(steps: int, backend: str = "auto", seed: int = 0) -> np.ndarray:
    """The temperature along the bar (module docstring), degrees Celsius by cell from the
    plate, after ``steps``: ``float64``, ``(BAR_LENGTH,)``."""
    metal = Material("metal", Kind.SOLID, 8000.0, conductivity=BAR_CONDUCTIVITY,
                     temperature=BAR_COLD)  # fmt: skip
    plate = dataclasses.replace(metal, name="plate", temperature=BAR_HOT, fixed_temperature=True)
    table = MaterialTable((VOID, BOUNDARY, metal, plate))
    cells = np.full((BAR_SIDE, BAR_SIDE, BAR_LENGTH + 1), table.id("metal"), np.uint8)
    cells[:, :, 0] = table.id("plate")
    sim = Simulation(cells, table, backend=backend, seed=seed)
    sim.step(steps)
    return sim.temperature[:, :, 1:].mean(axis=(0, 1))


def bar_equation(x: np.ndarray, steps: float) -> np.ndarray:
    """The heat equation's temperature along the bar at cells ``x`` (their distance from the
    plate's centre), after ``steps``."""
    spread = 2 * math.sqrt(diffusivity(BAR_CONDUCTIVITY) * steps)
    far = 2 * (BAR_LENGTH + 0.5)  # the image of the plate in the end that does not conduct
    share = erfc(x / spread) + erfc((far - x) / spread)
    return BAR_COLD + (BAR_HOT - BAR_COLD) * share


def halfway_steps() -> int:
    """The step at which the heat equation puts the bar's middle halfway between its start
    and its hot end (``erfc(u) = 1/2``, ``u = 0.4769``)."""
    middle = BAR_LENGTH / 2
    return round((middle / (2 * 0.476936)) ** 2 / diffusivity(BAR_CONDUCTIVITY))


def stefan_lambda(stefan_number: float) -> float:
    """``lambda`` of the one-phase Stefan solution for a Stefan number."""
    return brentq(lambda u: u * math.exp(u * u) * erf(u) - stefan_number / math.sqrt(math.pi),
                  1e-9, 5.0)  # fmt: skip


def freezing(steps: int, every: int, backend: str = "auto", seed: int = 0):
    """Steps and depth of ice (cells, from the plate's centre: the ice's mean thickness plus
    half a cell) of water at 0 degrees, 12 x 12 across and 48 deep, over a plate held at
    :data:`STEFAN_PLATE`."""
    plate = dataclasses.replace(ICE, name="plate", temperature=STEFAN_PLATE, fixed_temperature=True)
    water = dataclasses.replace(THERMAL_WATER, temperature=0.0)
    table = MaterialTable((VOID, BOUNDARY, water, ICE, plate), phase_changes=(MELTING,))
    cells = np.full((49, 12, 12), table.id("water"), np.uint8)
    cells[0] = table.id("plate")
    sim = Simulation(cells, table, backend=backend, seed=seed)
    ice = table.id("ice")
    times, depths = [], []
    while sim.t < steps:
        sim.step(every)
        times.append(sim.t)
        depths.append(float(np.count_nonzero((sim.cells & 7) == ice)) / 144 + 0.5)
    return times, depths


def stefan_depth(steps: np.ndarray) -> np.ndarray:
    """The Stefan solution's depth of ice after ``steps`` (module docstring)."""
    capacity, latent = ICE.heat_capacity, MELTING.latent
    units = heat_units(MELTING.temperature) - heat_units(STEFAN_PLATE)
    lam = stefan_lambda(capacity * units / latent)
    return 2 * lam * np.sqrt(diffusivity(ICE.conductivity) * np.asarray(steps, float))


def experiment(quick: bool = False, backend: str = "auto") -> list[Result]:
    steps, energies, changed = closed_box(quick, backend)
    drift = float(max(abs(e - energies[0]) for e in energies))

    def plot_energy(ax):
        ax.plot(steps, energies, "o-")
        ax.set_xlabel("step")
        ax.set_ylabel("energy (units)")

    energy = Result(
        "energy",
        drift,
        "energy units gained or lost",
        0.0,
        0.0,
        "conservation of energy: heat only moves between cells, and a phase change keeps "
        "its cell's energy, latent heat included",
        note=f"a closed box over {steps[-1]} steps; {changed['cells changed phase']} cells "
        "changed phase",
        plot=plot_energy,
        data={"steps": steps, "energy": [int(e) for e in energies], **changed},
    )

    t_half = halfway_steps()
    profile = bar(t_half, backend)
    x = np.arange(1, BAR_LENGTH + 1, dtype=float)  # from the plate's centre
    expected = bar_equation(x, t_half)
    middle = BAR_LENGTH // 2 - 1  # the cell at x = BAR_LENGTH / 2
    span = BAR_HOT - BAR_COLD
    error = (profile[middle] - expected[middle]) / span

    def plot_bar(ax):
        ax.plot(x, profile, ".", label="model")
        ax.plot(x, expected, "-", label="heat equation")
        ax.set_xlabel("distance from the held end (cells)")
        ax.set_ylabel("temperature (C)")
        ax.legend()

    conduction = Result(
        "conduction",
        float(error),
        "midpoint temperature error (share of the bar's range)",
        0.0,
        0.05,
        "the 1D heat equation, a bar held at one end: T = T0 + (T1 - T0) erfc(x / 2 sqrt(D t))",
        note=f"D = {diffusivity(BAR_CONDUCTIVITY):.4f} cells^2/step; at step {t_half} the "
        f"middle is at {profile[middle]:.1f} C, the equation says {expected[middle]:.1f} C",
        plot=plot_bar,
        data={"step": t_half, "model": profile.tolist(), "equation": expected.tolist()},
    )

    total = 3000 if quick else 12000
    times, depths = freezing(total, total // 24, backend)
    predicted = stefan_depth(times)
    ratio = float(depths[-1] / predicted[-1])
    fit = float(np.polyfit(np.log(times[4:]), np.log(depths[4:]), 1)[0])

    def plot_stefan(ax):
        ax.plot(times, depths, "o", label="model")
        ax.plot(times, predicted, "-", label="Stefan")
        ax.set_xlabel("step")
        ax.set_ylabel("depth of ice (cells)")
        ax.legend()

    stefan = Result(
        "stefan",
        ratio,
        "depth of ice / the Stefan solution's",
        1.0,
        0.1,
        "the one-phase Stefan problem (Neumann): the front of ice grows as 2 lambda sqrt(D t)",
        note=f"water at 0 C over a plate at {STEFAN_PLATE:g} C, {times[-1]} steps: ice "
        f"{depths[-1]:.1f} cells deep; depth ~ t^{fit:.2f} (Stefan: t^0.5)",
        plot=plot_stefan,
        data={"steps": times, "depth": depths, "stefan": predicted.tolist(), "exponent": fit},
    )
    return [energy, conduction, stefan]
