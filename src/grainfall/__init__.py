"""grainfall: sand, liquids and gases in 3D with a block cellular automaton.

>>> import grainfall
>>> sim = grainfall.Simulation(grainfall.scenes.bowl(32))
>>> sim.step(16)
>>> sim.counts()["sand"]
16384
"""

from importlib.metadata import PackageNotFoundError, version

from . import backends, core, materials, rules, scenes
from .materials import Kind, Material, MaterialTable
from .simulation import Simulation

try:
    __version__ = version("grainfall")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

__all__ = [
    "Kind",
    "Material",
    "MaterialTable",
    "Simulation",
    "__version__",
    "backends",
    "core",
    "materials",
    "rules",
    "scenes",
]
