"""The sliding pass (angles of repose) on every backend: bit for bit the reference, counts
kept, settled heaps asleep, and no move without an angle of repose."""

import numpy as np
import pytest

from grainfall import Simulation, backends, rules
from grainfall.backends import sliding
from grainfall.core import SOLID_ID
from grainfall.materials import WET_SAND, Kind, Material, default
from grainfall.validate.repose import heightmap

WATER, SAND = 2, 4


def table(angle=40.0):
    return default().with_material(
        Material("grains", Kind.GRANULAR, 1700.0, (200, 160, 90, 255), repose=angle)
    )


def mixed_grid(seed=0):
    """Grains (id 5, with tags) piled over a pool of water, sand beside them."""
    rng = np.random.default_rng(seed)
    cells = np.zeros((24, 20, 22), np.uint8)
    cells[10:20, 5:15, 5:15] = 5
    cells[0:3] = WATER
    cells[12:14, 2:4, 2:4] = SAND
    tags = (rng.integers(0, 32, cells.shape) << 3).astype(np.uint8)
    return cells | np.where(cells > 0, tags, 0).astype(np.uint8)


@pytest.mark.parametrize("sparse", [True, False])
def test_every_backend_slides_as_the_reference_does(backend, sparse):
    cells = mixed_grid()
    expected = Simulation(cells, table(), "reference", seed=5)
    expected.step(300)
    sim = Simulation(cells, table(), backend, seed=5, sparse=sparse)
    sim.step(300)
    assert np.array_equal(sim.cells, expected.cells)
    assert sim.counts() == Simulation(cells, table(), "reference").counts()


@pytest.mark.parametrize("backend", [b for b in ("cpu", "wgpu") if b in backends.available()])
def test_a_settled_heap_sleeps_and_a_stroke_wakes_it(backend):
    cells = np.zeros((24, 24, 24), np.uint8)
    cells[:16, 9:15, 9:15] = 5
    sim = Simulation(cells, table(35.0), backend, seed=2)
    sim.step(1500)
    assert sim.awake_fraction == 0.0, "the heap did not come to rest"
    settled = sim.cells
    sim.step(64)
    assert np.array_equal(sim.cells, settled)
    poured = (slice(20, 24), slice(10, 14), slice(10, 14)), np.full((4, 4, 4), 5, np.uint8)
    sim.set_region(*poured)
    assert sim.awake_fraction > 0.0
    sim.step(400)
    expected = Simulation(settled, table(35.0), "reference", seed=2, t=1564)
    expected.set_region(*poured)
    expected.step(400)
    assert np.array_equal(sim.cells, expected.cells)


@pytest.mark.parametrize("backend", [b for b in ("cpu", "wgpu") if b in backends.available()])
@pytest.mark.parametrize("material, angle", [(SAND, None), (5, 60.0)])
def test_grains_asleep_beside_a_dug_hole_slide_into_it_as_the_reference(backend, material,
                                                                          angle):  # fmt: skip
    """The pass looks only near bricks that changed: a hole dug at a settled heap's foot
    wakes the flank above it (up to 20 cells above at 60 degrees), which slides in as it does
    where every grain is looked at."""
    materials = default() if angle is None else table(angle)
    cells = np.zeros((40, 32, 32), np.uint8)
    cells[:34, 13:19, 13:19] = material
    sim = Simulation(cells, materials, backend=backend, seed=4)
    sim.step(1600)
    assert sim.awake_fraction == 0.0, "the heap did not come to rest"
    settled = sim.cells
    x = np.nonzero(settled & 7)[2]
    far = (slice(0, 3), slice(14, 18), slice(int(x.min()), int(x.min()) + 6))
    dig = far, np.zeros((3, 4, 6), np.uint8)
    sim.set_region(*dig)
    sim.step(200)
    expected = Simulation(settled, materials, backend="reference", seed=4, t=1600)
    expected.set_region(*dig)
    expected.step(200)
    assert np.array_equal(sim.cells, expected.cells)
    assert not np.array_equal(sim.cells[far] & 7, dig[1]), "nothing slid in"


