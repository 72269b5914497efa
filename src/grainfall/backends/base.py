"""The interface every backend implements."""

from __future__ import annotations

import abc
from typing import ClassVar

import numpy as np

from ..core import segments
from ..errors import GrainfallError
from ..rules import Rules
from .levelling import has_fluid


class BackendUnavailable(GrainfallError, RuntimeError):
    """A backend cannot run on this machine; the message says what is missing and how to fix it."""


class Backend(abc.ABC):
    """Holds a grid in whatever layout suits the device and steps it with a transition table.

    A backend knows nothing of scenes, files or pictures: it takes a grid and a table, runs
    ``n`` steps from step ``t`` with a seed, and gives the grid back. A step is a block step and,
    one step in ``LEVEL_EVERY``, the levelling pass (:mod:`grainfall.backends.reference`):
    subclasses implement both, and :meth:`run` calls them in order.

    Every write goes through :meth:`set_cells` or :meth:`set_region`, which call
    :meth:`_note_written`; steps conserve every count, so :attr:`holds_fluid` stays exact and
    the pass, a no-op without liquids and gases, is skipped then.
    """

    name: ClassVar[str]
    holds_fluid: bool = False

    @classmethod
    @abc.abstractmethod
    def probe(cls, automatic: bool = False) -> str:
        """Describe the device this backend would run on, or raise :class:`BackendUnavailable`
        (also, with ``automatic``, where it should not be chosen by ``backend="auto"``)."""

    @abc.abstractmethod
    def __init__(self, cells: np.ndarray, rules: Rules) -> None:
        """Take a validated ``uint8`` grid of shape ``(nz, ny, nx)`` and compiled rules."""

    def run(self, t: int, n: int, seed: int) -> None:
        """Advance the grid by steps ``t, t+1, ..., t+n-1``."""
        if not self.holds_fluid:
            self.run_blocks(t, n, seed)
            return
        for first, count, then_level in segments(t, n):
            self.run_blocks(first, count, seed)
            if then_level:
                self.level(first + count - 1, seed)

    @abc.abstractmethod
    def run_blocks(self, t: int, n: int, seed: int) -> None:
        """The block steps of steps ``t .. t+n-1``, with no levelling pass among them."""

    @abc.abstractmethod
    def level(self, t: int, seed: int) -> None:
        """The levelling pass after step ``t``."""

    def _note_written(self, values: np.ndarray, whole: bool) -> None:
        """Keep :attr:`holds_fluid` true to the grid after ``values`` were written to it
        (``whole``: they are the whole grid)."""
        fluid = has_fluid(values, self._rules)
        self.holds_fluid = fluid if whole else self.holds_fluid or fluid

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
