"""What only the wgpu backend has: slabs over several buffers, submissions, adapter choice."""

import itertools
import os
import subprocess
import sys

import numpy as np
import pytest

from grainfall import Simulation, backends, materials, rules, scenes
from grainfall.backends.base import BackendUnavailable

webgpu = pytest.importorskip("grainfall.backends.webgpu")
if "wgpu" not in backends.available():
    pytest.skip("no WebGPU adapter on this machine", allow_module_level=True)

from grainfall.backends.reference import ReferenceBackend  # noqa: E402


def stepped(backend_cls, cells, table, steps, seed, **kwargs):
    backend = backend_cls(cells, rules.compile(table), **kwargs)
    backend.run(0, steps, seed)
    return backend.get_cells()


@pytest.mark.parametrize("layers_per_slab", [3, 4, 7])
def test_a_grid_split_over_several_buffers_equals_the_reference(rich_table, layers_per_slab):
    cells = scenes.random_fill((21, 10, 13), rich_table, seed=2)
    layer_bytes = (10 + 2) * ((13 + 2 + 7) // 8 * 8)  # padded rows of a layer, in bytes
    backend = webgpu.WgpuBackend(
        cells, rules.compile(rich_table), max_binding=layers_per_slab * layer_bytes
    )
    assert len(backend.slabs) >= 3
    backend.run(0, 70, 4)
    expected = stepped(ReferenceBackend, cells, rich_table, 70, 4)
    assert np.array_equal(backend.get_cells(), expected)


def test_slabs_on_the_falling_bowl_equal_one_buffer():
    table = materials.default()
    cells = scenes.bowl(30)
    one = stepped(webgpu.WgpuBackend, cells, table, 90, 1)
    many = stepped(webgpu.WgpuBackend, cells, table, 90, 1, max_binding=5 * 32 * 40)
    assert np.array_equal(one, many)
    assert np.array_equal(one, stepped(ReferenceBackend, cells, table, 90, 1))


def test_momentum_on_a_grid_cut_into_slabs_is_refused_in_one_line():
    table = rules.compile(materials.default().with_momentum())
    with pytest.raises(BackendUnavailable, match="fit one storage binding") as refused:
        webgpu.WgpuBackend(scenes.bowl(30), table, max_binding=5 * 32 * 40)
    assert "\n" not in str(refused.value)


def test_plan_slabs_cover_every_layer_once():
    slabs = webgpu.plan_slabs(layers=20, layer_bytes=100, max_binding=500)
    assert slabs[0].first == 0 and slabs[-1].last == 19
    for a, b in itertools.pairwise(slabs):
        assert b.first == a.last and a.last - a.first + 1 <= 5
    with pytest.raises(BackendUnavailable, match="storage binding limit"):
        webgpu.plan_slabs(layers=20, layer_bytes=100, max_binding=250)


def test_runs_longer_than_one_submission_equal_the_reference():
    table = materials.default()
    cells = scenes.random_fill((6, 7, 9), table, seed=3)
    steps = webgpu._STEPS_PER_SUBMIT + 37
    assert np.array_equal(
        stepped(webgpu.WgpuBackend, cells, table, steps, 8),
        stepped(ReferenceBackend, cells, table, steps, 8),
    )


def test_auto_never_picks_a_software_adapter():
    adapter = webgpu._adapter()
    chosen = backends.resolve("auto").name
    assert (chosen == "wgpu") == (not webgpu.is_software(adapter))
    assert "adapter" in backends.available()["wgpu"]


def test_without_a_driver_the_message_says_what_to_install_and_cpu_still_works():
    code = (
        "from grainfall import backends, Simulation, scenes\n"
        "assert 'wgpu' not in backends.available(), backends.available()\n"
        "sim = Simulation(scenes.bowl(8), backend='cpu'); sim.step(3)\n"
        "try:\n"
        "    Simulation(scenes.bowl(8), backend='wgpu')\n"
        "except backends.BackendUnavailable as exc:\n"
        "    print(exc)\n"
    )
    env = {
        **os.environ,
        "WGPU_BACKEND_TYPE": "Vulkan",
        "VK_ICD_FILENAMES": "/nonexistent.json",
        "VK_DRIVER_FILES": "/nonexistent.json",
    }
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True
    ).stdout
    assert "no WebGPU adapter" in out and "apt-get install mesa-vulkan-drivers" in out
    assert out.count("\n") == 1


@pytest.mark.parametrize("layers_per_slab", [3, 5])
def test_regions_across_slab_cuts_touch_only_their_cells(rich_table, layers_per_slab):
    cells = scenes.random_fill((11, 6, 10), rich_table, seed=8)
    table = rules.compile(rich_table)
    probe = webgpu.WgpuBackend(cells, table)
    backend = webgpu.WgpuBackend(cells, table, max_binding=layers_per_slab * probe._layer_bytes)
    assert len(backend.slabs) > 2
    region = (slice(1, 9), slice(2, 5), slice(3, 8))
    assert np.array_equal(backend.get_region(region), cells[region])
    values = np.full((8, 3, 5), 4, np.uint8)
    backend.set_region(region, values)
    expected = cells.copy()
    expected[region] = values
    assert np.array_equal(backend.get_cells(), expected)
    probe.close()
    backend.close()


def test_every_simulation_of_a_process_shares_one_device():
    cells = np.zeros((4, 4, 4), np.uint8)
    with Simulation(cells, backend="wgpu") as a, Simulation(cells, backend="wgpu") as b:
        assert a._backend.device is b._backend.device