def test_a_change_deep_below_a_grain_wakes_it_within_its_reach():
    """A grain 20 cells over a pit reads the pit's depth: a cell changed at the pit's floor,
    three bricks under the grain, is near enough for the sparse pass to look at it."""
    compiled = rules.compile(table(60.0))
    cells = np.zeros((24, 8, 8), np.uint8)
    cells[:20, 4, 4] = 1  # a pillar of solid, the grain on top, a pit of void beside
    cells[20, 4, 4] = 5
    awake = np.zeros((3, 1, 1), np.uint8)
    awake[0] = 1  # the pit's floor changed (its solid was dug out)
    spec, fast = cells.copy(), cells.copy()
    assert sliding.slide(spec, compiled, 0, 0).size
    sliding.fast_slide(fast, compiled, 0, 0, awake)
    assert np.array_equal(fast, spec)


def test_the_grains_over_the_one_that_slides_wait_and_are_named_for_the_next_pass():
    """Of a column one grain wide every grain over the first cells would slide, but only the
    lowest of them does: the grains over it wait, and the fast pass names them (a sparse
    backend keeps their bricks awake, for the next pass to look at them again)."""
    compiled = rules.compile(table(30.0))
    cells = np.zeros((12, 9, 9), np.uint8)
    cells[:10, 4, 4] = 5
    moved, waiting = sliding.fast_slide(cells, compiled, 0, 0)
    assert moved.tolist() == [[1, 4, 4], [0, 4, 3]]  # the grain at z = 1, to the floor
    assert waiting.tolist() == [[z, 4, 4] for z in range(2, 10)]


@pytest.mark.parametrize("seed", range(4))
def test_the_fast_waits_and_contests_are_the_specification(seed):
    """Random moves one layer down onto a few shared targets, with grains below leaving (as
    a distributed run passes them up): the same moves happen."""
    rng = np.random.default_rng(seed)
    layer = 64
    grains = rng.choice(np.arange(2 * layer, 6 * layer), size=120, replace=False)
    targets = grains - layer + rng.integers(-3, 4, grains.size)
    hashes = rng.integers(0, 8, grains.size)  # few values: ties go to the first grain
    leaving = rng.choice(np.arange(0, 2 * layer), size=20, replace=False)
    spec = sliding.winners(grains, targets, hashes, layer, leaving)
    fast = sliding.winners(grains, targets, hashes, layer, leaving, fast=True)
    assert 0 < spec.size < grains.size
    assert sorted(spec.tolist()) == sorted(fast.tolist())


def test_without_an_angle_of_repose_nothing_slides():
    compiled = rules.compile(default().without_repose())
    assert compiled.sliding == ()
    cells = np.zeros((12, 12, 12), np.uint8)
    cells[:10, 5:7, 5:7] = SAND  # a column that the block rules topple, not this pass
    before = cells.copy()
    assert sliding.slide(cells, compiled, 3, 0).size == 0 and np.array_equal(cells, before)


def test_a_material_with_an_angle_of_repose_never_topples_in_the_block_rules():
    compiled = rules.compile(table())
    # grains over grains beside void, the state that topples sand in a block
    state = [5, 0, 0, 0, 5, 0, 0, 0]  # cells c = dx + 2 dy + 4 dz: a column of two at x = 0
    src, _ = compiled.transition(state)
    assert src == list(range(8))
    sand_state = [SAND, 0, 0, 0, SAND, 0, 0, 0]
    assert rules.compile(default().without_repose()).transition(sand_state)[0] != list(range(8))
    assert rules.compile(default()).transition(sand_state)[0] == list(range(8))


