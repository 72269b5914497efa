""":func:`grainfall.core.mix32` and :func:`grainfall.core.cell_hash` for numba kernels (on
int64 values holding uint32s), shared by the cpu backend and the host passes; the cuda
backend compiles the same Python source for the device."""

from __future__ import annotations

import numba


@numba.njit(cache=True, inline="always")
def mix32(x):
    """:func:`grainfall.core.mix32` on an int64 holding a uint32."""
    x ^= x >> 16
    x = (x * 0x7FEB352D) & 0xFFFFFFFF
    x ^= x >> 15
    x = (x * 0x846CA68B) & 0xFFFFFFFF
    x ^= x >> 16
    return x


@numba.njit(cache=True, inline="always")
def cell_hash(z, y, x, key):
    """:func:`grainfall.core.cell_hash` of one cell."""
    return mix32(mix32(mix32(key ^ z) ^ y) ^ x)
