"""The interface every backend implements."""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from ..rules import Rules


class BackendUnavailable(RuntimeError):
    """A backend cannot run on this machine; the message says what is missing and how to fix it."""


class Backend(abc.ABC):
    """Holds a grid in whatever layout suits the device and steps it with a transition table.

    A backend knows nothing of scenes, files or pictures: it takes a grid and a table, runs
    ``n`` steps from step ``t`` with a seed, and gives the grid back.
    """

    name: ClassVar[str]

    @classmethod
    @abc.abstractmethod
    def probe(cls, automatic: bool = False) -> str:
        """Describe the device this backend would run on, or raise :class:`BackendUnavailable`
        (also, with ``automatic``, where it should not be chosen by ``backend="auto"``)."""

    @abc.abstractmethod
    def __init__(self, cells: np.ndarray, rules: Rules) -> None:
        """Take a validated ``uint8`` grid of shape ``(nz, ny, nx)`` and compiled rules."""

    @abc.abstractmethod
    def run(self, t: int, n: int, seed: int) -> None:
        """Advance the grid by steps ``t, t+1, ..., t+n-1``."""

    @abc.abstractmethod
    def get_cells(self) -> np.ndarray:
        """A fresh ``uint8`` copy of the grid, shape ``(nz, ny, nx)``."""

    @abc.abstractmethod
    def set_cells(self, cells: np.ndarray) -> None:
        """Replace the grid by a validated grid of the same shape."""

    def get_region(self, region: tuple[slice, slice, slice]) -> np.ndarray:
        """A copy of the grid over ``(z, y, x)`` slices (with steps of 1)."""
        return self.get_cells()[region]

    def set_region(self, region: tuple[slice, slice, slice], values: np.ndarray) -> None:
        """Write ``values`` over ``(z, y, x)`` slices of the grid."""
        cells = self.get_cells()
        cells[region] = values
        self.set_cells(cells)
