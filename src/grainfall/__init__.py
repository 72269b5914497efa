"""grainfall: sand, liquids and gases in 3D with a block cellular automaton.

>>> import grainfall
>>> sim = grainfall.Simulation(grainfall.scenes.bowl(32))
>>> sim.step(16)
>>> sim.counts()["sand"]
16384

Submodules and the names below load on first use, so that ``import grainfall`` (and the
command line's start, which Ctrl-C may interrupt) stays quick.
"""

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("grainfall")
except PackageNotFoundError:  # pragma: no cover - running from a source tree
    __version__ = "0.0.0"

#: Public name -> the submodule that defines it.
_NAMES = {
    "Kind": "materials",
    "Material": "materials",
    "MaterialTable": "materials",
    "Reaction": "materials",
    "PhaseChange": "materials",
    "Simulation": "simulation",
    "GrainfallError": "errors",
    "show": "notebook",
}
_SUBMODULES = ("backends", "core", "errors", "materials", "rules", "scenes", "validate")

__all__ = [*_NAMES, "__version__", *_SUBMODULES]


def __getattr__(name: str):
    if name in _NAMES:
        return getattr(import_module(f".{_NAMES[name]}", __name__), name)
    if name in _SUBMODULES:
        return import_module(f".{name}", __name__)
    raise AttributeError(f"module 'grainfall' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
