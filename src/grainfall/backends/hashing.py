""":func:`grainfall.core.mix32`, :func:`~grainfall.core.step_key`,
:func:`~grainfall.core.cell_hash` and the levelling pass's :func:`~grainfall.core.permute` and
:func:`~grainfall.core.jet_pushed` for numba kernels (on int64 values holding uint32s), shared
by the cpu backend and the host passes; the cuda backend compiles the same Python source for
the device."""

from __future__ import annotations

import numba

from ..core import GOLDEN, JET_ACCEPT, JET_HEAD, PERMUTE_MULTIPLIERS

_ODD_0, _ODD_1 = PERMUTE_MULTIPLIERS  # numba takes module globals as constants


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
def step_key(t, seed):
    """:func:`grainfall.core.step_key` on int64 values."""
    return mix32(mix32((seed & 0xFFFFFFFF) ^ GOLDEN) ^ (t & 0xFFFFFFFF))


@numba.njit(cache=True, inline="always")
def cell_hash(z, y, x, key):
    """:func:`grainfall.core.cell_hash` of one cell."""
    return mix32(mix32(mix32(key ^ z) ^ y) ^ x)


@numba.njit(cache=True, inline="always")
def _permute_rounds(x, mask, shift, key):
    x = ((x ^ key) * _ODD_0) & mask
    x ^= x >> shift
    x = ((x ^ (key >> 16)) * _ODD_1) & mask
    x ^= x >> shift
    return x


@numba.njit(cache=True)
def permute(r, n, key):
    """:func:`grainfall.core.permute` of one value."""
    m = 0
    while (1 << m) < n:
        m += 1
    mask = (1 << m) - 1
    shift = (m + 1) // 2
    p = _permute_rounds(r, mask, shift, key)
    while p >= n:
        p = _permute_rounds(p, mask, shift, key)
    return p


@numba.njit(cache=True, inline="always")
def class_key(key, z, exits):
    """:func:`grainfall.core.class_key`."""
    return mix32(key ^ mix32((z << 1) | exits))


@numba.njit(cache=True, inline="always")
def jet_pushed(h, drop):
    """:func:`grainfall.core.jet_pushed` of one exit (``drop`` >= 0)."""
    return (mix32(h) & 0xFFFF) < JET_ACCEPT[min(drop, JET_HEAD)]
