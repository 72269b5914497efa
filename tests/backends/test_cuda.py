"""The cuda backend without a GPU: the backend suite on numba's CUDA simulator, and one clear
line for a user who asks for it on a machine without one."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from grainfall import backends, cli

SUITE = Path(__file__).with_name("test_backend_suite.py")
# The simulator runs one Python thread per CUDA thread: the suite at its small sizes only.
SMALL = "not scenes_that_level and not large_uniform and not 16x15x22 and not 9x4x13"


def on_the_simulator(tests: str, select: str, timeout: int, **env: str) -> int:
    """Run the tests of file ``tests`` (beside this one) selected by ``select`` with the cuda
    backend alone on numba's CUDA simulator, asserting they pass; how many passed."""
    env = {**os.environ, "NUMBA_ENABLE_CUDASIM": "1", "GRAINFALL_TEST_BACKENDS": "cuda", **env}
    done = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
         str(SUITE.with_name(tests)), "-k", select],
        env=env, capture_output=True, text=True, timeout=timeout,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    passed = re.search(r"(\d+) passed", done.stdout)
    assert passed, done.stdout[-2000:]
    return int(passed.group(1))


def test_the_backend_suite_passes_on_the_cuda_simulator():
    assert on_the_simulator(SUITE.name, SMALL, 600) >= 24  # not an empty selection


def test_momentum_on_the_cuda_simulator():
    """The aux bytes on the device (a uint16 grid) through the block steps and the device
    passes: free fall, landing, writes, levelling, and the hourglass at a size the simulator
    steps in time."""
    select = "not every_builtin_scene or hourglass"
    assert on_the_simulator("test_momentum.py", select, 900, GRAINFALL_TEST_SCENE_SIZE="10") >= 7


def test_reactions_on_the_cuda_simulator():
    """Reactions in the device's block step: a random mix that reacts, plain (uint8 cells)
    and with momentum (a product's aux byte cleared in the uint16 grid)."""
    assert on_the_simulator("test_reactions.py", "random_mix and 0-", 900) == 2


def test_heat_on_the_cuda_simulator():
    """Heat in the device's block step: a random mix of the kettle's materials that conducts,
    melts, boils and reacts, its energies in the uint16 grid; energy conserved in a closed
    box, and a reaction's heat given to its products."""
    select = "random_mix and cuda-0 or closed_box or gives_each_product and cuda-6"
    assert on_the_simulator("test_heat.py", select, 900) == 3


def _has_cuda() -> bool:
    try:
        backends.get("cuda").probe()
    except backends.BackendUnavailable:
        return False
    return True


@pytest.mark.skipif(_has_cuda(), reason="this machine has a CUDA GPU: the suite runs on it")
def test_without_a_gpu_cuda_is_left_out_and_asking_for_it_is_one_line(tmp_path, capsys):
    assert "cuda" not in backends.available()
    out = tmp_path / "run.zarr"
    assert cli.main(["run", "bowl", "--size", "8", "--steps", "1", "--backend", "cuda",
                     "--out", str(out)]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "CUDA" in err and "numba-cuda" in err
