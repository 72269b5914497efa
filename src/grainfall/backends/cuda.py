"""The NVIDIA backend: CUDA kernels written with numba-cuda.

Chosen over CuPy with a CUDA C kernel because numba-cuda keeps the kernel in the same Python
dialect as the cpu backend (the same hash, the same index and permutation code), and because its
CUDA simulator (``NUMBA_ENABLE_CUDASIM=1``) runs the very same kernel on a CPU, which is how CI
checks bit equality without a GPU.

Cells stay on the device, padded like the cpu backend's grid (a solid layer on every side) so
that every block is an interior block. One thread handles one 2x2x2 block; one launch is one
step, and the launches of a :meth:`~CudaBackend.run_blocks` call are queued without waiting.
Uniform blocks are skipped before any hash or look-up. The levelling and sliding passes run
on the device too (:mod:`grainfall.backends.cuda_passes`, the twin of the wgpu backend's
``passes.wgsl``), so steady stepping moves no cells between host and device (:attr:`traffic`
counts what does); regions (sources, the brush) copy only the layers they span.

With aux bytes (momentum or heat) the device grid is ``uint16``, a cell and its aux
byte as one (as the reference keeps them), so that every kernel, the passes' included, moves
the byte with its cell; the fall itself is the cpu backend's numba code, compiled for the
device, and so are a table's reactions and heat (``cpu._react`` and ``cpu._conduct``, on the
cells and aux bytes apart).

``backend="auto"`` prefers this backend on a machine with an NVIDIA GPU; the simulator is
never chosen automatically.
"""

from __future__ import annotations

import numpy as np
from numba import config, cuda

from ..core import (
    FALL_GAIN,
    HEAT_SALT,
    IDENTITY,
    REACTION_SALT,
    SOLID_ID,
    SYMMETRIES,
    THRESHOLD_SHIFT,
    offset,
    step_key,
)
from ..rules import Rules
from . import cpu, hashing
from .base import BackendUnavailable, block_layer_origin
from .cuda_passes import CudaPasses
from .layered import LayeredBackend
from .passes import Layout

_INSTALL_HINT = (
    "the cuda backend needs an NVIDIA GPU with its driver and numba-cuda (pip install numba-cuda)"
)
_THREADS = (32, 4, 2)  # threads per CUDA block along (jx, jy, jz)
_SIMULATOR_THREADS = (4, 2, 2)  # the simulator runs a Python thread per CUDA thread


def _simulated() -> bool:
    return bool(config.ENABLE_CUDASIM)


# the cpu kernels' mix32 and fall, compiled for the device from the same Python source
_mix32 = cuda.jit(device=True, inline=True)(hashing.mix32.py_func)
_age_falls = cuda.jit(device=True, inline=True)(cpu._age_falls.py_func)
_permute_falls = cuda.jit(device=True, inline=True)(cpu._permute_falls.py_func)
_store_falls = cuda.jit(device=True, inline=True)(cpu._store_falls.py_func)
_react = cuda.jit(device=True, inline=True)(cpu._react.py_func)
_conduct = cuda.jit(device=True, inline=True)(cpu._conduct.py_func)


