"""The base of the backends whose grid lives on a device (wgpu, cuda): the grid moves to and
from the host a layer at a time, and the passes run on the host where the device cannot run
them.

A backend whose table has aux bytes may keep each cell with its aux byte as one ``uint16`` (the
aux byte high, as the reference does): its layers then come and go that way, and this class
gives the cells and the aux bytes apart.
"""

from __future__ import annotations

import abc

import numpy as np

from ..core import cells_of, split, widen
from . import host_passes
from .base import Backend, region_corners


class LayeredBackend(Backend):
    """A backend whose grid lives on a device and moves to and from the host a layer at a
    time: regions (sources, the brush) copy only the layers they span, and where the passes
    run on the host (:mod:`grainfall.backends.host_passes`), they write back only the layers
    they changed."""

    @abc.abstractmethod
    def _read_layers(self, lo: int, hi: int) -> np.ndarray:
        """Grid layers ``lo .. hi - 1``: ``uint8``, ``(hi - lo, ny, nx)`` (or ``uint16``, each
        cell with its aux byte high)."""

    @abc.abstractmethod
    def _write_layers(self, layers: np.ndarray, z: int) -> None:
        """Write ``layers`` (as :meth:`_read_layers` gives them) as grid layers ``z .. z + k -
        1``."""

    def get_cells(self) -> np.ndarray:
        return cells_of(self._read_layers(0, self._shape[0]))

    def get_aux(self) -> np.ndarray:
        layers = self._read_layers(0, self._shape[0])
        if layers.dtype != np.uint16:
            return super().get_aux()
        return split(layers)[1]

    def set_aux(self, aux: np.ndarray) -> None:
        layers = self._read_layers(0, self._shape[0])
        if layers.dtype != np.uint16:
            super().set_aux(aux)
        self._write_layers(widen(layers & 0xFF, aux), 0)
        self._written((0, 0, 0), tuple(n - 1 for n in self._shape))

    def passes(self, t: int, seed: int) -> None:
        if not self._pass_needed():
            return
        layers = self._read_layers(0, self._shape[0])
        cells = cells_of(layers)
        aux = split(layers)[1] if layers.dtype == np.uint16 else None
        # the map of changed bricks serves the sliding pass alone (it costs a device read)
        slides = any(s.material in self.pass_materials for s in self._rules.sliding)
        awake = self._awake_bricks() if slides else None
        result = host_passes.run(cells, self._rules, t, seed, awake, self.pass_materials, aux)
        moved = result.moved
        if moved.size:
            lo, hi = int(moved[:, 0].min()), int(moved[:, 0].max()) + 1
            changed = cells[lo:hi] if aux is None else widen(cells[lo:hi], aux[lo:hi])
            self._write_layers(changed, lo)
        self._after_pass(result)

    def _pass_needed(self) -> bool:
        """Whether the levelling pass can change anything now (a backend that knows that
        nothing changed since a settled pass says no)."""
        return True

    def _awake_bricks(self) -> np.ndarray | None:
        """The bricks changed lately (:func:`grainfall.backends.host_passes.run`'s ``awake``),
        where the backend tracks them."""
        return None

    def _after_pass(self, result: host_passes.PassResult) -> None:
        """Called with what each levelling pass did."""

    def _written(self, lo: tuple[int, int, int], hi: tuple[int, int, int]) -> None:
        """Called after cells ``lo .. hi`` (inclusive corners, (z, y, x)) were written."""

    def _layer_span(self, region) -> tuple[int, int, tuple[slice, slice, slice]]:
        """The layers ``lo .. hi - 1`` that ``region`` spans, and the region within them."""
        zs = range(self._shape[0])[region[0]]
        lo, hi = (zs.start, zs.stop) if len(zs) else (0, 0)
        return lo, hi, (slice(0, hi - lo), region[1], region[2])

    def get_region(self, region):
        lo, hi, local = self._layer_span(region)
        return cells_of(self._read_layers(lo, hi)[local])

    def set_region(self, region, values, layers: np.ndarray | None = None):
        """(``layers``: the layers the region spans as they are now, where the caller holds
        them.) A cell written anew gets ``Rules.fresh_aux``; one written unchanged keeps its
        byte."""

        def written(old):
            if old.dtype == np.uint16:
                return self._rules.fresh_state(old, np.asarray(values))
            return np.broadcast_to(values, old.shape)

        self._put(region, written, layers)
        self._note_written(np.asarray(values), whole=False)

    def get_state(self, region):
        lo, hi, local = self._layer_span(region)
        return self._read_layers(lo, hi)[local].copy()

    def set_state(self, region, state):
        self._put(region, lambda old: state)
        self._note_written(cells_of(state), whole=False)

    def _put(self, region, new, layers: np.ndarray | None = None) -> None:
        """Write ``new(old)`` over ``region``, ``old`` its cells as :meth:`_read_layers` gives
        them (``layers``: the layers it spans, where the caller holds them)."""
        lo, hi, local = self._layer_span(region)
        if hi > lo:
            layers = (self._read_layers(lo, hi) if layers is None else layers).copy()
            layers[local] = new(layers[local])
            self._write_layers(layers, lo)
            corners = region_corners(self._shape, region)
            if corners:
                self._written(*corners)

    def edit_region(self, region, edit, aux=None):
        if aux is not None:  # through the states: the cells with their aux bytes
            return super().edit_region(region, edit, aux)
        lo, hi, local = self._layer_span(region)
        layers = self._read_layers(lo, hi).copy()  # once: the write below needs them too
        block = cells_of(layers[local])
        changed = edit(block)
        if changed:
            self.set_region(region, block, layers=layers)
        return changed
