"""Physics by observables, on every backend, with tolerances derived from the rules."""

import numpy as np
import pytest

from grainfall import Simulation, materials, scenes
from grainfall.validate import draining, levelling, vessels

from observables import heightmap

VOID, SOLID, WATER, GAS, SAND = range(5)


@pytest.mark.parametrize("height", [5, 6, 13, 20])
def test_free_fall_lands_in_height_steps(backend, height):
    """One cell per step; the first step may find the grain in a block's lower half."""
    cells = np.zeros((height + 3, 4, 5), np.uint8)
    cells[height, 1, 2] = SAND
    sim = Simulation(cells, backend=backend, seed=height)
    while sim.cells[0, 1, 2] != SAND:
        assert sim.t <= height + 1, "the grain fell slower than one cell per step"
        sim.step()
    assert height <= sim.t <= height + 1
    assert np.count_nonzero(sim.cells) == 1  # it fell straight down


def test_the_default_sand_heaps_round_at_the_angle_of_dry_sand(backend):
    n = 30
    cells = np.zeros((40, n, n), np.uint8)
    cells[:36, n // 2 - 2 : n // 2 + 2, n // 2 - 2 : n // 2 + 2] = SAND
    sim = Simulation(cells, backend=backend, seed=1)
    sim.step(1500)
    h = heightmap(sim.cells, SAND)
    ys, xs = np.nonzero(h)
    extent_x, extent_y = np.ptp(xs) + 1, np.ptp(ys) + 1
    assert abs(extent_x - extent_y) <= 0.1 * max(extent_x, extent_y)
    cy, cx = np.average(np.indices(h.shape), axis=(1, 2), weights=h)
    r = np.hypot(*np.meshgrid(np.arange(n) - cx, np.arange(n) - cy, indexing="xy"))
    flank = (h > 0) & (h < h.max())
    angle = np.degrees(np.arctan(-np.polyfit(r[flank], h[flank], 1)[0]))
    # dry sand: 30-35 degrees (the default sand's angle of repose is 33)
    assert 30.0 <= angle <= 35.0


@pytest.mark.parametrize("angle", [30.0, 45.0, 60.0])
def test_a_material_with_an_angle_of_repose_heaps_at_it_and_round(backend, angle):
    """Material(repose=...): a collapsed column stands within 3 degrees of the angle asked
    for, with the same radius along the axes and the diagonals (within 10%)."""
    from grainfall.validate.angles import material_table
    from grainfall.validate.repose import collapse, flank_angles, radii

    height = collapse(material_table(angle), "grains", 40, backend, width=8)
    assert abs(flank_angles(height)["all"] - angle) <= 3.0
    radius = radii(height)
    assert abs(radius["axes"] / radius["diagonals"] - 1) <= 0.1


def test_a_silo_drains_at_a_rate_that_does_not_depend_on_its_fill(backend):
    """While the fill is above 1.5 orifice diameters, the last third of the span drains within
    10% of the first (the walls carry the weight: Janssen; Beverloo's constant rate)."""
    from grainfall.validate import silo

    fills, rates = silo.discharge(radius=10, height=40, orifice=4.0, backend=backend)
    mean, first, last = silo.steady_rate(fills, rates, 4.0)
    assert mean > 1.0  # grains per step: it flows
    assert abs(last / first - 1) <= 0.1


def test_water_levels_out(backend):
    n = 14
    cells = np.zeros((16, n, n), np.uint8)
    cells[:14, :5, :5] = WATER  # 350 cells over 196 columns: 1 or 2 high everywhere
    sim = Simulation(cells, backend=backend, seed=3)
    for _ in range(60):
        sim.step(50)
        h = heightmap(sim.cells, WATER)
        if np.ptp(h) <= 1 and h.min() >= 1:
            break
    assert np.ptp(h) <= 1 and h.min() >= 1, f"not level after {sim.t} steps: {h}"


def test_gas_released_at_the_bottom_ends_at_the_top(backend):
    cells = np.zeros((14, 8, 8), np.uint8)
    cells[:2] = GAS
    cells[:10, 3:5, 3:5] = SOLID  # a pillar to flow around
    sim = Simulation(cells, backend=backend, seed=4)
    sim.step(300)
    gas = (sim.cells & 7) == GAS
    assert gas[-1].all() and gas.sum() == 120 and not gas[:-2].any()


def test_a_film_one_cell_thick_stays_where_it_rests(backend):
    # at rest a fluid is quiet: nothing spreads a level film (so it sleeps); a thicker pool
    # levels to one cell, and a film over an opening runs out of it
    cells = np.zeros((14, 8, 8), np.uint8)
    cells[0, 2:6, 2:6] = WATER  # a puddle on the floor
    cells[12, 1:7, 1:7] = SOLID  # a plate near the ceiling with gas under it
    cells[11, 2:6, 2:6] = GAS
    sim = Simulation(cells, backend=backend, seed=4)
    sim.step(200)
    assert np.array_equal(sim.cells, cells)
    cells[0, 2:6, 2:6] = 0
    cells[:2, 3:5, 3:5] = WATER  # a pool two cells deep levels to a film
    sim = Simulation(cells, backend=backend, seed=4)
    sim.step(200)
    water = (sim.cells & 7) == WATER
    assert water.sum() == 8 and water[0].sum() == 8


def test_sand_dropped_on_water_ends_under_it(backend):
    cells = np.zeros((14, 8, 8), np.uint8)
    cells[:4] = WATER
    cells[10:12] = SAND
    sim = Simulation(cells, backend=backend, seed=5)
    sim.step(300)
    out = sim.cells & 7
    assert (out[:2] == SAND).all() and (out[2:6] == WATER).all() and not out[6:].any()


def test_oil_ends_on_top_of_water_and_gravel_under_sand(backend):
    table = materials.default().with_material(materials.GRAVEL).with_material(materials.OIL)
    gravel, oil = table.id("gravel"), table.id("oil")
    cells = np.zeros((16, 8, 8), np.uint8)
    cells[0:3] = oil
    cells[3:6] = WATER
    sim = Simulation(cells, materials=table, backend=backend, seed=6)
    sim.step(400)
    out = sim.cells & 7
    assert (out[0:3] == WATER).all() and (out[3:6] == oil).all()
    # gravel poured on sand stays on it (grains do not sink through grains), sand on
    # gravel stays too: only fluids are displaced
    cells = np.zeros((10, 6, 6), np.uint8)
    cells[0:2] = SAND
    cells[2:4] = gravel
    sim = Simulation(cells, materials=table, backend=backend, seed=6)
    sim.step(100)
    assert np.array_equal(sim.cells, cells)


# --- fluids: the levelling pass -------------------------------------------------------------


def level_within(sim, material, limit):
    """Step ``sim`` until every column of ``material`` is within one cell of every other."""
    while np.ptp(((sim.cells & 7) == material).sum(axis=0)) > 1:
        assert sim.t < limit, f"not level after {sim.t} steps"
        sim.step(4)
    return sim.t


@pytest.mark.parametrize("axis", ["x", "y"])
@pytest.mark.parametrize("seed", [0, 5])
def test_a_full_width_dam_levels_along_either_axis(backend, axis, seed):
    """The case that froze as a 45-degree staircase: uniform along one horizontal axis."""
    cells = np.zeros((20, 24, 24), np.uint8)
    if axis == "x":
        cells[:16, :, :6] = WATER
    else:
        cells[:16, :6, :] = WATER
    sim = Simulation(cells, backend=backend, seed=seed)
    level_within(sim, WATER, 8 * 24)
    heights = ((sim.cells & 7) == WATER).sum(axis=0)
    assert heights.min() >= 4  # 16 * 6 / 24 = 4 cells everywhere: the whole floor covered


def test_a_random_pour_levels(backend):
    rng = np.random.default_rng(4)
    cells = np.zeros((24, 20, 20), np.uint8)
    cells[8:22] = np.where(rng.random((14, 20, 20)) < 0.4, WATER, 0)  # rain from mid-air
    sim = Simulation(cells, backend=backend, seed=4)
    level_within(sim, WATER, 8 * 20)


def test_the_builtin_dam_break_levels_at_its_default_size(backend):
    sim = scenes.builtin("dam-break").simulation(backend=backend, seed=0)
    level_within(sim, WATER, 8 * sim.shape[2])


def test_gas_under_a_ceiling_spreads_level_upside_down(backend):
    cells = np.zeros((20, 24, 24), np.uint8)
    cells[4:20, :, :6] = GAS  # a full-width column of gas against one wall, up to the lid
    sim = Simulation(cells, backend=backend, seed=2)
    while True:
        depth = ((sim.cells & 7) == GAS).sum(axis=0)  # gas below the lid in each column
        if np.ptp(depth) <= 1:
            break
        assert sim.t < 8 * 24, f"gas not level after {sim.t} steps"
        sim.step(4)
    gas = (sim.cells & 7) == GAS
    assert gas[-4:].all() and not gas[:-4].any()  # 16 * 6 / 24 = 4 layers under the lid


def test_levelling_time_grows_linearly_with_the_width(backend):
    widths = [16, 32, 64]
    steps = [levelling.steps_to_level(levelling.column_tank(w), backend) for w in widths]
    assert all(s <= 8 * w for s, w in zip(steps, widths, strict=True)), steps
    assert levelling.fit_exponent(widths, steps) <= 1.2, steps


@pytest.mark.parametrize("setup", [vessels.u_tube, vessels.joined_tanks])
def test_communicating_vessels_end_at_one_level(backend, setup):
    cells, left, right = setup()
    series = vessels.settle(cells, left, right, backend, steps=2000, every=500)
    _, poured, other = series[-1]
    assert other > 5  # the far vessel filled well past what the passage held
    assert abs(poured - other) <= 1.0, series


def test_a_tank_drains_faster_when_fuller(backend):
    heads, rates = draining.outflow(width=10, depth=24, hole=2, window=100, backend=backend)
    full, low = rates[heads > 16].mean(), rates[(heads > 2) & (heads < 8)].mean()
    assert full > 1.1 * low, (heads, rates)


def test_water_on_sand_and_oil_on_water_still_sort_after_levelling(backend):
    table = materials.default().with_material(materials.OIL)
    oil = table.id("oil")
    cells = np.zeros((16, 10, 10), np.uint8)
    cells[:4, :, :5] = oil  # oil under water, and everything piled to one side
    cells[4:10, :, :5] = WATER
    cells[10:12, :, :5] = SAND
    sim = Simulation(cells, materials=table, backend=backend, seed=8)
    sim.step(1200)
    rank = np.zeros(8, int)
    rank[[SAND, WATER, oil]] = [3, 2, 1]  # densest first; void 0
    column_order = rank[sim.cells & 7]
    assert (np.diff(column_order, axis=0) <= 0).all()  # in every column: sand, water, oil, void
    oil_depth = ((sim.cells & 7) == oil).sum(axis=0)
    assert np.ptp(oil_depth) <= 1  # the oil spread over the whole tank
    assert sim.counts() == Simulation(cells, materials=table, backend=backend).counts()
