"""What heat costs: steps per second of scenes with heat against the same scenes without it,
on each backend present.

* ``kettle``: the built-in kettle as it is, against its table ``without_heat()`` (then nothing
  warms, melts or boils: its water rests and sleeps, so this is a scene at work against one
  at rest);
* ``layers+heat`` and ``dam-break+heat``: the built-in scenes with every material but the
  boundary given a conductivity (and random energies: :func:`uneven_warmth`), against the
  same scenes as they are: no phase changes, so the cells move exactly alike and the ratio
  is what conduction and its aux bytes cost on the same cells;
* ``layers+even`` and ``dam-break+even``: the same at one temperature (every cell at its
  material's, 20 degrees): no heat flows, so the ratio is what the aux bytes cost alone.

Each pair runs from step 0 for the same steps, alternately (without, with, without, with); a
ratio of the medians below 1 is what heat costs. Heat adds one byte per cell (the aux byte
that holds a cell's energy) to the one of the grid.

    python benchmarks/heat.py                          # 64 and 128, steps 0-400
    python benchmarks/heat.py --sizes 64 --steps 200 --repeat 1 --backends cpu
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from grainfall import Simulation, scenes
from grainfall.core import MATERIAL_MASK, SOLID_ID
from momentum import compare  # benchmarks/momentum.py: the same pairs of runs, the same table

#: What a material that holds heat conducts in the scenes given heat here.
CONDUCTIVITY = 0.5


def conducting(scene: scenes.Scene) -> scenes.Scene:
    """``scene`` with every material but the boundary holding heat (no phase changes)."""
    table = scene.materials
    warm = tuple(
        m if i == SOLID_ID else dataclasses.replace(m, conductivity=CONDUCTIVITY)
        for i, m in enumerate(table)
    )
    return dataclasses.replace(scene, materials=dataclasses.replace(table, materials=warm))


def warmth(name: str, sim: Simulation) -> None:
    """Random energies (:func:`uneven_warmth`) for the scenes named ``...+heat``."""
    if name.endswith("+heat"):
        uneven_warmth(sim)


def uneven_warmth(sim: Simulation) -> None:
    """Give the cells that hold heat in ``sim`` random energies of 25 to 50 units (0 to 100
    degrees at a heat capacity of 1; in a table with phase changes, none: they start at
    their materials' temperatures)."""
    heat = sim.rules.heat
    if heat is None or sim.materials.phase_changes:
        return
    held = heat.conducts[sim.cells & MATERIAL_MASK]
    aux = sim.aux
    aux[held] = np.random.default_rng(0).integers(25, 51, size=int(held.sum()), dtype=np.uint8)
    sim.aux = aux


def pair(name: str, n: int) -> Callable[[bool], scenes.Scene]:
    """The scene ``name`` at size ``n`` with heat (``on``) or without."""

    def scene(on: bool) -> scenes.Scene:
        if name == "kettle":
            kettle = scenes.builtin("kettle", n)
            if on:
                return kettle
            return dataclasses.replace(kettle, materials=kettle.materials.without_heat())
        plain = scenes.builtin(name.split("+")[0], n)
        return conducting(plain) if on else plain

    return scene


def main() -> None:
    compare(
        __doc__.splitlines()[0],
        ("kettle", "layers+heat", "dam-break+heat", "layers+even", "dam-break+even"), pair,
        [64, 128], 400, note="heat adds 1 byte per cell (the aux bytes) to the 1 of the grid",
        prepare=warmth,
    )  # fmt: skip


if __name__ == "__main__":
    main()
