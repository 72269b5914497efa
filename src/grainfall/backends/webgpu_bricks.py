"""The wgpu backend's brick states on the device: the buffers of ``step.wgsl``'s sparse
stepping and the passes over bricks that keep them.

``bricks`` holds a state word per brick (:mod:`grainfall.backends.bricks`; the passes read
and write it too), ``control`` the list of brick spans the next step dispatches (and the box
the host wrote, for ``wake``), ``quiet`` the bits of :attr:`~grainfall.rules.Rules.quiet`,
and ``grid`` the ``Grid`` uniform. After a step ``settle`` lets calm bricks sleep, ``wake``
wakes the box the host wrote, ``wake_marked`` the bricks a pass changed, and ``plan`` and
``finish`` size the next step's dispatches. A grid cut into several slabs steps densely: it
gets tiny stand-ins (the step shader binds them all the same) and no brick passes.
"""

from __future__ import annotations

import numpy as np

from ..rules import Rules
from .base import Traffic
from .bricks import AWAKE, HOLDS_SHIFT, MARKED, brick_counts, bricks_box, bricks_of
from .passes import Layout
from .shaders import binding

#: The brick passes of ``step.wgsl``, in the order of :attr:`DeviceBricks._passes`, with the
#: bindings each uses (``shaders.BINDINGS``; ``control_out`` is the ``control`` buffer).
PASSES = {
    "settle": ("cells", "consts", "bricks", "quiet", "G"),
    "plan": ("bricks", "G"),
    "finish": ("bricks", "control_out", "G"),
    "wake": ("cells", "bricks", "G"),
    "wake_marked": ("bricks", "G"),
}
_WORKGROUP = 64


def quiet_words(rules: Rules) -> np.ndarray:
    """:attr:`~grainfall.rules.Rules.quiet` as ``step.wgsl`` reads it: bit ``i`` of the
    table's entry ``i``, little-endian, in uint32 words."""
    bits = np.packbits(rules.quiet, bitorder="little")
    return np.concatenate([bits, np.zeros(-bits.size % 4, np.uint8)]).view(np.uint32)


