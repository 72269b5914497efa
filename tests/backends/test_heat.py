"""Heat: energy flows between touching cells and is conserved exactly, materials melt, freeze,
boil and condense, a body at one temperature sleeps, and every backend equals the reference
bit for bit."""

import dataclasses

import numpy as np
import pytest
from lockstep import step_beside_the_reference

from grainfall import Simulation, materials, scenes
from grainfall.core import heat_units
from grainfall.materials import Material, MaterialTable, Reaction

#: The backends whose settled bricks sleep (the others step every block).
SLEEPING = {"cpu", "wgpu"}


def kettle_table(closed: bool = False) -> MaterialTable:
    """The kettle's materials and phase changes, sand (a grain with an angle of repose) and a
    reaction that makes water; ``closed``: the plates not held at their temperatures and no
    reaction, so that nothing gives or takes energy."""
    table = scenes.builtin("kettle").materials.with_material(materials.SAND)
    if closed:
        plates = [dataclasses.replace(m, fixed_temperature=False) for m in table]
        return dataclasses.replace(table, materials=tuple(plates))
    return table.with_reactions(
        Reaction(("ice", "steam"), ("water", "water"), probability=0.3, heat=30)
    )


@pytest.mark.parametrize("seed", [0, 7])
def test_a_random_mix_with_heat_equals_the_reference_bit_for_bit(backend, seed):
    table = kettle_table()
    cells = scenes.random_fill((12, 10, 14), table, seed=seed)
    start = Simulation(cells, table, backend="reference").counts()
    counts = step_beside_the_reference(cells, table, backend, seed, aux=True).counts()
    assert counts["ice"] < start["ice"], "the ice melts"
    assert counts != start and sum(counts.values()) == sum(start.values())


def test_energy_is_conserved_exactly_in_a_closed_box(backend):
    table = kettle_table(closed=True)
    cells = scenes.random_fill((10, 12, 16), table, seed=3)
    sim = Simulation(cells, table, backend=backend)
    energy, start = sim.energy, sim.counts()
    changed = 0
    for _ in range(8):
        sim.step(16)
        assert sim.energy == energy, sim.t
        changed = max(changed, sum(abs(v - start[k]) for k, v in sim.counts().items()))
    assert changed > 50, "phases changed (ice melted, water boiled or froze)"


def reacting_mix(heat: int) -> tuple[np.ndarray, MaterialTable]:
    """A random mix of an acid, a solid it dissolves (``acid + lime -> brine + brine`` with
    ``heat``) and their brine, all holding heat, none changing phase."""
    acid = Material("acid", "liquid", 1200.0, conductivity=0.5, heat_capacity=2)
    lime = Material("lime", "solid", 2200.0, conductivity=0.5)
    brine = Material("brine", "liquid", 1100.0, conductivity=0.5, heat_capacity=2)
    table = MaterialTable((materials.VOID, materials.SOLID, acid, lime, brine)).with_reactions(
        Reaction(("acid", "lime"), ("brine", "brine"), probability=0.5, heat=heat)
    )
    return scenes.random_fill((10, 12, 16), table, seed=5), table


@pytest.mark.parametrize("heat", [0, 6, -6])
def test_a_reaction_gives_each_product_its_heat_and_the_energy_it_replaces(backend, heat):
    cells, table = reacting_mix(heat)
    sims = [Simulation(cells, table, backend=b, seed=2) for b in ("reference", backend)]
    energy, brine = sims[0].energy, sims[0].counts()["brine"]
    for _ in range(4):
        for sim in sims:
            sim.step(16)
        assert np.array_equal(sims[1].cells, sims[0].cells), sims[1].t
        assert np.array_equal(sims[1].aux, sims[0].aux), sims[1].t
        reactions = (sims[1].counts()["brine"] - brine) // 2
        assert sims[1].energy == energy + 2 * heat * reactions, sims[1].t
    assert reactions > 20, "the acid dissolved the lime"


def still_water() -> tuple[np.ndarray, MaterialTable]:
    """A tank 16 x 16 x 16 with water 8 deep at 20 degrees (a table with ice too)."""
    table = MaterialTable(
        (materials.VOID, materials.SOLID, materials.THERMAL_WATER, materials.ICE),
        phase_changes=(materials.MELTING,),
    )
    cells = np.zeros((16, 16, 16), np.uint8)
    cells[:8] = 2
    return cells, table


