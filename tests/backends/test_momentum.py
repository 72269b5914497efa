"""Momentum: falling cells accelerate, keep their fall in aux bytes that travel with them, and
every backend equals the reference bit for bit."""

import dataclasses
import os

import numpy as np
import pytest

from grainfall import Simulation, backends, materials, rules, scenes
from grainfall.core import FALL_AGE_MAX, fall_byte
from grainfall.errors import GrainfallError

VOID, SOLID, WATER, GAS, SAND = range(5)
#: The built-in scenes' size here (the cuda simulator's run asks for a smaller one).
SCENE_SIZE = int(os.environ.get("GRAINFALL_TEST_SCENE_SIZE", "20"))
MOMENTUM = materials.default().with_momentum()


def drop(material: int, height: int, backend: str, table=MOMENTUM) -> list[int]:
    """Cells fallen after each step by one cell of ``material`` released at rest ``height``
    cells above the floor, until it lands."""
    cells = np.zeros((height + 2, 4, 4), np.uint8)
    cells[height, 1, 1] = material
    sim = Simulation(cells, table, backend=backend)
    fallen = []
    while not fallen or fallen[-1] < height:
        sim.step()
        column = (sim.cells[:, 1, 1] & 7) == material
        fallen.append(height - int(np.argmax(column)))
    return fallen


