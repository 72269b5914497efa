"""The suite every backend must pass: exactly the reference, conservation, determinism."""

import dataclasses
import functools
import os

import numpy as np
import pytest

from grainfall import Simulation, backends, scenes
from grainfall.core import MATERIAL_MASK, SOLID_ID, padded_shape

SHAPES = [(2, 2, 2), (5, 7, 9), (8, 8, 8), (9, 4, 13), (16, 15, 22)]


def run(cells, table, backend, seed, steps):
    sim = Simulation(cells, materials=table, backend=backend, seed=seed)
    sim.step(steps)
    return sim.cells


@pytest.mark.parametrize("shape", SHAPES, ids=lambda s: "x".join(map(str, s)))
@pytest.mark.parametrize("seed", [0, 1, 12345])
def test_equals_the_reference_bit_for_bit_on_random_grids(backend, rich_table, shape, seed):
    cells = scenes.random_fill(shape, rich_table, seed=seed)
    expected = run(cells, rich_table, "reference", seed, 64)
    assert np.array_equal(run(cells, rich_table, backend, seed, 64), expected)


@pytest.mark.parametrize("n", [19, 24])
def test_equals_the_reference_on_the_bowl_with_large_uniform_regions(backend, n):
    cells = scenes.bowl(n)
    cells[::3, ::2, ::5] |= 0b1000  # tags inside the uniform regions too
    expected = run(cells, None, "reference", 5, 80)
    assert np.array_equal(run(cells, None, backend, 5, 80), expected)


def test_counts_are_exact_after_every_step_and_solids_never_move(backend, rich_table):
    cells = scenes.random_fill((10, 11, 12), rich_table, seed=3)
    sim = Simulation(cells, materials=rich_table, backend=backend, seed=3)
    before = sim.counts()
    solid = (cells & MATERIAL_MASK) == SOLID_ID
    for _ in range(40):
        sim.step()
        now = sim.cells
        assert sim.counts() == before
        assert np.array_equal(now[solid], cells[solid])  # same cells, same tags, same places


def test_tags_travel_with_their_cell(backend):
    cells = np.zeros((12, 6, 6), np.uint8)
    cells[10, 2, 3] = 4 | (0b10101 << 3)  # a tagged grain of sand
    sim = Simulation(cells, backend=backend)
    sim.step(30)
    out = sim.cells
    (z,), (y,), (x,) = np.nonzero(out)
    assert z == 0 and out[z, y, x] == cells[10, 2, 3]


def test_same_seed_same_result_other_seed_other_result(backend, rich_table):
    cells = scenes.random_fill((8, 9, 10), rich_table, seed=0)
    a = run(cells, rich_table, backend, 7, 32)
    assert np.array_equal(a, run(cells, rich_table, backend, 7, 32))
    assert not np.array_equal(a, run(cells, rich_table, backend, 8, 32))


def test_many_steps_in_one_call_equal_the_same_steps_one_by_one(backend, rich_table):
    cells = scenes.random_fill((9, 8, 10), rich_table, seed=4)
    once = Simulation(cells, materials=rich_table, backend=backend, seed=2)
    once.step(24)
    stepwise = Simulation(cells, materials=rich_table, backend=backend, seed=2)
    for _ in range(24):
        stepwise.step()
    assert np.array_equal(once.cells, stepwise.cells) and once.t == stepwise.t == 24


def test_available_backends_describe_their_device():
    found = backends.available()
    assert "reference" in found and "cpu" in found
    assert all(isinstance(d, str) and d for d in found.values())


@pytest.mark.parametrize(("name", "n", "steps"), [("dam-break", 32, 400), ("layers", 16, 300)])
def test_equals_the_reference_on_scenes_that_level(backend, name, n, steps):
    scene = scenes.builtin(name, n)
    cells = scene.cells()
    cells[::2, 1::3, ::2] |= 0b10000  # tags, which the levelling pass must carry too
    expected = run(cells, scene.materials, "reference", 9, steps)
    got = run(cells, scene.materials, backend, 9, steps)
    assert np.array_equal(got, expected)
    # a permutation: every byte value, tag included, keeps its count
    assert np.array_equal(
        np.bincount(got.ravel(), minlength=256), np.bincount(cells.ravel(), minlength=256)
    )


def test_regions_read_and_write_only_their_cells(backend):
    cells = scenes.random_fill((9, 10, 11), seed=6)
    sim = Simulation(cells, backend=backend, seed=6)
    region = (slice(2, 7), slice(3, 4), slice(1, 10))
    assert np.array_equal(sim.get_region(region), cells[region])
    values = np.full((5, 1, 9), 4, np.uint8)
    sim.set_region(region, values)
    expected = cells.copy()
    expected[region] = values
    assert np.array_equal(sim.cells, expected)
    sim.set_region((slice(0, 0), slice(None), slice(None)), np.zeros((0, 10, 11), np.uint8))
    assert np.array_equal(sim.cells, expected)