@cuda.jit
def _step(grid, nbz, nby, nbx, jz_origin, oz, oy, ox, key, table, symmetries, weights, falls,
          reactions, heat):  # fmt: skip
    """One step's blocks, one per thread: ``grid`` is the padded grid (uint8, (nz+2, ny+2,
    nx+2); with aux bytes uint16, each cell's aux byte high); ``weights[s, p]`` the base-radix
    weight of physical cell ``p`` under symmetry ``s``; ``falls``: ``Momentum.movers``,
    ``Momentum.sinks_into`` as uint8 (empty without momentum), ``FALL_GAIN`` and
    ``Momentum.rubs`` as uint8;
    ``reactions``: ``Rules.reactions`` (empty without reactions); ``heat``: the cpu backend's
    tables of heat (``cpu._heat_tables``; empty without heat)."""
    jx, jy, jz = cuda.grid(3)
    if jx >= nbx or jy >= nby or jz >= nbz:
        return
    movers = falls[0]
    momentum = movers.size > 0
    reacting = reactions.size > 0
    heating = heat[1].size > 0
    z, y, x = 1 - oz + 2 * jz, 1 - oy + 2 * jy, 1 - ox + 2 * jx
    v = cuda.local.array(8, dtype=np.uint16)
    for c in range(8):
        v[c] = grid[z + (c >> 2), y + ((c >> 1) & 1), x + (c & 1)]
    same = True
    for c in range(1, 8):
        same = same and v[c] == v[0]  # with heat: one material at one temperature
    if same and not (momentum and v[0] >> 8 and movers[v[0] & 7]):  # no fall to end in it
        return
    h = _mix32(_mix32(_mix32(key ^ (jz + jz_origin)) ^ jy) ^ jx)
    s = h & 7
    held = 0
    cells = cuda.local.array(8, dtype=np.uint8)
    va = cuda.local.array(8, dtype=np.uint8)
    fa = cuda.local.array(8, dtype=np.int64)
    fb = cuda.local.array(8, dtype=np.int64)
    if momentum:
        for p in range(8):
            cells[p], va[p] = v[p] & 0xFF, v[p] >> 8
        held = _age_falls(cells, va, fa, fb, falls)
    index = 0
    for p in range(8):
        index += (SOLID_ID if (held >> p) & 1 else v[p] & 7) * weights[s, p]
    entry = np.int64(table[index])
    out = cuda.local.array(8, dtype=np.uint16)
    if entry == IDENTITY or ((h >> 8) & 0xFF) < (entry >> THRESHOLD_SHIFT):
        entry = IDENTITY  # nothing moves (but falls may change, cells react, heat flows)
        if not (momentum or reacting or heating):
            return
    for c in range(8):
        # logical cell c (physical symmetries[s, c]) receives logical cell src(c)
        out[symmetries[s, c]] = v[symmetries[s, (entry >> (3 * c)) & 7]]
    if momentum:
        moved = cuda.local.array(16, dtype=np.int64)
        _permute_falls(fa, fb, entry, symmetries[s], moved)
        for p in range(8):
            cells[p], va[p] = out[p] & 0xFF, out[p] >> 8
        _store_falls(cells, va, fa, fb, movers)
        for p in range(8):
            out[p] = cells[p] | (np.uint16(va[p]) << 8)
    if heating:  # the cells and their energies apart, as the cpu backend keeps them
        for p in range(8):
            cells[p], va[p] = out[p] & 0xFF, out[p] >> 8
        if reacting:
            _react(cells, va, _mix32(h ^ REACTION_SALT), reactions, heat)
        _conduct(cells, va, h, _mix32(h ^ HEAT_SALT), heat)
        for p in range(8):
            out[p] = cells[p] | (np.uint16(va[p]) << 8)
    elif reacting:  # on the wide cells: a product's tags kept, its aux byte 0 (at rest)
        _react(out, va, _mix32(h ^ REACTION_SALT), reactions, heat)
    for c in range(8):
        grid[z + (c >> 2), y + ((c >> 1) & 1), x + (c & 1)] = out[c]