def test_a_warm_cell_warms_the_water_around_it_and_then_everything_sleeps(backend):
    cells, table = still_water()
    sims = [Simulation(cells, table, backend=b) for b in ("reference", backend)]
    for sim in sims:
        aux = sim.aux
        aux[4:6, 7:9, 7:9] = 2 * heat_units(60.0)  # water's heat capacity is 2
        sim.aux = aux
    energy = sims[0].energy
    for _ in range(12):
        for sim in sims:
            sim.step(40)
        assert np.array_equal(sims[1].aux, sims[0].aux), sims[1].t
    warmed = sims[1].temperature[:8]
    assert np.count_nonzero(warmed > 21) > 40 and warmed.max() < 40, "the heat spread"
    assert sims[1].energy == energy
    if backend in SLEEPING:
        sims[1].step(600)
        assert sims[1].awake_fraction == 0.0, "no heat flows: every brick sleeps"


def test_a_cell_written_anew_starts_at_its_materials_temperature(backend):
    cells, table = still_water()
    sim = Simulation(cells, table, backend=backend)
    sim.step(4)
    region = (slice(10, 12), slice(4, 6), slice(4, 6))
    block = np.full((2, 2, 2), 3, np.uint8)  # ice, over void
    block[0, 0, 0] = 0  # a void cell written unchanged
    sim.set_region(region, block)
    aux = sim.aux[region]
    ice = table.id("ice")
    assert np.all(aux[block == ice] == heat_units(materials.ICE.temperature))
    assert aux[0, 0, 0] == 0
    assert np.nanmax(sim.temperature[region]) == pytest.approx(-20.0)


def hot_tap() -> scenes.Scene:
    """A tank of water at 20 degrees under a tap that pours it at 80, beside a drain."""
    table = still_water()[1]
    tap = scenes.Box("water", lo=(6, 5, 17), hi=(9, 8, 19))
    drain = scenes.Box("water", lo=(0, 0, 0), hi=(2, 12, 2))
    return scenes.Scene(
        (16, 12, 20),
        table,
        shapes=[scenes.Box("water", lo=(0, 0, 0), hi=(16, 12, 6))],
        emitters=[scenes.Flow(tap, "water", every=3, temperature=80.0)],
        drains=[scenes.Flow(drain, "water", every=5)],
    )


def test_an_emitter_pours_at_its_temperature_as_the_reference_does(backend):
    scene = hot_tap()
    sims = [scene.simulation(backend=b, seed=3) for b in ("reference", backend)]
    for _ in range(4):
        for sim in sims:
            sim.step(30)
        assert np.array_equal(sims[1].cells, sims[0].cells), sims[1].t
        assert np.array_equal(sims[1].aux, sims[0].aux), sims[1].t
    assert sims[1].source_totals == sims[0].source_totals
    assert sims[1].source_totals["water"] != 0
    assert np.nanmax(sims[1].temperature) > 60.0, "the tap's water is hot"


def test_the_kettle_boils_and_melts_its_ice():
    scene = scenes.builtin("kettle", 32)
    sim = scene.simulation(backend="cpu")
    start = sim.counts()
    sim.step(1200)
    counts = sim.counts()
    assert counts["ice"] < start["ice"] // 2, "the ice melted"
    assert counts["steam"] > 0, "the water over the plate boiled"
    water = (sim.cells & 7) == scene.materials.id("water")
    assert np.nanmean(sim.temperature[water]) > 40.0, "the water warmed"


def test_a_table_without_heat_has_no_aux_bytes_and_steps_as_before():
    table = kettle_table().without_heat()
    assert not table.has_aux
    cells = scenes.random_fill((8, 8, 8), table, seed=1)
    sims = [Simulation(cells, table, backend=b) for b in ("reference", "cpu")]
    for sim in sims:
        sim.step(20)
    assert sims[1].aux is None and sims[1].temperature is None
    assert np.array_equal(sims[1].cells, sims[0].cells)