def test_emitters_and_drains_equal_the_reference(backend):
    scene = scenes.builtin("pile", 16)
    expected = scene.simulation(backend="reference", seed=3)
    got = scene.simulation(backend=backend, seed=3)
    expected.step(60)
    got.step(60)
    assert np.array_equal(got.cells, expected.cells)
    assert got.source_totals == expected.source_totals


def test_a_closed_simulation_releases_its_backend(backend):
    cells = scenes.random_fill((6, 6, 6), seed=2)
    for _ in range(3):  # devices and buffers are not piled up
        with Simulation(cells, backend=backend) as sim:
            sim.step(4)
            stepped = sim.cells
    assert np.array_equal(stepped, run(cells, None, "reference", 0, 4))


# numba's CUDA simulator runs a Python thread per CUDA thread: there, scenes are tiny
SIMULATED = os.environ.get("NUMBA_ENABLE_CUDASIM") == "1"
SCENE_SIZE, SCENE_STEPS = (10, 24) if SIMULATED else (24, 96)


@functools.cache
def _scene_run(name: str, backend: str):
    """A built-in scene with tags, its sources and a stroke of water and grains (its first
    granular material: sand, or the volcano's stone; the kettle's ice, a solid, where it has
    none) half-way: ``(cells, aux bytes or None, source totals)`` at the end."""
    scene = scenes.builtin(name, SCENE_SIZE)
    cells = scene.cells()
    cells[::2, 1::3, ::2] |= 0b10000
    sim = Simulation(cells, scene.materials, backend=backend, seed=4, sources=scene.sources())
    sim.step(SCENE_STEPS // 2)
    nz, ny, _ = sim.shape
    ball = (slice(nz // 2, nz // 2 + 3), slice(ny // 2 - 2, ny // 2 + 1), slice(1, 4))
    stroke = np.full((3, 3, 3), scene.materials.id("water"), np.uint8)
    kinds = [m.kind for m in scene.materials]
    stroke[1] = kinds.index("granular") if "granular" in kinds else kinds.index("solid", 2)
    sim.set_region(ball, stroke)
    sim.step(SCENE_STEPS - SCENE_STEPS // 2)
    return sim.cells, sim.aux, sim.source_totals


@pytest.mark.parametrize("name", sorted(scenes.BUILTIN))
def test_every_builtin_scene_with_its_sources_and_a_stroke_equals_the_reference(backend, name):
    cells, aux, totals = _scene_run(name, backend)
    expected, expected_aux, expected_totals = _scene_run(name, "reference")
    assert np.array_equal(cells, expected)
    assert (aux is None and expected_aux is None) or np.array_equal(aux, expected_aux)
    assert totals == expected_totals


# every built-in scene as it is, and with momentum where its table may have it (not with heat)
PLAIN_AND_MOMENTUM = [
    pytest.param(name, momentum, id=f"{name}-{'momentum' if momentum else 'plain'}")
    for name in sorted(scenes.BUILTIN)
    for momentum in (False, True)
    if not (momentum and scenes.builtin(name).materials.has_heat)
]


@pytest.mark.parametrize(("name", "momentum"), PLAIN_AND_MOMENTUM)
def test_steady_stepping_moves_no_cells_but_those_of_the_sources_layers(backend, name, momentum):
    # the passes run where the grid lives: what crosses to a device is the sources' regions
    # (with momentum, their aux bytes too)
    scene = scenes.builtin(name, SCENE_SIZE)
    if momentum:
        scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    sim = scene.simulation(backend=backend, seed=2)
    sim.step(8)  # past the first passes
    first, before = sim.t, sim.traffic.cells
    sim.step(SCENE_STEPS)
    _, ny, nx = padded_shape(sim.shape)
    allowed = 0
    for source in sim.sources:  # each action reads the layers of its region, and writes them
        layers = len(range(sim.shape[0])[source.region[0]])
        actions = sim.t // source.every - first // source.every
        allowed += actions * 2 * layers * ny * nx * (2 if sim.materials.has_aux else 1)
    assert sim.traffic.cells - before <= allowed


@pytest.mark.parametrize("momentum", [False, True], ids=["plain", "momentum"])
def test_a_collapsing_tower_under_a_spout_equals_the_reference(backend, momentum):
    """Only the lowest grain of a sliding stack slides, so a tall column of sand collapses
    from its foot while the stack above it waits unchanged (its bricks would fall asleep), and
    a spout keeps the top awake: the sparse sliding pass must look again at the grains that
    waited, or the grains on top slide off grains that would slide themselves."""
    materials = scenes.Scene((8, 8, 64)).materials
    scene = scenes.Scene(
        (8, 8, 64),
        materials.with_momentum() if momentum else materials,
        shapes=[scenes.Box("sand", lo=(2, 2, 0), hi=(6, 6, 56))],
        emitters=[scenes.Flow(scenes.Box("sand", lo=(3, 3, 61), hi=(5, 5, 63)), "sand", every=2)],
    )
    expected = scene.simulation(backend="reference", seed=1)
    got = scene.simulation(backend=backend, seed=1)
    for _ in range(4):
        expected.step(8)
        got.step(8)
        assert np.array_equal(got.cells, expected.cells), f"step {got.t}"
