"""The interface every backend implements."""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..core import segments
from ..errors import GrainfallError
from ..rules import Rules


def check_region(region: object) -> None:
    """Raise unless ``region`` is three slices ``(z, y, x)`` with steps of 1 (a reversed or
    strided slice would write cells that the wake box of its corners misses)."""
    if not (isinstance(region, tuple) and len(region) == 3
            and all(isinstance(r, slice) for r in region)):  # fmt: skip
        raise TypeError(f"a region is a tuple of 3 slices (z, y, x), got {region!r}")
    for axis, r in zip("zyx", region, strict=True):
        if r.step not in (None, 1):
            raise ValueError(f"the region's {axis} slice {r} has step {r.step}: only steps of 1")


def region_corners(shape, region) -> tuple[tuple[int, ...], tuple[int, ...]] | None:
    """The inclusive corners ``(lo, hi)`` (z, y, x) of ``region`` (slices with steps of 1) of a
    grid of ``shape``, or None where it is empty."""
    spans = [range(int(n))[r] for n, r in zip(shape, region, strict=True)]
    if not all(len(span) for span in spans):
        return None
    return tuple(span.start for span in spans), tuple(span.stop - 1 for span in spans)


def block_layer_origin(z_origin: int) -> int:
    """The block layer index, in the whole grid, of block layer 0 of a part of it that starts
    at layer ``z_origin``. Only an even origin keeps the blocks of every offset aligned with
    the whole grid's."""
    if isinstance(z_origin, bool) or not isinstance(z_origin, int | np.integer):
        raise TypeError(f"z_origin must be an integer, got {z_origin!r}")
    if z_origin < 0 or z_origin % 2:
        raise ValueError(f"z_origin must be an even layer >= 0, got {z_origin}")
    return int(z_origin) // 2


@dataclass
class Traffic:
    """Bytes a backend moved between the host and its device (zero for one whose grid lives
    on the host): ``cells``, grid layers read or written (the whole grid, regions); ``control``,
    everything else (step and pass parameters, brick states, status words)."""

    cells: int = 0
    control: int = 0


class BackendUnavailable(GrainfallError, RuntimeError):
    """A backend cannot run on this machine; the message says what is missing and how to fix it."""


