"""The portable GPU backend: WebGPU compute shaders (``step.wgsl``) through wgpu-py.

Runs on Vulkan, Metal or DX12 GPUs, and on Mesa's lavapipe (a CPU implementation of Vulkan)
where there is none, which is how CI tests it. ``backend="auto"`` chooses it only for a real
GPU adapter.

Cells stay on the device between steps, padded like the cpu backend's grid (a solid layer on
every side, rows rounded up to 8 cells) and packed 4 to a ``u32``. Many steps are recorded in
one submission, and a call may return with up to 512 steps queued (``wait`` or any read
waits for them); cells come back only when asked for. The levelling and sliding passes run
on the device too (:mod:`grainfall.backends.webgpu_passes`), so steady stepping moves no
cells between host and device (:attr:`traffic` counts what moves). A grid larger than one
storage binding (``max-storage-buffer-binding-size``, 128 MiB on lavapipe) is cut into slabs
of whole layers, one buffer each; each slab also holds a copy of the next slab's first layer,
which is refreshed before a step whose blocks cross the cut and copied back after it. Such a
grid, and one whose pass buffers would not fit a binding, runs the passes on the host
(:mod:`grainfall.backends.host_passes`) and reads the grid back for each.

With aux bytes (momentum or heat), each cell's aux byte lies in the same buffer after the
cells, padded and packed alike (from word ``Grid.aux_at``), so the step and the passes move it
with its cell; such a grid must fit one slab.
"""

from __future__ import annotations

import functools
import os
import stat
import tempfile
from dataclasses import dataclass

import numpy as np

from ..core import SOLID_ID, offset, padded_shape, split, step_key, widen
from ..rules import Rules
from . import shaders
from .base import BackendUnavailable, block_layer_origin
from .bricks import (
    AWAKE,
    CHANGED_SHIFT,
    HOLDS_SHIFT,
    holds,
)
from .host_passes import PassResult
from .layered import LayeredBackend
from .passes import Layout
from .webgpu_bricks import DeviceBricks
from .webgpu_passes import DevicePasses

_INSTALL_HINT = (
    "install a GPU driver with Vulkan, Metal or DX12 support; on Linux without a GPU, "
    "Mesa's software driver works: apt-get install mesa-vulkan-drivers libvulkan1"
)
#: Bytes of a dispatch's Params (step.wgsl; shaders.STEP_PARAMS).
_PARAMS_BYTES = 4 * len(shaders.STEP_PARAMS)
_binding = functools.partial(shaders.binding, "step.wgsl")
_WORKGROUP = 64
_STEPS_PER_SUBMIT = 512


def _wgpu():
    try:
        import wgpu
    except ImportError as exc:
        raise BackendUnavailable(
            f"the wgpu backend needs wgpu-py: pip install wgpu ({exc})"
        ) from None
    return wgpu


def _private_runtime_dir() -> None:
    """Mesa's Vulkan drivers print an error whenever ``XDG_RUNTIME_DIR`` is missing or not a
    private folder; give this process one, so that probing for an adapter stays silent."""
    current = os.environ.get("XDG_RUNTIME_DIR")
    try:
        info = os.stat(current) if current else None
    except OSError:
        info = None
    if info is None or info.st_uid != os.getuid() or stat.S_IMODE(info.st_mode) != 0o700:
        os.environ["XDG_RUNTIME_DIR"] = tempfile.mkdtemp(prefix="grainfall-runtime-")


#: The GPU this process asked for by number (:func:`use_gpu`), or None for the preferred one.
_GPU_INDEX: int | None = None


def use_gpu(index: int) -> None:
    """Run this process's wgpu backends on GPU ``index``, modulo the number of GPUs, in the
    order the driver lists them (call it before the first wgpu backend is made: they share
    one device). A process of a distributed run takes the GPU of its rank on its machine;
    where no GPU is listed (a software adapter), the preferred adapter stays."""
    global _GPU_INDEX
    _GPU_INDEX = int(index)
    _adapter.cache_clear()  # probing may have picked the preferred one already


