"""Sparse stepping: settled bricks sleep, wake when cells near them change or are written,
and the result stays bit for bit what every block stepped gives."""

import numpy as np
import pytest

from grainfall import Simulation, backends, materials, rules, scenes
from grainfall.backends.bricks import BRICK
from grainfall.backends.cpu import CpuBackend
from grainfall.core import SYMMETRIES
from grainfall.scenes import Flow, Scene, shapes

VOID, SOLID, WATER, SAND = 0, 1, 2, 4  # ids in the default table
SPARSE = {"cpu", "wgpu"}  # the backends that let bricks sleep; the others step every block


def dense_and_sparse(backend, cells, table=None, seed=0):
    """The cpu backend stepping every block, and ``backend`` with sparse stepping."""
    return (
        Simulation(cells, table, backend="cpu", seed=seed, sparse=False),
        Simulation(cells, table, backend=backend, seed=seed, sparse=True),
    )


def heap_in_a_box(n=32):
    """A block of sand on the floor that collapses into a heap, most of the box empty."""
    cells = np.zeros((n, n, n), np.uint8)
    cells[: n // 4, n // 4 : 3 * n // 4, n // 4 : 3 * n // 4] = SAND
    return cells


def test_quiet_states_are_those_no_symmetry_and_no_random_byte_changes(rich_table):
    compiled = rules.compile(rich_table)
    k = compiled.radix
    rng = np.random.default_rng(0)
    states = rng.integers(0, k, size=(3000, 8))
    states[:1000, 4:] = 0  # many with void above: often movable
    states[1000:2000] = np.sort(states[1000:2000], axis=1)  # heavy ids up or down
    for state in states:
        changes = any(
            compiled.transition(state[SYMMETRIES[s]])[0] != list(range(8)) for s in range(8)
        )
        assert compiled.quiet[compiled.index(state)] == (not changes)


def test_a_settled_heap_sleeps_and_stays_exact(backend):
    cells = heap_in_a_box()
    dense = Simulation(cells, backend="cpu", sparse=False)
    sim = Simulation(cells, backend=backend, sparse=True)
    dense.step(600)
    sim.step(600)
    assert np.array_equal(sim.cells, dense.cells)
    assert sim.awake_fraction == (0.0 if backend in SPARSE else 1.0)


def test_painting_into_a_sleeping_region_wakes_it(backend):
    cells = heap_in_a_box()
    dense = Simulation(cells, backend="cpu", sparse=False)
    sparse = Simulation(cells, backend=backend, sparse=True)
    for sim in (dense, sparse):
        sim.step(600)
    if backend in SPARSE:
        assert sparse.awake_fraction == 0.0
    n = cells.shape[0]
    blob = np.full((3, 4, 5), SAND, dtype=np.uint8)
    region = (slice(n - 5, n - 2), slice(3, 7), slice(n - 9, n - 4))  # far from the heap
    water = np.full((2, 2, 2), WATER, dtype=np.uint8)
    puddle = (slice(0, 2), slice(1, 3), slice(1, 3))
    for sim in (dense, sparse):
        sim.set_region(region, blob)
        sim.set_region(puddle, water)
        sim.step(1)
    if backend in SPARSE:
        assert 0.0 < sparse.awake_fraction < 0.5
    for sim in (dense, sparse):
        sim.step(300)
    assert np.array_equal(sparse.cells, dense.cells)
    assert not np.array_equal(sparse.cells[region], blob)  # the blob fell


def test_replacing_the_cells_wakes_every_brick(backend):
    cells = heap_in_a_box()
    dense, sparse = dense_and_sparse(backend, cells)
    for sim in (dense, sparse):
        sim.step(600)
    assert sparse.awake_fraction == (0.0 if backend in SPARSE else 1.0)
    fresh = scenes.bowl(32)
    for sim in (dense, sparse):
        sim.cells = fresh
    assert sparse.awake_fraction == 1.0
    for sim in (dense, sparse):
        sim.step(120)
    assert np.array_equal(sparse.cells, dense.cells)


def test_an_emitter_beside_sleeping_bricks(backend):
    n = 32
    spout = shapes.Sphere("sand", center=(n / 2, n / 2, n - 3), radius=1.5)
    drain = shapes.Box("void", lo=(0, 0, 0), hi=(3, 3, 1))
    scene = Scene(
        (n, n, n),
        shapes=[shapes.Box("sand", lo=(0, 0, 0), hi=(n, n, 2))],
        emitters=[Flow(spout, "sand", every=2)],
        drains=[Flow(drain, "sand")],
    )
    dense = scene.simulation(backend="cpu", sparse=False)
    sim = scene.simulation(backend=backend, sparse=True)
    for _ in range(6):
        dense.step(250)
        sim.step(250)
        assert np.array_equal(sim.cells, dense.cells)
        assert sim.source_totals == dense.source_totals
    if backend in SPARSE:
        assert 0.0 < sim.awake_fraction < 1.0  # the stream and the heap awake, the far floor not


def test_water_written_far_from_a_calm_pool_levels_while_grains_pour_elsewhere(backend):
    # the pool finds nothing to move, and while nothing near it changes its pass is skipped
    # (the grains keep the passes running); water written far from it must level all the same
    n = 32
    spout = shapes.Sphere("sand", center=(24, 24, n - 3), radius=1.5)
    scene = Scene(
        (n, n, n),
        shapes=[
            shapes.Box("water", lo=(0, 0, 0), hi=(n, n, 3)),
            shapes.Box("solid", lo=(0, 0, 20), hi=(n, n, 21)),  # a shelf over the pool
        ],
        emitters=[Flow(spout, "sand", every=2)],
        drains=[Flow(shapes.Box("void", lo=(16, 16, 21), hi=(n, n, 22)), "sand")],
    )
    dense = scene.simulation(backend="cpu", sparse=False)
    sim = scene.simulation(backend=backend, sparse=True)
    blob = (slice(21, 25), slice(2, 6), slice(2, 6))  # (z, y, x) on the shelf
    for each in (dense, sim):
        each.step(200)
        each.set_region(blob, np.full((4, 4, 4), WATER, np.uint8))
        each.step(300)
    assert np.array_equal(sim.cells, dense.cells)
    on_shelf = (sim.cells[21:] & 7) == WATER
    assert on_shelf.sum() == 64 and not on_shelf[2:].any()  # it spread out over the shelf


def test_water_that_melts_far_from_a_calm_pool_levels(backend):
    # a fluid that a phase change (or a reaction) makes may appear anywhere: its pass is
    # not skipped for having found nothing to move while nothing near it changed
    table = materials.MaterialTable(
        (materials.VOID, materials.SOLID, materials.THERMAL_WATER, materials.ICE,
         materials.HOT_PLATE),
        phase_changes=(materials.MELTING,),
    )  # fmt: skip
    n = 32
    scene = Scene(
        (n, n, n),
        materials=table,
        shapes=[
            shapes.Box("water", lo=(0, 0, 0), hi=(n, n, 3)),
            shapes.Box("solid", lo=(0, 0, 20), hi=(n, n, 21)),  # a shelf over the pool
            shapes.Box("ice", lo=(2, 2, 21), hi=(6, 6, 25)),
        ],
    )
    dense = scene.simulation(backend="cpu", sparse=False)
    sim = scene.simulation(backend=backend, sparse=True)
    under_the_ice = (slice(20, 21), slice(2, 6), slice(2, 6))  # (z, y, x)
    for each in (dense, sim):
        each.step(100)  # the pool and the ice at rest
        each.set_region(under_the_ice, np.full((1, 4, 4), table.id("hot plate"), np.uint8))
        each.step(400)
    assert np.array_equal(sim.cells, dense.cells)
    water = (sim.cells[21] & 7) == WATER
    assert water.sum() > 16 and (water[7:].any() or water[:, 7:].any())  # it melted, spread


@pytest.mark.parametrize("shape", [(9, 13, 17), (16, 15, 33), (2, 3, 41), (25, 8, 7)])
def test_odd_grid_sizes(backend, shape, rich_table):
    cells = scenes.random_fill(shape, rich_table, seed=7)
    cells[: shape[0] // 2] = (cells[: shape[0] // 2] & 0xF8) | SOLID  # settled floor
    dense, sparse = dense_and_sparse(backend, cells, rich_table, seed=7)
    for _ in range(4):
        dense.step(150)
        sparse.step(150)
        assert np.array_equal(sparse.cells, dense.cells)
    if shape[0] // 2 >= BRICK and backend in SPARSE:
        assert sparse.awake_fraction < 1.0  # the bricks of solid sleep


def test_equals_the_reference_after_thousands_of_steps(backend):
    table = materials.default().with_material(materials.OIL)
    rng = np.random.default_rng(3)
    shape = (17, 19, 45)
    cells = rng.choice(np.array([0, 0, 0, 2, 3, 4, 5], np.uint8), size=shape)  # fluids
    cells[:, :, 24:] = rng.choice(np.array([0, 0, 4], np.uint8), size=(17, 19, 21))  # sand
    cells[:, 8:10, 5:16] = SOLID  # a wall with a gap
    cells[3:12, 8:10, 9:11] = VOID
    cells[:, :, 22:24] = SOLID  # keeps the fluids from the sand
    cells |= rng.integers(0, 32, size=shape, dtype=np.uint8) << 3  # tags
    reference = Simulation(cells, table, backend="reference", seed=11)
    sparse = Simulation(cells, table, backend=backend, seed=11, sparse=True)
    for _ in range(5):
        reference.step(600)
        sparse.step(600)
        assert np.array_equal(sparse.cells, reference.cells)
    if backend in SPARSE:
        assert sparse.awake_fraction < 1.0  # the sand's bricks have settled


def test_a_level_tank_sleeps_until_water_is_poured_in(backend):
    n = 24
    cells = np.zeros((n, n, n), np.uint8)
    cells[:5] = WATER  # whole layers: nothing can move
    dense, sparse = dense_and_sparse(backend, cells)
    for sim in (dense, sparse):
        sim.step(40)
    assert sparse.awake_fraction == (0.0 if backend in SPARSE else 1.0)
    for sim in (dense, sparse):
        sim.set_region(
            (slice(n - 6, n - 2), slice(2, 6), slice(2, 6)), np.full((4, 4, 4), WATER, np.uint8)
        )
        sim.step(400)
    assert np.array_equal(sparse.cells, dense.cells)
    assert (sparse.cells[n - 6 : n - 2, 2:6, 2:6] == 0).all()  # it fell and spread


def test_the_activity_map_is_under_one_percent_of_the_grid():
    cells = np.zeros((64, 64, 64), np.uint8)
    engine = CpuBackend(cells, rules.compile(materials.default()))
    assert engine.activity_bytes <= 0.01 * cells.nbytes
    assert engine.awake_bricks == (64 // BRICK) ** 3  # all awake until they are checked


@pytest.mark.parametrize("backend", sorted(SPARSE & set(backends.available())))
def test_a_sorted_mix_of_fluids_falls_asleep_and_stays_at_rest(backend):
    # a fluid at rest is quiet: its partial top layer no longer wanders (levelling is the
    # pass's), so the sorted built-in mix sleeps whole, and the passes find nothing to move
    scene = scenes.builtin("layers", 32)
    dense = Simulation(scene.cells(), scene.materials, backend="cpu", sparse=False)
    sim = scene.simulation(backend=backend)
    dense.step(400)
    sim.step(400)
    assert np.array_equal(sim.cells, dense.cells)
    assert sim.awake_fraction == 0.0
    settled = sim.cells
    sim.step(4000)  # at rest: skipped whole, and nothing changes
    assert sim.awake_fraction == 0.0 and np.array_equal(sim.cells, settled)
    assert sim._backend._at_rest()
