"""Scenes: the shapes, files and built-in setups that make the initial grid of a run.

``bowl(n)`` and ``random_fill(shape)`` return plain grids; :func:`builtin` and
:meth:`Scene.load` return :class:`Scene` objects, whose :meth:`Scene.cells` is the grid.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..core import MATERIAL_MASK
from ..materials import MaterialTable, default
from .builtin import BUILTIN
from .scene import Flow, Scene
from .shapes import (
    SHAPES,
    Array,
    Bowl,
    Box,
    Cone,
    Cylinder,
    Funnel,
    Mix,
    SceneError,
    Sphere,
    Vox,
)

__all__ = [
    "BUILTIN",
    "SHAPES",
    "Array",
    "Bowl",
    "Box",
    "Cone",
    "Cylinder",
    "Flow",
    "Funnel",
    "Mix",
    "Scene",
    "SceneError",
    "Sphere",
    "Vox",
    "bowl",
    "builtin",
    "random_fill",
]


def builtin(name: str, size: int | None = None) -> Scene:
    """The built-in scene ``name`` at size ``size`` (its default size if None)."""
    if name not in BUILTIN:
        raise SceneError(f"unknown scene {name!r} (built-in scenes: {', '.join(BUILTIN)})")
    if size is None:
        return BUILTIN[name]()
    if isinstance(size, bool) or not isinstance(size, int) or size < 8:
        raise SceneError(f"scene size must be an integer >= 8, got {size!r}")
    return BUILTIN[name](size)


def bowl(n: int = 64, materials: MaterialTable | None = None) -> np.ndarray:
    """The paper's benchmark grid: an ``n x n x n/2`` block of sand filling the upper half of an
    ``n^3`` grid, above a floating solid bowl (863 cells at ``n = 35``, scaled with ``n``)."""
    if isinstance(n, bool) or not isinstance(n, int | np.integer) or n < 4:
        raise ValueError(f"bowl size n must be an integer >= 4, got {n!r}")
    scene = BUILTIN["bowl"](int(n))
    if materials is not None:  # replace() validates the shapes against the new table
        scene = dataclasses.replace(scene, materials=materials)
    return scene.cells()


def random_fill(
    shape: tuple[int, int, int], materials: MaterialTable | None = None, seed: int = 0
) -> np.ndarray:
    """Every cell an independent uniformly random material of the table, with random tags in
    the high 5 bits: the worst case for a backend (almost every block moves)."""
    table = default() if materials is None else materials
    rng = np.random.default_rng(seed)
    ids = rng.integers(0, len(table), size=shape, dtype=np.uint8)
    tags = rng.integers(0, 256, size=shape, dtype=np.uint8) & ~np.uint8(MATERIAL_MASK)
    return ids | tags