class DeviceBricks:
    """The brick states of one grid on one device: whole where the grid is one slab (the
    passes on the device read them), with the brick passes where it also steps sparsely
    (``sparse``: only its awake bricks). ``consts``: the step's (``shaders.step_consts``);
    ``aux_at``: the word of ``cells`` where the aux bytes begin (0: none), for the ``Grid``
    uniform."""

    def __init__(self, wgpu, device, module, rules: Rules, shape, words_per_row: int,
                 rows_per_layer: int, cells, one_slab: bool, sparse: bool,
                 traffic: Traffic, consts, aux_at: int = 0) -> None:  # fmt: skip
        usage = wgpu.BufferUsage
        self.device, self.shape, self.traffic = device, shape, traffic
        self.count = int(np.prod(brick_counts(shape))) if one_slab else 1
        self.words = Layout(shape).brick_words if one_slab else 16
        grid = Layout(shape).grid_words(words_per_row, rows_per_layer, rules.radix, aux_at)
        self.grid = device.create_buffer_with_data(data=grid, usage=usage.UNIFORM)
        self.bricks = device.create_buffer(
            size=4 * self.words, usage=usage.STORAGE | usage.COPY_SRC | usage.COPY_DST
        )
        self.control = device.create_buffer(
            size=12 * 4, usage=usage.STORAGE | usage.INDIRECT | usage.COPY_DST | usage.COPY_SRC
        )
        bits = quiet_words(rules) if sparse else np.zeros(1, np.uint32)
        self.quiet = device.create_buffer_with_data(data=bits, usage=usage.STORAGE)
        self._passes = []
        if sparse:
            resources = {"cells": cells, "consts": consts, "bricks": self.bricks,
                         "quiet": self.quiet, "control_out": self.control,
                         "G": self.grid}  # fmt: skip
            for entry, bound in PASSES.items():
                pipeline = device.create_compute_pipeline(
                    layout=wgpu.AutoLayoutMode.auto,
                    compute={"module": module, "entry_point": entry},
                )
                group = device.create_bind_group(
                    layout=pipeline.get_bind_group_layout(0),
                    entries=[
                        {"binding": binding("step.wgsl", b), "resource": {"buffer": resources[b]}}
                        for b in bound
                    ],
                )
                self._passes.append((pipeline, group))

    def encode(self, compute, settle: bool = False, wake: int = 0, marked: bool = False) -> None:
        """Encode ``settle`` (with ``settle``), ``wake`` (over ``wake`` bricks) or
        ``wake_marked`` (with ``marked``), then ``plan`` and ``finish``, into a compute pass."""
        nbrz, nbry, _ = brick_counts(self.shape)
        per_row = -(-(nbrz * nbry) // _WORKGROUP)
        per_brick = -(-self.count // _WORKGROUP)
        settle_pass, plan_pass, finish_pass, wake_pass, wake_marked_pass = range(len(PASSES))
        order = [(settle_pass, per_brick)] if settle else []
        order += [(wake_pass, -(-wake // _WORKGROUP))] if wake else []
        order += [(wake_marked_pass, per_brick)] if marked else []
        for k, size in [*order, (plan_pass, per_row), (finish_pass, 1)]:
            pipeline, group = self._passes[k]
            compute.set_pipeline(pipeline)
            compute.set_bind_group(0, group)
            compute.dispatch_workgroups(size)

    def submit(self, wake: int = 0, marked: bool = False) -> None:
        """Wake ``wake`` bricks (the box the host wrote) or the marked ones, then plan the
        next step."""
        encoder = self.device.create_command_encoder()
        compute = encoder.begin_compute_pass()
        self.encode(compute, wake=wake, marked=marked)
        compute.end()
        self.device.queue.submit([encoder.finish()])

    def states(self) -> np.ndarray:
        """Each brick's state word (uint32, (nbrz, nbry, nbrx); grainfall.backends.bricks)."""
        raw = self.device.queue.read_buffer(self.bricks, 0, 4 * self.count)
        self.traffic.control += 4 * self.count
        return np.frombuffer(raw, dtype=np.uint32).reshape(brick_counts(self.shape)).copy()

    def set_states(self, states: np.ndarray) -> None:
        """Write every brick's state, and plan the next step from the awake ones."""
        self.device.queue.write_buffer(self.bricks, 0, states.astype(np.uint32))
        counters = np.zeros(1, dtype=np.uint32)  # the length of the list being made
        self.device.queue.write_buffer(self.bricks, 4 * self.count, counters)
        self.traffic.control += states.nbytes + counters.nbytes
        self.submit()

    def wake_box(self, lo, hi) -> None:
        """Wake the bricks of cells ``lo .. hi`` (inclusive corners, (z, y, x)) on the
        device: no round trip for a source's region."""
        box = bricks_box(lo, hi)
        first, size = [s.start for s in box], [s.stop - s.start for s in box]
        words = np.array([*first, *size], dtype=np.uint32)
        self.device.queue.write_buffer(self.bricks, 4 * (self.count + 1), words)
        self.traffic.control += words.nbytes
        self.submit(wake=int(np.prod(size)))

    def mark(self, moved: np.ndarray) -> None:
        """Wake the bricks of the cells ``moved`` (``(k, 3)`` (z, y, x)) that a pass on the
        host changed, as changed and possibly holding any material."""
        states = self.states()
        states[bricks_of(moved)] |= MARKED | (0xFF << HOLDS_SHIFT)
        self.device.queue.write_buffer(self.bricks, 0, states)
        self.traffic.control += states.nbytes
        self.submit(marked=True)

    def changed_lately(self) -> np.ndarray:
        """Per brick, 1 where it is awake or marked: uint8, (nbrz, nbry, nbrx)."""
        return ((self.states() & (AWAKE | MARKED)) != 0).astype(np.uint8)

    def awake_fraction(self) -> float:
        return float(np.count_nonzero(self.states() & AWAKE)) / self.count

    def awake_rows(self) -> int:
        """How many rows of bricks the next step dispatches (a read: it waits for the
        device)."""
        self.traffic.control += 4
        return int(np.frombuffer(self.device.queue.read_buffer(self.control, 12, 4), np.uint32)[0])

    def close(self) -> None:
        for buffer in (self.bricks, self.control, self.quiet, self.grid):
            buffer.destroy()
        self._passes = []
