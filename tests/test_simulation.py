import numpy as np
import pytest

import grainfall
from grainfall import Simulation, backends, materials, scenes
from grainfall.errors import InputError


def test_api_basics():
    cells = scenes.bowl(12)
    sim = Simulation(cells, seed=3)
    assert sim.t == 0 and sim.seed == 3 and sim.shape == (12, 12, 12)
    assert sim.backend_name in backends.available()
    before = sim.counts()
    assert set(before) == set(materials.default().names)
    sim.step(5)
    assert sim.t == 5 and sim.counts() == before
    copy = sim.cells
    copy[:] = 0
    assert sim.counts() == before  # cells is a copy
    assert "12x12x12" in repr(sim) and "t=5" in repr(sim)


def test_step_zero_does_nothing():
    sim = Simulation(scenes.bowl(8))
    sim.step(0)
    assert sim.t == 0 and np.array_equal(sim.cells, scenes.bowl(8))


def test_cells_can_be_replaced_and_are_validated():
    sim = Simulation(np.zeros((4, 4, 4), np.uint8))
    new = np.full((4, 4, 4), 4, np.uint8)
    sim.cells = new
    assert sim.counts()["sand"] == 64
    with pytest.raises(ValueError, match="keep the shape"):
        sim.cells = np.zeros((4, 4, 6), np.uint8)
    with pytest.raises(ValueError, match="material id 7"):
        sim.cells = np.full((4, 4, 4), 7, np.uint8)


def test_a_later_start_step_continues_a_run():
    cells = scenes.random_fill((6, 7, 8), seed=1)
    whole = Simulation(cells, seed=9)
    whole.step(20)
    first = Simulation(cells, seed=9)
    first.step(11)
    rest = Simulation(first.cells, seed=9, t=first.t)
    rest.step(9)
    assert np.array_equal(rest.cells, whole.cells) and rest.t == 20


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"cells": np.zeros((4, 4, 4), np.float32)}, TypeError, "dtype uint8"),
        ({"cells": np.zeros((4, 4), np.uint8)}, ValueError, "3 dimensions"),
        ({"cells": np.full((4, 4, 4), 5, np.uint8)}, ValueError, "material id 5"),
        ({"backend": "quantum"}, ValueError, "unknown backend 'quantum'"),
        ({"seed": 1.5}, TypeError, "seed must be an integer"),
        ({"materials": ["sand"]}, TypeError, "MaterialTable"),
    ],
)
def test_bad_arguments_are_named(kwargs, error, message):
    args = {"cells": np.zeros((4, 4, 4), np.uint8), **kwargs}
    with pytest.raises(error, match=message):
        Simulation(**args)


def test_negative_step_count_is_refused():
    sim = Simulation(np.zeros((4, 4, 4), np.uint8))
    with pytest.raises(
        ValueError, match=r"n must be in 0..2\*\*62 \(a step counter.s range\), got -1"
    ):
        sim.step(-1)
    with pytest.raises(TypeError, match="n must be an integer"):
        sim.step(2.0)


def test_package_exports():
    assert grainfall.__version__
    assert grainfall.Simulation is Simulation


@pytest.mark.parametrize("seed", [-1, 2**32, 2**63, 2**70])
def test_seeds_outside_32_bits_are_refused_not_folded(seed):
    with pytest.raises(ValueError, match=r"seed must be in 0..2\*\*32-1"):
        Simulation(np.zeros((4, 4, 4), np.uint8), seed=seed)
    Simulation(np.zeros((4, 4, 4), np.uint8), seed=2**32 - 1).step(2)  # the largest one runs


@pytest.mark.parametrize("region", [(slice(12, 4, -1), slice(0, 4), slice(0, 4)),
                                    (slice(0, 8, 2), slice(0, 4), slice(0, 4)),
                                    [slice(0, 4)] * 3, (slice(0, 4), slice(0, 4))])  # fmt: skip
def test_a_region_is_three_slices_with_steps_of_one(region):
    sim = Simulation(scenes.bowl(16))
    with pytest.raises((ValueError, TypeError), match="region"):
        sim.set_region(region, np.zeros((4, 4, 4), np.uint8))
    with pytest.raises((ValueError, TypeError), match="region"):
        sim.get_region(region)


def test_a_step_count_past_the_largest_counter_is_refused():
    sim = Simulation(scenes.bowl(8), t=2**62 - 1)
    with pytest.raises(InputError, match="2\\*\\*62"):
        sim.step(2)
    with pytest.raises(InputError, match="2\\*\\*62"):
        Simulation(scenes.bowl(8), t=2**63)


def test_energies_beyond_their_material_are_refused_in_one_line():
    table = materials.MaterialTable(
        (materials.VOID, materials.SOLID, materials.THERMAL_WATER, materials.ICE),
        phase_changes=(materials.MELTING,),
    )
    cells = np.full((4, 4, 4), table.id("ice"), np.uint8)
    sim = Simulation(cells, table, backend="reference")
    assert np.all(sim.aux == 20) and np.allclose(sim.temperature, -20.0)
    aux = sim.aux
    aux[1, 2, 3] = 200  # past ice's melting and its latent heat: water's energy
    with pytest.raises(InputError, match=r"aux holds energy 200 at \(z, y, x\) = \(1, 2, 3\), "
                       r"beyond what a cell of 'ice' holds"):  # fmt: skip
        sim.aux = aux
    assert np.all(sim.aux == 20), "the refused bytes were not written"