@functools.cache
def _adapter():
    """The preferred adapter, or raise :class:`BackendUnavailable` saying what is missing."""
    wgpu = _wgpu()
    _private_runtime_dir()
    try:
        if _GPU_INDEX is not None:
            gpus = [
                a for a in wgpu.gpu.enumerate_adapters_sync()
                if a.info["adapter_type"] in ("DiscreteGPU", "IntegratedGPU")
                and a.info["backend_type"] != "OpenGL"
            ]  # fmt: skip
            if gpus:
                return gpus[_GPU_INDEX % len(gpus)]
        adapter = wgpu.gpu.request_adapter_sync(power_preference="high-performance")
    except Exception as exc:  # wgpu raises plain RuntimeErrors when no driver loads
        reason = " ".join(str(exc).split())
        raise BackendUnavailable(f"no WebGPU adapter ({reason}); {_INSTALL_HINT}") from None
    if adapter is None:
        raise BackendUnavailable(f"no WebGPU adapter; {_INSTALL_HINT}")
    return adapter


@functools.cache
def _device():
    """The one device of this process, shared by every wgpu backend (a device per simulation
    would pile up: the viewer makes a new simulation at each reset)."""
    limits = _adapter().limits
    return _adapter().request_device_sync(
        required_limits={
            "max-storage-buffer-binding-size": limits["max-storage-buffer-binding-size"],
            "max-buffer-size": limits["max-buffer-size"],
        }
    )


def describe(adapter) -> str:
    info = adapter.info
    return f"{info['device']} ({info['backend_type']}, {info['adapter_type'].lower()} adapter)"


def is_software(adapter) -> bool:
    return adapter.info["adapter_type"].upper() == "CPU"


@dataclass(frozen=True)
class Slab:
    """Padded layers ``[first, last]`` in one buffer; it owns the blocks whose lower layer is
    in ``[first, last - 1]`` (``last`` is the next slab's first layer, or the top halo)."""

    first: int
    last: int


def plan_slabs(layers: int, layer_bytes: int, max_binding: int) -> list[Slab]:
    """Cut ``layers`` padded layers into slabs that fit ``max_binding`` bytes each."""
    per_slab = max_binding // layer_bytes
    if per_slab < 3:
        raise BackendUnavailable(
            f"one slab of 3 layers ({3 * layer_bytes} bytes) exceeds the device's storage "
            f"binding limit of {max_binding} bytes: the grid is too wide for this device"
        )
    slabs, first = [], 0
    while True:
        last = min(layers - 1, first + per_slab - 1)
        slabs.append(Slab(first, last))
        if last == layers - 1:
            return slabs
        first = last