class CudaBackend(LayeredBackend):
    """CUDA on an NVIDIA GPU (numba-cuda), or on its simulator for tests."""

    name = "cuda"

    @classmethod
    def probe(cls, automatic: bool = False) -> str:
        if _simulated():
            if automatic:
                raise BackendUnavailable("the CUDA simulator is for tests, not chosen by auto")
            return "numba's CUDA simulator (on the CPU, for tests)"
        try:
            available = cuda.is_available()
        except Exception as exc:  # a broken driver raises instead of answering
            raise BackendUnavailable(f"CUDA driver error ({exc}); {_INSTALL_HINT}") from None
        if not available:
            raise BackendUnavailable(f"no CUDA GPU found; {_INSTALL_HINT}")
        device = cuda.get_current_device()
        name = device.name.decode() if isinstance(device.name, bytes) else device.name
        major, minor = device.compute_capability
        return f"{name} (CUDA, compute capability {major}.{minor})"

    def __init__(
        self, cells: np.ndarray, rules: Rules, *, sparse: bool = True, z_origin: int = 0
    ) -> None:
        self._jz_origin = block_layer_origin(z_origin)
        self.probe()
        self._rules = rules
        nz, ny, nx = cells.shape
        self._shape = (nz, ny, nx)
        self._padded = (nz + 2, ny + 2, nx + 2)
        # with aux bytes a cell and its byte as one uint16 (the aux byte high)
        self._dtype = np.uint16 if rules.has_aux else np.uint8
        self._grid = cuda.device_array(self._padded, dtype=self._dtype)
        self._filled = False  # until set_cells
        momentum = rules.momentum
        movers, sinks, rubs = (
            (momentum.movers, momentum.sinks_into, momentum.rubs)
            if momentum
            else (np.zeros(0), np.zeros((0, 0)), np.zeros(0))
        )
        self._falls = (
            cuda.to_device(movers.astype(np.uint8)),
            cuda.to_device(sinks.astype(np.uint8)),
            cuda.to_device(FALL_GAIN),
            cuda.to_device(rubs.astype(np.uint8)),
        )
        self._table = cuda.to_device(rules.table)
        reactions = rules.reactions if rules.reactions is not None else np.zeros((0, 0), np.uint32)
        self._reactions = cuda.to_device(reactions)
        self._heat = tuple(cuda.to_device(a) for a in cpu._heat_tables(rules))
        self._symmetries = cuda.to_device(SYMMETRIES)
        self._weights = cuda.to_device(rules.weights)
        #: Why the passes run on the host (None: they run on the device).
        self.host_passes = Layout(self._shape).fits(1 << 62)
        self._passes = None
        if self.host_passes is None and (rules.levelling or rules.sliding):
            threads = 1 if _simulated() else 64
            self._passes = CudaPasses(rules, self._shape, self._grid, self.traffic, threads)
        self.set_cells(cells)

    def run_blocks(self, t: int, n: int, seed: int) -> None:
        nz, ny, nx = self._shape
        threads = _SIMULATOR_THREADS if _simulated() else _THREADS
        for i in range(t, t + n):
            oz, oy, ox = offset(i)
            counts = ((nx + ox + 1) // 2, (ny + oy + 1) // 2, (nz + oz + 1) // 2)
            blocks = tuple(-(-c // k) for c, k in zip(counts, threads, strict=True))
            _step[blocks, threads](
                self._grid, counts[2], counts[1], counts[0], self._jz_origin, oz, oy, ox,
                step_key(i, seed),
                self._table, self._symmetries, self._weights, self._falls, self._reactions,
                self._heat,
            )  # fmt: skip
        cuda.synchronize()

    def wait(self) -> None:
        cuda.synchronize()

    def passes(self, t: int, seed: int) -> None:
        if self._passes is None:
            super().passes(t, seed)  # on the host
        else:
            self._passes.run(t, seed, self.pass_materials)

    def _read_layers(self, lo: int, hi: int) -> np.ndarray:
        """Grid layers ``lo .. hi - 1`` (uint8, (k, ny, nx); uint16 with momentum) from the
        device."""
        _, ny, nx = self._shape
        padded = self._grid[lo + 1 : hi + 1].copy_to_host()
        self.traffic.cells += padded.nbytes
        return padded[:, 1 : ny + 1, 1 : nx + 1]

    def _write_layers(self, layers: np.ndarray, z: int) -> None:
        """Write grid layers ``z .. z + len(layers) - 1`` (as :meth:`_read_layers` gives them)
        to the device."""
        _, ny, nx = self._shape
        padded = np.full((len(layers), *self._padded[1:]), SOLID_ID, dtype=self._dtype)
        padded[:, 1 : ny + 1, 1 : nx + 1] = layers
        self._grid[z + 1 : z + 1 + len(layers)].copy_to_device(padded)
        self.traffic.cells += padded.nbytes

    def set_cells(self, cells: np.ndarray) -> None:
        padded = np.full(self._padded, SOLID_ID, dtype=self._dtype)
        nz, ny, nx = self._shape
        interior = (slice(1, nz + 1), slice(1, ny + 1), slice(1, nx + 1))
        if self._dtype == np.uint16:  # a cell written unchanged keeps its aux byte
            old = self._read_layers(0, nz) if self._filled else np.zeros_like(padded[interior])
            cells = self._rules.fresh_state(old, cells)
        padded[interior] = cells
        self._grid.copy_to_device(padded)
        self._filled = True
        self.traffic.cells += padded.nbytes
        self._note_written(cells, whole=True)

    def close(self) -> None:
        """Free the grid on the device."""
        self._grid = self._table = self._symmetries = self._weights = self._passes = None
