"""The backend interface: what a new backend builds on."""

import subprocess
import sys


def test_the_interface_loads_none_of_the_numba_passes():
    # a backend module that imports base alone (a new GPU backend, say) compiles nothing
    loaded = subprocess.run(
        [sys.executable, "-c", "import sys, grainfall.backends.base; print(*sys.modules)"],
        capture_output=True, text=True, check=True,
    ).stdout.split()  # fmt: skip
    grainfall = [name for name in loaded if name.startswith("grainfall.")]
    assert "grainfall.backends.base" in grainfall
    passes = {"levelling", "sliding", "host_passes", "cpu"}
    assert not {f"grainfall.backends.{name}" for name in passes} & set(grainfall)