@pytest.mark.parametrize("material", [SAND, WATER])
def test_a_released_cell_falls_as_g_t_squared_over_2_then_at_one_cell_per_step(backend, material):
    """d(t) = t^2 / (2 FALL_AGE_MAX) within two cells while it accelerates (a cell moves only
    once owed a whole one, and waits a step in a block's lower half), then one cell a step."""
    top = FALL_AGE_MAX // 2
    fallen = drop(material, top + 30, backend)
    ideal = [t * t // (2 * FALL_AGE_MAX) for t in range(1, FALL_AGE_MAX + 1)]
    assert all(0 <= i - d <= 2 for i, d in zip(ideal, fallen, strict=False))
    fast = np.diff(fallen[FALL_AGE_MAX + 2 :])
    assert fast.size >= 20 and np.all(fast == 1)


def test_without_momentum_a_cell_falls_one_cell_per_step_from_the_start(backend):
    fallen = drop(SAND, 30, backend, materials.default())
    assert len(fallen) <= 31 and fallen[:2] in ([0, 1], [1, 2])


def test_a_landed_cell_comes_to_rest(backend):
    cells = np.zeros((30, 4, 4), np.uint8)
    cells[25, 1, 1] = SAND
    sim = Simulation(cells, MOMENTUM, backend=backend)
    sim.step(120)
    assert sim.cells[0, 1, 1] == SAND and not sim.aux.any()


def test_a_column_falls_as_one_in_the_open_and_friction_holds_it_back_in_a_chute(backend):
    """A column of sand released at rest: in the open each grain rides on the one under it;
    in a chute one cell wide a grain carried down beside the walls (at rest) is held by
    friction, so the column stretches and its top falls far behind."""

    def top_after(chute: bool, steps: int = 60) -> int:
        cells = np.zeros((50, 5, 5), np.uint8)
        cells[30:40, 2, 2] = SAND
        if chute:
            cells[:, :, 1] = cells[:, :, 3] = SOLID
        sim = Simulation(cells, MOMENTUM, backend=backend)
        sim.step(steps)
        return int(np.flatnonzero(((sim.cells & 7) == SAND).any(axis=(1, 2))).max())

    open_top, chute_top = top_after(False), top_after(True)
    assert open_top < 20 and chute_top > open_top + 8


# a table has momentum or heat, not both: the scenes whose tables may have momentum
MOMENTUM_SCENES = [n for n in sorted(scenes.BUILTIN) if not scenes.builtin(n).materials.has_heat]


@pytest.mark.parametrize("name", MOMENTUM_SCENES)
def test_every_builtin_scene_with_momentum_equals_the_reference_and_keeps_its_counts(backend, name):
    scene = scenes.builtin(name, SCENE_SIZE)
    scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    sims = [
        scene.simulation(backend="reference"),
        scene.simulation(backend=backend),
        scene.simulation(backend=backend, sparse=False),
    ]
    start = sims[0].counts()
    kept = 0
    for _ in range(12):
        for sim in sims:
            sim.step(16)
        reference = sims[0]
        for sim in sims[1:]:
            assert np.array_equal(sim.cells, reference.cells), (sim.backend_name, sim.t)
            assert np.array_equal(sim.aux, reference.aux), (sim.backend_name, sim.t)
        kept += int(np.count_nonzero(reference.aux))
    if not scene.emitters and not scene.drains:
        counts = reference.counts()
        if scene.materials.reactions:  # a reaction trades two cells for two
            assert sum(counts.values()) == sum(start.values())
        else:
            assert counts == start
    if name in ("bowl", "hourglass", "pile", "silo"):
        assert kept, "nothing fell with a fall kept in its aux byte"


def test_a_fluid_that_levels_takes_its_aux_bytes_with_it(backend):
    """The levelling pass moves water cells across the tank: each aux byte stays with its
    cell (a water cell's fall state is the byte of its own cell, not of where it went)."""
    cells = np.zeros((12, 4, 24), np.uint8)
    cells[0:10, :, 0:4] = WATER
    sim = Simulation(cells, MOMENTUM, backend=backend)
    reference = Simulation(cells, MOMENTUM, backend="reference")
    tagged = np.zeros_like(cells)
    tagged[cells == WATER] = np.arange(1, np.count_nonzero(cells == WATER) + 1) % 64 + 1
    for s in (sim, reference):
        s.aux = tagged
        s.step(64)
    assert np.array_equal(sim.cells, reference.cells) and np.array_equal(sim.aux, reference.aux)
    assert (sim.cells[:, :, 12:] == WATER).any(), "the water did not spread"


def test_a_written_cell_starts_at_rest_and_an_unchanged_one_keeps_its_fall(backend):
    cells = np.zeros((8, 4, 4), np.uint8)
    cells[6, :, :2] = SAND
    sim = Simulation(cells, MOMENTUM, backend=backend)
    sim.aux = np.where(cells == SAND, fall_byte(9, 1), 0).astype(np.uint8)
    block = sim.get_region((slice(6, 7), slice(0, 4), slice(0, 4)))
    block[0, 0, 0] = VOID
    sim.set_region((slice(6, 7), slice(0, 4), slice(0, 4)), block)
    assert sim.aux[6, 0, 0] == 0 and sim.aux[6, 1, 1] == fall_byte(9, 1)
    assert np.count_nonzero(sim.aux) == 7


@pytest.mark.parametrize("table", [MOMENTUM, materials.default()], ids=["momentum", "plain"])
def test_a_regions_state_is_its_cells_with_their_aux_bytes_written_as_they_are(backend, table):
    """What a distributed run's halo exchange and passes move (``get_state``/``set_state``):
    each cell with its aux byte high (the cells alone without momentum), written verbatim, and
    the steps go on from there as from the same cells and bytes given whole."""
    cells = np.zeros((12, 6, 6), np.uint8)
    cells[8, 1:5, 1:5] = SAND
    held = backends.resolve(backend)(cells, rules.compile(table))
    region = (slice(7, 10), slice(0, 6), slice(1, 5))
    state = held.get_state(region)
    assert state.dtype == (np.uint16 if table.has_aux else np.uint8)
    assert np.array_equal(state & 0xFF, cells[region])
    state[1, 2, :] = WATER  # a cell written anew, and falls that only the state can carry
    if table.has_aux:
        state[1, 1:4, :] |= np.uint16(fall_byte(9, 1)) << 8
    held.set_state(region, state)
    assert np.array_equal(held.get_state(region), state)
    expected_cells = cells.copy()
    expected_cells[region] = state & 0xFF
    expected = Simulation(expected_cells, table, backend="reference")
    if table.has_aux:
        aux = np.zeros_like(cells)
        aux[region] = state >> 8
        assert np.array_equal(held.get_aux(), aux)
        expected.aux = aux
    held.run(0, 24, 0)
    expected.step(24)
    assert np.array_equal(held.get_cells(), expected.cells)
    if table.has_aux:
        assert np.array_equal(held.get_aux(), expected.aux)
    held.close()


def test_aux_bytes_are_checked_and_only_for_a_table_with_momentum():
    cells = np.zeros((4, 4, 4), np.uint8)
    with pytest.raises(GrainfallError, match=r"uint8 array of the grid's shape \(4, 4, 4\)"):
        Simulation(cells, MOMENTUM, backend="reference", aux=np.zeros((4, 4), np.uint8))
    with pytest.raises(GrainfallError, match="only a table with momentum"):
        Simulation(cells, backend="reference", aux=np.zeros_like(cells))
    assert Simulation(cells, backend="reference").aux is None
    assert not Simulation(cells, MOMENTUM, backend="reference").aux.any()


def test_auto_steps_momentum():
    sim = Simulation(np.zeros((4, 4, 4), np.uint8), MOMENTUM)
    assert sim.aux is not None and not sim.aux.any()


def test_momentum_round_trips_through_tables_and_scene_files(tmp_path):
    assert materials.MaterialTable.from_dict(MOMENTUM.to_dict()) == MOMENTUM
    assert MOMENTUM.without_momentum() == materials.default()
    assert "momentum" not in materials.default().to_dict()
    scene = scenes.builtin("hourglass", 16)
    scene = dataclasses.replace(scene, materials=scene.materials.with_momentum())
    scene.save(tmp_path / "h.toml")
    text = (tmp_path / "h.toml").read_text()
    assert "[physics]\nmomentum = true" in text and "[[materials]]" not in text
    assert scenes.Scene.load(tmp_path / "h.toml").materials == MOMENTUM
    (tmp_path / "bad.toml").write_text(text.replace("momentum = true", "momentum = 3"))
    with pytest.raises(GrainfallError, match=r"physics\.momentum must be true or false, got 3"):
        scenes.Scene.load(tmp_path / "bad.toml")