class WgpuBackend(LayeredBackend):
    """WebGPU compute on the machine's GPU (or lavapipe)."""

    name = "wgpu"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        adapter = _adapter()
        if automatic and is_software(adapter):
            raise BackendUnavailable(f"{describe(adapter)} is a software adapter")
        return describe(adapter)

    def __init__(
        self,
        cells: np.ndarray,
        rules: Rules,
        max_binding: int | None = None,
        *,
        sparse: bool = True,
        z_origin: int = 0,
    ) -> None:
        """``max_binding`` lowers the bytes per storage buffer (to test slabs on any device).

        ``sparse`` holds for a grid that fits one storage binding (one slab).
        """
        self._jz_origin = block_layer_origin(z_origin)
        wgpu = _wgpu()
        adapter = _adapter()
        limits = adapter.limits
        binding_limit = limits["max-storage-buffer-binding-size"]
        buffer_limit = limits["max-buffer-size"]
        self._wgpu = wgpu
        self.device = _device()
        self.device_name = describe(adapter)
        self._rules = rules
        nz, ny, nx = cells.shape
        self._shape = (nz, ny, nx)
        self._padded = padded_shape(self._shape)
        self._words_per_row = self._padded[2] // 4
        layer_bytes = self._padded[1] * self._words_per_row * 4
        limit = min(binding_limit, buffer_limit, max_binding or binding_limit)
        self.slabs = plan_slabs(self._padded[0], layer_bytes, limit // 4 * 4)
        self._layer_bytes = layer_bytes
        #: The word of the buffer where the aux bytes begin (0: no aux bytes).
        self._aux_at = 0
        if rules.has_aux:
            grid_bytes = self._padded[0] * layer_bytes
            if len(self.slabs) > 1 or 2 * grid_bytes > limit:
                raise BackendUnavailable(
                    f"the wgpu backend steps momentum and heat only where the cells and their "
                    f"aux bytes fit one storage binding ({2 * grid_bytes} bytes, over {limit})"
                )
            self._aux_at = grid_bytes // 4
        usage = wgpu.BufferUsage
        self._buffers = [
            self.device.create_buffer(
                size=(s.last - s.first + 1) * layer_bytes * (2 if self._aux_at else 1),
                usage=usage.STORAGE | usage.COPY_SRC | usage.COPY_DST,
            )
            for s in self.slabs
        ]
        if rules.table.nbytes > min(binding_limit, buffer_limit):
            raise BackendUnavailable("the transition table exceeds the device's storage binding")
        self._table = self.device.create_buffer_with_data(data=rules.table, usage=usage.STORAGE)
        consts = shaders.step_consts(rules)
        self._consts = self.device.create_buffer_with_data(data=consts, usage=usage.STORAGE)
        self.sparse = sparse and len(self.slabs) == 1
        module = self.device.create_shader_module(code=shaders.source("step.wgsl"))
        self._bricks = DeviceBricks(
            wgpu, self.device, module, rules, self._shape, self._words_per_row,
            self._padded[1], self._buffers[0], len(self.slabs) == 1, self.sparse, self.traffic,
            self._consts, self._aux_at,
        )  # fmt: skip
        self._pipeline, self._layout = self._make_pipeline(module)
        self._params = None
        self._params_capacity = 0
        self._queued = 0  # steps submitted since the last wait
        self._groups = None  # bind groups, made again when the params buffer grows
        #: Why the passes run on the host (None: they run on the device).
        self.host_passes = self._host_passes_reason(limit)
        self._passes = None
        if self.host_passes is None and (rules.levelling or rules.sliding):
            self._passes = DevicePasses(
                wgpu, self.device, rules, self._shape, self._buffers[0], self._bricks.bricks,
                self._bricks.grid, self.traffic, every_brick=not self.sparse,
            )  # fmt: skip
        self._resting = False  # at the last wait: nothing awake, no fluid live, no write since
        self.set_cells(cells)

    def _host_passes_reason(self, binding_bytes: int) -> str | None:
        if len(self.slabs) > 1:
            return "the grid is cut into slabs"
        return Layout(self._shape).fits(binding_bytes)

    def _make_pipeline(self, module):
        wgpu = self._wgpu
        storage = wgpu.BufferBindingType
        stage = wgpu.ShaderStage.COMPUTE
        read = storage.read_only_storage
        kinds = {"cells": storage.storage, "table": read, "consts": read,
                 "bricks": storage.storage, "control": read, "G": storage.uniform}  # fmt: skip
        params = {"type": storage.uniform, "has_dynamic_offset": True,
                  "min_binding_size": _PARAMS_BYTES}  # fmt: skip
        layout = self.device.create_bind_group_layout(
            entries=[{"binding": _binding("P"), "visibility": stage, "buffer": params}]
            + [
                {"binding": _binding(name), "visibility": stage, "buffer": {"type": kind}}
                for name, kind in kinds.items()
            ]
        )
        pipeline = self.device.create_compute_pipeline(
            layout=self.device.create_pipeline_layout(bind_group_layouts=[layout]),
            compute={
                "module": module,
                "entry_point": "step_sparse" if self.sparse else "step",
                "constants": {
                    "WITH_AUX": int(self._aux_at != 0),
                    "WITH_FALLS": int(self._rules.momentum is not None),
                    "WITH_REACTIONS": int(self._rules.reactions is not None),
                    "WITH_HEAT": int(self._rules.heat is not None),
                },
            },
        )
        return pipeline, layout

    # --- stepping --------------------------------------------------------------------------

    def _dispatches(self, t: int, seed: int):
        """``(slab index, params, workgroup counts)`` of every dispatch of step ``t``."""
        nz, ny, nx = self._shape
        oz, oy, ox = offset(t)
        key = step_key(t, seed)
        nbz, nby = (nz + oz + 1) // 2, (ny + oy + 1) // 2
        # odd block origins (ox = 0) straddle words: even words, then odd words
        passes = [(2, 0), (2, 1)] if ox == 0 else [(1, 0)]
        for i, slab in enumerate(self.slabs):
            # blocks whose lower layer 1 - oz + 2 jz lies in [slab.first, slab.last - 1]
            jz_first = max(0, -(-(slab.first - (1 - oz)) // 2))
            jz_end = min(nbz, (slab.last - 1 - (1 - oz)) // 2 + 1)
            if jz_end <= jz_first:
                continue
            for stride, parity in passes:
                words_per_pass = self._words_per_row // stride
                fields = {
                    "key": key, "ox": ox, "oy": oy, "oz": oz, "parity": parity,
                    "jz_first": jz_first, "nbz": jz_end - jz_first, "nby": nby, "x_last": nx,
                    "words_per_row": self._words_per_row, "rows_per_layer": self._padded[1],
                    "layer_first": slab.first, "words_per_pass": words_per_pass,
                    "stride": stride, "sparse": int(self.sparse), "jz_origin": self._jz_origin,
                }  # fmt: skip
                params = [fields.get(name, 0) for name in shaders.STEP_PARAMS]
                groups = (-(-words_per_pass // _WORKGROUP), nby, jz_end - jz_first)
                yield i, params, groups

    def _crosses(self, t: int, cut: int) -> bool:
        """Whether a block of step ``t`` has its lower layer at ``cut - 1`` (spans the cut)."""
        oz = offset(t)[0]
        lower = cut - 1
        return lower >= 1 - oz and (lower - (1 - oz)) % 2 == 0

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        for start in range(t, t + n, _STEPS_PER_SUBMIT):
            self._submit(start, min(t + n, start + _STEPS_PER_SUBMIT), seed)
            self._queued += min(t + n, start + _STEPS_PER_SUBMIT) - start
            if self._queued >= _STEPS_PER_SUBMIT:  # never more than this many steps queued
                self.wait()

    def wait(self) -> None:
        self._sync()

    def _submit(self, t0: int, t1: int, seed: int) -> None:
        steps = [(t, list(self._dispatches(t, seed))) for t in range(t0, t1)]
        records = [params for _, dispatches in steps for _, params, _ in dispatches]
        stride = max(256, self.device.limits["min-uniform-buffer-offset-alignment"])
        data = np.zeros((len(records), stride // 4), dtype=np.uint32)
        data[:, :16] = np.array(records, dtype=np.uint64).astype(np.uint32)
        self._ensure_params(data.nbytes)
        self.device.queue.write_buffer(self._params, 0, data)
        self.traffic.control += data.nbytes
        groups = self._bind_groups()
        encoder = self.device.create_command_encoder()
        record = 0
        for t, dispatches in steps:
            cuts = [s.last for s in self.slabs[:-1] if self._crosses(t, s.last)]
            for i, slab in enumerate(self.slabs[:-1]):
                if slab.last in cuts:  # refresh slab i's copy of the next slab's first layer
                    encoder.copy_buffer_to_buffer(
                        self._buffers[i + 1],
                        0,
                        self._buffers[i],
                        (slab.last - slab.first) * self._layer_bytes,
                        self._layer_bytes,
                    )
            compute = encoder.begin_compute_pass()
            compute.set_pipeline(self._pipeline)
            for i, _, (gx, gy, gz) in dispatches:
                compute.set_bind_group(0, groups[i], [record * stride])
                if self.sparse:  # a workgroup per entry of the list that `plan` made
                    compute.dispatch_workgroups_indirect(self._bricks.control, 0)
                else:
                    compute.dispatch_workgroups(gx, gy, gz)
                record += 1
            if self.sparse:
                self._bricks.encode(compute, settle=True)
            compute.end()
            for i, slab in enumerate(self.slabs[:-1]):
                if slab.last in cuts:  # the blocks across the cut wrote slab i's copy
                    encoder.copy_buffer_to_buffer(
                        self._buffers[i],
                        (slab.last - slab.first) * self._layer_bytes,
                        self._buffers[i + 1],
                        0,
                        self._layer_bytes,
                    )
        self.device.queue.submit([encoder.finish()])

    def _ensure_params(self, nbytes: int) -> None:
        if nbytes > self._params_capacity:
            self._params_capacity = max(nbytes, 2 * self._params_capacity)
            self._params = self.device.create_buffer(
                size=self._params_capacity,
                usage=self._wgpu.BufferUsage.UNIFORM | self._wgpu.BufferUsage.COPY_DST,
            )
            self._groups = None

    def _bind_groups(self):
        if self._groups is None:
            params = {"buffer": self._params, "offset": 0, "size": _PARAMS_BYTES}
            shared = {"table": self._table, "consts": self._consts, "bricks": self._bricks.bricks,
                      "control": self._bricks.control, "G": self._bricks.grid}  # fmt: skip
            self._groups = [
                self.device.create_bind_group(
                    layout=self._layout,
                    entries=[{"binding": _binding("P"), "resource": params}]
                    + [
                        {"binding": _binding(name), "resource": {"buffer": buffer}}
                        for name, buffer in {"cells": cells, **shared}.items()
                    ],
                )
                for cells in self._buffers
            ]
        return self._groups

    # --- sparse stepping -------------------------------------------------------------------

    def _written(self, lo, hi):
        self._resting = False
        if self.sparse:
            self._bricks.wake_box(lo, hi)

    def passes(self, t: int, seed: int) -> None:
        if self._passes is None:
            super().passes(t, seed)  # on the host
            return
        encoder = self.device.create_command_encoder()
        self._passes.encode(encoder, t, seed, self.pass_materials)
        if self.sparse:  # the bricks the pass changed wake, and the next step is planned
            compute = encoder.begin_compute_pass()
            self._bricks.encode(compute, marked=True)
            compute.end()
        self.device.queue.submit([encoder.finish()])

    def _after_pass(self, result: PassResult) -> None:
        woken = np.concatenate([result.moved, result.waiting])
        if self.sparse and woken.size:  # the host passes' moves (and waits) wake their bricks
            self._bricks.mark(woken)

    def _awake_bricks(self) -> np.ndarray | None:
        return self._bricks.changed_lately() if self.sparse else None

    def _at_rest(self) -> bool:
        return self._resting

    @property
    def activity_bytes(self) -> int:
        """Bytes of the activity map on the device (0 without ``sparse``)."""
        return 4 * self._bricks.words if self.sparse else 0

    @property
    def awake_fraction(self) -> float:
        return self._bricks.awake_fraction() if self.sparse else 1.0

    def _sync(self) -> None:
        """Wait for submitted work, reading back what says whether the grid is at rest (a
        read is the reliable way to wait in wgpu-py): nothing awake for the next step, and no
        fluid that the passes could still move."""
        self._queued = 0
        if not (self.sparse and self._passes):
            self.device.queue.read_buffer(self._buffers[0], 0, 4)
            self.traffic.control += 4
            return
        awake_rows = self._bricks.awake_rows()
        live = self._passes.live()
        fluids = {f.material for f in self._rules.levelling} & self.pass_materials
        self._resting = awake_rows == 0 and not any(live[m] for m in fluids)

    # --- cells in and out ------------------------------------------------------------------

    def _read_layers(self, lo: int, hi: int) -> np.ndarray:
        """Grid layers ``lo .. hi - 1`` (uint8, (k, ny, nx); with momentum uint16, each cell
        with its aux byte high), read from the slabs that own them (a slab owns its layers but
        the last, which is the next slab's first)."""
        cells = self._read_padded(lo, hi)
        if self._aux_at:
            cells = widen(cells, self._read_padded(lo, hi, aux=True))
        return cells

    def get_aux(self) -> np.ndarray:
        if not self._aux_at:
            return super().get_aux()
        return self._read_padded(0, self._shape[0], aux=True).copy()  # the bytes alone

    def _read_padded(self, lo: int, hi: int, aux: bool = False) -> np.ndarray:
        """The cells (or, with ``aux``, the aux bytes) of grid layers ``lo .. hi - 1``."""
        _, ny, nx = self._shape
        want_lo, want_hi = lo + 1, hi + 1  # padded layer numbers
        parts = []
        for slab, buffer in zip(self.slabs, self._buffers, strict=True):
            owned_end = slab.last + (1 if slab is self.slabs[-1] else 0)
            a, b = max(want_lo, slab.first), min(want_hi, owned_end)
            if a >= b:
                continue
            raw = self.device.queue.read_buffer(
                buffer,
                (a - slab.first) * self._layer_bytes + (4 * self._aux_at if aux else 0),
                (b - a) * self._layer_bytes,
            )
            self.traffic.cells += (b - a) * self._layer_bytes
            parts.append(np.frombuffer(raw, dtype=np.uint8).reshape(b - a, *self._padded[1:]))
        padded = np.concatenate(parts) if parts else np.empty((0, *self._padded[1:]), np.uint8)
        return padded[:, 1 : ny + 1, 1 : nx + 1]

    def close(self) -> None:
        """Release the grid's buffers (the device stays, shared by the process)."""
        if self._buffers:
            self._sync()  # no queued step may still use them
        if self._passes is not None:
            self._passes.close()
            self._passes = None
        for buffer in (*self._buffers, self._table, self._consts, self._params):
            if buffer is not None:
                buffer.destroy()
        if self._bricks is not None:
            self._bricks.close()
        self._buffers, self._table, self._consts, self._params = [], None, None, None
        self._bricks = self._groups = None

    def set_cells(self, cells: np.ndarray) -> None:
        nz, ny, nx = self._shape
        padded = np.full(self._padded, SOLID_ID, dtype=np.uint8)
        padded[1 : nz + 1, 1 : ny + 1, 1 : nx + 1] = cells
        if self._aux_at:  # a cell written unchanged keeps its aux byte, one anew is fresh
            old = self._read_layers(0, nz)
            aux = np.zeros(self._padded, dtype=np.uint8)
            aux[1 : nz + 1, 1 : ny + 1, 1 : nx + 1] = self._rules.fresh_state(old, cells) >> 8
            self._write_padded(aux, 0, aux=True)
        self._write_padded(padded, 0)
        self._note_written(cells, whole=True)
        self._resting = False
        if self.sparse:  # every brick awake, changed, and holding what it holds
            states = AWAKE | (0xFF << CHANGED_SHIFT) | (holds(cells) << HOLDS_SHIFT)
            self._bricks.set_states(states.astype(np.uint32))

    def _write_layers(self, layers: np.ndarray, z: int) -> None:
        """Write grid layers ``z .. z + len(layers) - 1`` (as :meth:`_read_layers` gives
        them)."""
        _, ny, nx = self._shape
        cells, aux = split(layers) if layers.dtype == np.uint16 else (layers, None)
        padded = np.full((len(layers), *self._padded[1:]), SOLID_ID, dtype=np.uint8)
        padded[:, 1 : ny + 1, 1 : nx + 1] = cells
        self._write_padded(padded, z + 1)
        if aux is not None:
            padded[:] = 0
            padded[:, 1 : ny + 1, 1 : nx + 1] = aux
            self._write_padded(padded, z + 1, aux=True)

    def _write_padded(self, padded: np.ndarray, first: int, aux: bool = False) -> None:
        """Write padded layers ``first ..`` (or, with ``aux``, their aux bytes) to every
        buffer that stores them (a layer at a slab cut is in two)."""
        lo, hi = first, first + len(padded)
        for slab, buffer in zip(self.slabs, self._buffers, strict=True):
            a, b = max(lo, slab.first), min(hi, slab.last + 1)
            if a < b:
                offset_bytes = (a - slab.first) * self._layer_bytes
                offset_bytes += 4 * self._aux_at if aux else 0
                self.device.queue.write_buffer(buffer, offset_bytes, padded[a - lo : b - lo])
                self.traffic.cells += (b - a) * self._layer_bytes