class Backend(abc.ABC):
    """Holds a grid in whatever layout suits the device and steps it with a transition table.

    A backend knows nothing of scenes, files or pictures: it takes a grid and a table, runs
    ``n`` steps from step ``t`` with a seed, and gives the grid back. A step is a block step and,
    one step in ``LEVEL_EVERY``, the levelling pass (:mod:`grainfall.backends.reference`):
    subclasses implement both, and :meth:`run` calls them in order.

    Every write goes through :meth:`set_cells` or :meth:`set_region`, which call
    :meth:`_note_written`; steps conserve every count but what reactions make, and those
    count as present (:attr:`grainfall.rules.Rules.products`), so :attr:`pass_materials` stays
    true, and the passes, no-ops without liquids, gases and grains with an angle of repose,
    are skipped then (and for each of them absent).
    """

    name: ClassVar[str]
    #: The ids of the materials the passes move (fluids, grains with an angle of repose) that
    #: the grid holds (or held before a region was written over them).
    pass_materials: frozenset[int] = frozenset()
    #: What moved between the host and the device so far (a GPU backend counts it).
    traffic: Traffic

    def __new__(cls, *args, **kwargs):
        backend = super().__new__(cls)
        backend.traffic = Traffic()
        return backend

    @property
    def holds_pass_materials(self) -> bool:
        """Whether the grid holds a material that the levelling or sliding pass moves."""
        return bool(self.pass_materials)

    @classmethod
    @abc.abstractmethod
    def probe(cls, automatic: bool = False) -> str:
        """Describe the device this backend would run on, or raise :class:`BackendUnavailable`
        (also, with ``automatic``, where it should not be chosen by ``backend="auto"``)."""

    @abc.abstractmethod
    def __init__(
        self, cells: np.ndarray, rules: Rules, *, sparse: bool = True, z_origin: int = 0
    ) -> None:
        """Take a validated ``uint8`` grid of shape ``(nz, ny, nx)`` and compiled rules.

        ``sparse``: skip regions where no block can change, where the backend can (the same
        result either way); backends that cannot ignore it. ``z_origin`` (even): the grid is
        the layers from ``z_origin`` up of a larger grid (a process's part of a distributed
        run), so its blocks draw the hashes of that grid's block layers
        (:func:`block_layer_origin`).
        """

    def run(self, t: int, n: int, seed: int, wait: bool = True, passes: bool = True) -> None:
        """Advance the grid by steps ``t, t+1, ..., t+n-1``; with ``wait``, return when they
        are done (a GPU backend may otherwise return with them queued: reading cells waits).

        ``passes=False`` runs the block steps alone, to measure what the passes cost (the
        physics is then not the model's: liquids do not level, heaps stand at 45 degrees).
        """
        if not passes or not self.holds_pass_materials or self._at_rest():
            self.run_blocks(t, n, seed)
        else:
            for first, count, then_level in segments(t, n):
                self.run_blocks(first, count, seed)
                if then_level:
                    self.passes(first + count - 1, seed)
        if wait:
            self.wait()

    def _at_rest(self) -> bool:
        """Whether no block step and no pass can change a cell until a cell is written (a
        backend that knows it says so: its steps are then skipped whole)."""
        return False

    def wait(self) -> None:  # noqa: B027 - backends that step on the host are always done
        """Return when every step asked for is done."""

    @abc.abstractmethod
    def run_blocks(self, t: int, n: int, seed: int) -> None:
        """The block steps of steps ``t .. t+n-1``, with no levelling pass among them (a GPU
        backend may return before they are done: :meth:`wait`)."""

    @abc.abstractmethod
    def passes(self, t: int, seed: int) -> None:
        """The passes after step ``t`` (one in ``LEVEL_EVERY``): the levelling pass of each
        fluid, then the sliding pass, as :func:`grainfall.backends.reference.passes`
        specifies."""

    def _note_written(self, values: np.ndarray, whole: bool) -> None:
        """Keep :attr:`pass_materials` true to the grid after ``values`` were written to it
        (``whole``: they are the whole grid)."""
        written = self._rules.pass_materials_in(values)
        self.pass_materials = written if whole else self.pass_materials | written

    @abc.abstractmethod
    def get_cells(self) -> np.ndarray:
        """A fresh ``uint8`` copy of the grid, shape ``(nz, ny, nx)``."""

    @abc.abstractmethod
    def set_cells(self, cells: np.ndarray) -> None:
        """Replace the grid by a validated grid of the same shape."""

    def get_aux(self) -> np.ndarray:
        """A fresh copy of the aux bytes (:data:`~grainfall.core.AUX_DTYPE`, ``(nz, ny, nx)``)
        of a grid that carries them (a table with momentum)."""
        raise NotImplementedError(f"backend {self.name!r} carries no aux bytes")

    def set_aux(self, aux: np.ndarray) -> None:
        """Replace the aux bytes by validated ones of the grid's shape (see :meth:`get_aux`)."""
        raise NotImplementedError(f"backend {self.name!r} carries no aux bytes")

    @property
    def awake_fraction(self) -> float:
        """The share of the grid that the next step reads: below 1 where settled regions
        sleep (``sparse``)."""
        return 1.0

    @property
    def activity_bytes(self) -> int:
        """Bytes of the map of settled regions (0 without ``sparse``)."""
        return 0

    def close(self) -> None:  # noqa: B027 - most backends hold nothing to release
        """Release what the backend holds on its device; it is not used afterwards."""

    def get_region(self, region: tuple[slice, slice, slice]) -> np.ndarray:
        """A copy of the grid over ``(z, y, x)`` slices (with steps of 1)."""
        return self.get_cells()[region]

    def set_region(self, region: tuple[slice, slice, slice], values: np.ndarray) -> None:
        """Write ``values`` over ``(z, y, x)`` slices of the grid."""
        cells = self.get_cells()
        cells[region] = values
        self.set_cells(cells)

    @abc.abstractmethod
    def get_state(self, region: tuple[slice, slice, slice]) -> np.ndarray:
        """A copy of the cells over ``(z, y, x)`` slices with their aux bytes: ``uint16``, each
        cell's aux byte high (:func:`~grainfall.core.widen`), where the table has aux bytes;
        else the ``uint8`` cells, as :meth:`get_region` gives them."""

    @abc.abstractmethod
    def set_state(self, region: tuple[slice, slice, slice], state: np.ndarray) -> None:
        """Write ``state`` (as :meth:`get_state` gives it) over ``(z, y, x)`` slices: the
        cells and their aux bytes as they are (a halo layer, a cell a pass moved)."""

    def edit_region(
        self,
        region: tuple[slice, slice, slice],
        edit: Callable[[np.ndarray], int],
        aux: int | None = None,
    ) -> int:
        """Let ``edit`` change a copy of the cells over ``region`` in place and return how many
        it changed, and write them back if any (a device backend moves the region's layers
        once each way); returns that count. ``aux``: the aux byte of the cells it changes (an
        emitter's energy; None: ``Rules.fresh_aux``, as :meth:`set_region` gives)."""
        if aux is not None:
            state = self.get_state(region)
            before = state & 0xFF
            block = before.astype(np.uint8)
            changed = edit(block)
            if changed:
                anew = np.uint16(aux) << np.uint16(8) | block.astype(np.uint16)
                self.set_state(region, np.where(before == block, state, anew))
            return changed
        block = self.get_region(region)
        changed = edit(block)
        if changed:
            self.set_region(region, block)
        return changed
