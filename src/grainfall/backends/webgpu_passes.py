"""The wgpu backend's levelling and sliding passes on the device: ``passes.wgsl`` driven by the
pass program of :mod:`grainfall.backends.passes`.

A pass is encoded into the same queue as the steps around it, sends its two keys and reads
nothing back: every count it needs stays on the device (indirect dispatches). What the host
learns of it (whether a fluid may still move) it reads in :meth:`DevicePasses.live`, at a wait.
"""

from __future__ import annotations

import functools

import numpy as np

from ..core import SOLID_ID, padded_shape
from . import passes, shaders
from .passes import ARGS_WORDS, CTRL_LEVEL_KEY, CTRL_LIVE_OF, PARAMS, START, Layout
from .webgpu_bricks import PASSES as BRICK_PASSES

_PARAMS_BYTES = 4 * len(PARAMS)
_binding = functools.partial(shaders.binding, "passes.wgsl")


class DevicePasses:
    """The buffers and pipelines of the passes for one wgpu grid (one slab).

    ``cells`` and ``bricks`` are the backend's buffers (the padded grid, the brick states);
    ``grid`` its ``Grid`` uniform; ``every_brick``: the backend keeps no brick states (dense
    stepping).
    """

    def __init__(self, wgpu, device, rules, shape, cells, bricks, grid, traffic,
                 every_brick: bool) -> None:  # fmt: skip
        self._wgpu = wgpu
        self.device = device
        self._traffic = traffic
        layout = Layout(tuple(shape))
        usage = wgpu.BufferUsage
        storage = usage.STORAGE | usage.COPY_SRC | usage.COPY_DST

        def words(n: int):
            return device.create_buffer(size=4 * max(n, 4), usage=storage)

        table, _ = passes.tables(rules)
        self._buffers = {
            "cells": cells,
            "labels": words(layout.labels),
            "lists": words(layout.lists),
            "scratch": words(layout.scratch),
            "bricks": bricks,
            "tables": device.create_buffer_with_data(data=table, usage=usage.STORAGE),
            "args": device.create_buffer(size=4 * ARGS_WORDS, usage=storage | usage.INDIRECT),
            "G": grid,
        }
        self._owned = [self._buffers[k] for k in ("labels", "lists", "scratch", "tables", "args")]
        self.program = passes.program(rules, shape, every_brick)
        self._layouts = {writes: self._bind_layout(writes) for writes in (False, True)}
        module = device.create_shader_module(code=shaders.source("passes.wgsl"))
        entries = {(START.entry, False)} | {
            (d.entry, d.writes_args) for stage in self.program for d in stage.dispatches
        }
        self._pipelines = {
            entry: device.create_compute_pipeline(
                layout=device.create_pipeline_layout(bind_group_layouts=[self._layouts[writes]]),
                compute={"module": module, "entry_point": entry},
            )
            for entry, writes in entries
        }
        # every dispatch's parameters, once: a pass sends only its keys
        self.stride = max(256, device.limits["min-uniform-buffer-offset-alignment"])
        work = [START] + [d for stage in self.program for d in stage.dispatches]
        records = np.zeros((len(work), self.stride // 4), dtype=np.uint32)
        for i, dispatch in enumerate(work):
            records[i, : len(PARAMS)] = dispatch.fields()
        self._params = device.create_buffer_with_data(data=records, usage=usage.UNIFORM)
        self._owned.append(self._params)
        self._groups = None

    def _bind_layout(self, writes_args: bool):
        """Every binding of ``passes.wgsl``; ``args`` only where the kernel writes it (a
        kernel dispatched from ``args`` may not bind it)."""
        types = self._wgpu.BufferBindingType
        stage = self._wgpu.ShaderStage.COMPUTE
        entries = [{"binding": _binding("P"), "visibility": stage, "buffer": {"type": types.uniform,
                    "has_dynamic_offset": True, "min_binding_size": _PARAMS_BYTES}}]  # fmt: skip
        for name in self._buffers:
            if name == "args" and not writes_args:
                continue
            kind = {"tables": types.read_only_storage, "G": types.uniform}.get(name, types.storage)
            entries.append(
                {"binding": _binding(name), "visibility": stage, "buffer": {"type": kind}}
            )
        return self.device.create_bind_group_layout(entries=entries)

    def _bind_groups(self):
        if self._groups is None:
            self._groups = {}
            for writes, layout in self._layouts.items():
                entries = [{"binding": _binding("P"), "resource": {"buffer": self._params,
                            "offset": 0, "size": _PARAMS_BYTES}}]  # fmt: skip
                entries += [
                    {"binding": _binding(name), "resource": {"buffer": buffer}}
                    for name, buffer in self._buffers.items()
                    if name != "args" or writes
                ]
                self._groups[writes] = self.device.create_bind_group(layout=layout, entries=entries)
        return self._groups

    def encode(self, encoder, t: int, seed: int, present) -> None:
        """Encode the pass after step ``t`` over the materials ``present`` into ``encoder``
        (its keys are written to the queue now)."""
        self.device.queue.write_buffer(
            self._buffers["scratch"], 4 * CTRL_LEVEL_KEY, passes.keys(t, seed)
        )
        self._traffic.control += 8
        groups = self._bind_groups()
        work = [(0, START)]
        at = 1
        for stage in self.program:
            if stage.material in present:
                work += list(enumerate(stage.dispatches, at))
            at += len(stage.dispatches)
        compute = encoder.begin_compute_pass()
        for record, dispatch in work:
            compute.set_pipeline(self._pipelines[dispatch.entry])
            compute.set_bind_group(0, groups[dispatch.writes_args], [record * self.stride])
            if dispatch.indirect is None:
                compute.dispatch_workgroups(*dispatch.size)
            else:
                compute.dispatch_workgroups_indirect(self._buffers["args"], 4 * dispatch.indirect)
        compute.end()

    def live(self) -> np.ndarray:
        """Per material id, whether its last levelling pass found a source above an exit (so
        the next one may move it): bool, ``(8,)``. Read back: call it at a wait."""
        raw = self.device.queue.read_buffer(self._buffers["scratch"], 4 * CTRL_LIVE_OF, 32)
        self._traffic.control += 32
        return np.frombuffer(raw, dtype=np.uint32) != 0

    def close(self) -> None:
        for buffer in self._owned:
            buffer.destroy()
        self._owned, self._groups = [], None


def page_plan(rules, shape: tuple[int, int, int]) -> dict:
    """What the page needs to drive ``step.wgsl`` (sparse, one slab) and ``passes.wgsl`` as the
    wgpu backend does: buffer sizes in u32 words, the ``Grid`` uniform, the pass program and
    its tables (JSON)."""
    layout = Layout(tuple(int(n) for n in shape))
    padded = padded_shape(shape)
    table, _ = passes.tables(rules)
    # with aux bytes, they lie after the cells in their buffer (webgpu.py)
    aux_at = int(np.prod(padded)) // 4 if rules.has_aux else 0
    return {
        "padded": list(padded),
        "pad": SOLID_ID,  # what the border around the grid holds
        "words_per_row": padded[2] // 4,
        "step_params": list(shaders.STEP_PARAMS),  # the fields of a dispatch's Params
        "bindings": {
            shader.split(".")[0]: {n: i for i, n in enumerate(names)}
            for shader, names in shaders.BINDINGS.items()
        },
        "brick_passes": {name: list(bound) for name, bound in BRICK_PASSES.items()},
        "grid": layout.grid_words(padded[2] // 4, padded[1], rules.radix, aux_at).tolist(),
        "aux_at": aux_at,
        "momentum": rules.momentum is not None,  # step.wgsl's WITH_FALLS
        "reactions": rules.reactions is not None,  # step.wgsl's WITH_REACTIONS
        "heat": rules.heat is not None,  # step.wgsl's WITH_HEAT
        "fresh": [int(a) for a in rules.fresh_aux],  # a cell's aux byte when written anew
        "products": sorted(rules.products),  # materials a reaction makes: their passes run
        "bricks": layout.bricks,
        "brick_rows": layout.brick_rows,
        "brick_words": layout.brick_words,
        "labels": layout.labels,
        "lists": layout.lists,
        "scratch": layout.scratch,
        "args": ARGS_WORDS,
        "params": len(PARAMS),
        "keys_at": CTRL_LEVEL_KEY,
        "start": START.as_json(),
        "stages": [
            {"material": s.material, "dispatches": [d.as_json() for d in s.dispatches]}
            for s in passes.program(rules, shape, every_brick=False)
        ],
        "tables": table.tolist(),
    }
