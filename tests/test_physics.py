"""Physics by observables, on every backend, with tolerances derived from the rules."""

import numpy as np
import pytest

from grainfall import Simulation, materials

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


def test_sand_column_forms_a_round_heap_at_the_designed_angle(backend):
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
    # Stable slopes of the lattice are at most 45 degrees along the axes and 35.3 along the
    # diagonals; avalanches leave heaps a little below.
    assert 30.0 <= angle <= 45.0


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
    cells[6, 2:6, 2:6] = SOLID  # an obstacle to flow around
    sim = Simulation(cells, backend=backend, seed=4)
    sim.step(300)
    gas = (sim.cells & 7) == GAS
    assert gas[-2:].all() and not gas[:-2].any()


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
