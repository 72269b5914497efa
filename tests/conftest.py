import os
import sys

import pytest

from grainfall import backends, materials
from grainfall.materials import Material

# numba's CUDA simulator runs a Python thread per CUDA thread while its main thread polls
# them: a short switch interval lets the threads run instead of the polling (3-5x faster).
if os.environ.get("NUMBA_ENABLE_CUDASIM") == "1":
    sys.setswitchinterval(0.0005)

# GRAINFALL_TEST_BACKENDS=cuda (say) runs the per-backend tests on those backends alone: the
# cuda backend's tests run the suite so on numba's CUDA simulator (tests/backends/test_cuda.py).
BACKENDS = os.environ.get("GRAINFALL_TEST_BACKENDS", "").split() or list(backends.available())


@pytest.fixture(autouse=True, scope="session")
def _private_rules_cache(tmp_path_factory):
    """Compiled tables go to a fresh folder, so the tests never depend on a user's cache."""
    mp = pytest.MonkeyPatch()
    mp.setenv("GRAINFALL_CACHE_DIR", str(tmp_path_factory.mktemp("rules-cache")))
    yield
    mp.undo()


@pytest.fixture(params=BACKENDS)
def backend(request) -> str:
    """Each test taking this fixture runs once per backend available on this machine."""
    return request.param


@pytest.fixture
def rich_table():
    """Every kind, two user materials, and a mobility below 1 (probabilistic entries)."""
    return (
        materials.default()
        .with_material(materials.GRAVEL)
        .with_material(materials.OIL)
        .with_material(Material("steam", "gas", 0.3, (250, 250, 250, 30), mobility=0.75))
    )


@pytest.fixture
def examples():
    from pathlib import Path

    return Path(__file__).resolve().parent.parent / "examples" / "scenes"


def pytest_addoption(parser):
    parser.addoption(
        "--regenerate-golden",
        action="store_true",
        help="rewrite the golden images in tests/golden from the current renderer",
    )


@pytest.fixture
def regenerate_golden(request) -> bool:
    return request.config.getoption("--regenerate-golden")


@pytest.fixture
def output_dir(request):
    """A folder kept after the run (test-output/TEST) for files a person may want to see."""
    from pathlib import Path

    folder = Path(__file__).resolve().parent.parent / "test-output" / request.node.name
    folder.mkdir(parents=True, exist_ok=True)
    return folder


def _mount_tmpfs(folder, options: str) -> bool:
    """Mount a fresh tmpfs on ``folder`` (root only); whether it worked."""
    import subprocess

    done = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                          capture_output=True)  # fmt: skip
    return done.returncode == 0


@pytest.fixture
def read_only(tmp_path):
    """``(folder, seal)``: a folder to fill, then ``seal()`` makes it read-only for this
    process: a tmpfs remounted read-only where the tests run as root (root writes through
    any mode), its mode 0555 otherwise."""
    import subprocess

    folder = tmp_path / "read-only"
    folder.mkdir()
    root = os.geteuid() == 0
    if root and not _mount_tmpfs(folder, "size=16m"):
        pytest.skip("no read-only folder here: root cannot mount a tmpfs (no CAP_SYS_ADMIN)")

    def seal():
        if root:
            subprocess.run(["mount", "-o", "remount,ro", str(folder)], check=True)
        else:
            folder.chmod(0o555)

    yield folder, seal
    if root:
        subprocess.run(["umount", str(folder)], check=True)
    else:
        folder.chmod(0o755)


@pytest.fixture
def tiny_disk(tmp_path):
    """A folder on a file system of 64 KiB, to fill (a tmpfs: root only)."""
    import subprocess

    folder = tmp_path / "tiny"
    folder.mkdir()
    if os.geteuid() != 0 or not _mount_tmpfs(folder, "size=64k"):
        pytest.skip("no small file system here: mounting a tmpfs needs root and CAP_SYS_ADMIN")
    yield folder
    subprocess.run(["umount", str(folder)], check=True)