@pytest.mark.parametrize("seed", range(6))
def test_the_fast_pass_equals_the_specification(seed):
    """Random heaps, walls, water and tags, three angles: numba's moves are numpy's."""
    rng = np.random.default_rng(seed)
    angle = (25.0, 45.0, 65.0)[seed % 3]
    compiled = rules.compile(table(angle))
    shape = (int(rng.integers(3, 20)), int(rng.integers(2, 24)), int(rng.integers(2, 24)))
    cells = rng.choice([0, 0, 0, 1, WATER, SAND, 5, 5, 5], size=shape).astype(np.uint8)
    cells |= (rng.integers(0, 32, shape) << 3).astype(np.uint8)
    spec, fast = cells.copy(), cells.copy()
    moved = sliding.slide(spec, compiled, seed, 7)
    moved_fast, _ = sliding.fast_slide(fast, compiled, seed, 7)
    assert np.array_equal(spec, fast)
    assert sorted(map(tuple, moved)) == sorted(map(tuple, moved_fast))
    padded = np.zeros((shape[0] + 2, shape[1] + 2, shape[2] + 8), np.uint8)
    padded[1:-1, 1:-1, 1:-7] = cells  # the cpu backend's strided interior
    sliding.fast_slide(padded[1:-1, 1:-1, 1:-7], compiled, seed, 7)
    assert np.array_equal(padded[1:-1, 1:-1, 1:-7], spec)


def castle_wall() -> tuple[np.ndarray, object]:
    """A wall of wet sand 10 high on a solid plinth 6 high, dry sand around the plinth up to
    its top: the wall's faces are 10 high, within its cohesion (12). ``(cells, table)``."""
    table = default().with_material(WET_SAND)
    cells = np.zeros((20, 6, 32), np.uint8)
    cells[:6, :, 12:20] = SOLID_ID
    cells[:6, :, :12] = cells[:6, :, 20:] = table.id("sand")
    cells[6:16, :, 14:18] = table.id("wet sand")
    return cells, table


def wall_top(cells: np.ndarray, wet: int) -> int:
    """The highest layer (plus one) that holds wet sand over the plinth's middle."""
    return int(heightmap(cells[:, :, 14:18], wet).max())


def highest_face(cells: np.ndarray, wet: int) -> int:
    """The largest drop along x, within the sliding pass's reach, from the top of a column
    topped by wet sand to the top of another column (cells)."""
    filled = (cells & 7) != 0
    ground = np.where(filled.any(axis=0), cells.shape[0] - np.argmax(filled[::-1], axis=0), 0)
    topped = heightmap(cells, wet) == ground
    drops = [0]
    for k in range(1, 9):
        drops.append(int(np.max(np.where(topped[:, :-k], ground[:, :-k] - ground[:, k:], 0))))
        drops.append(int(np.max(np.where(topped[:, k:], ground[:, k:] - ground[:, :-k], 0))))
    return max(drops)


def test_a_wet_sand_wall_stands_and_undermined_gives_way_as_the_reference(backend):
    cells, table = castle_wall()
    wet = table.id("wet sand")
    sims = [Simulation(cells, table, backend=b) for b in ("reference", backend)]
    for sim in sims:
        sim.step(200)
    assert np.array_equal(sims[1].cells, sims[0].cells)
    assert wall_top(sims[1].cells, wet) == 16, "within its cohesion the wall stands"
    for sim in sims:  # dig the sand away: the wall's faces are now 16 high
        dug = sim.cells
        dug[(dug & 7) == table.id("sand")] = 0
        sim.cells = dug
        sim.step(400)
    assert np.array_equal(sims[1].cells, sims[0].cells)
    assert wall_top(sims[1].cells, wet) < 16, "undermined, the wall's top slides off"
    assert highest_face(sims[1].cells, wet) <= WET_SAND.cohesion, "what stands, it holds"


def test_dry_sand_in_the_same_wall_slumps_to_its_angle():
    cells, table = castle_wall()
    sand = table.id("sand")
    cells[cells == table.id("wet sand")] = sand
    sim = Simulation(cells, table, backend="cpu")
    sim.step(600)
    assert wall_top(sim.cells, sand) <= 12, "where wet sand stands 16 high, dry sand slumps"
