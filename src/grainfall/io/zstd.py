"""A fast zstd encoder for grids: run-length (RLE) and raw blocks, on every core.

A saved frame must cost little next to the steps between two frames, and a general-purpose
compressor running beside the stepping threads cost about a third of the steps per second on
2 cores. Grids are mostly long runs of one material, which the zstd format can store
directly as RLE blocks (RFC 8878, section 3.1.1.2). This encoder writes one standard zstd
frame of RLE blocks for runs and raw blocks for the rest, in parallel, so any zstd decoder
(zarr's included) reads it.

Frame layout: magic ``28 B5 2F FD``; header descriptor ``0xE0`` (single segment, 8-byte
content size, no checksum, no dictionary); the content size; then blocks, each a 3-byte
little-endian header ``last | type << 1 | size << 3`` (type 0 raw, followed by ``size``
bytes; type 1 RLE, followed by the one byte repeated ``size`` times).
"""

from __future__ import annotations

import numba
import numpy as np

MAX_BLOCK = 128 * 1024  # the format's largest block
MIN_RUN = 16  # shorter runs stay inside raw blocks: an RLE block costs 4 bytes
_PART = 8 * MAX_BLOCK  # bytes of input one parallel task encodes
_HEADER = np.array([0x28, 0xB5, 0x2F, 0xFD, 0xE0], dtype=np.uint8)
_RAW, _RLE = 0, 1


@numba.njit(cache=True, inline="always")
def _block(out, pos, kind, size):
    header = (kind << 1) | (size << 3)
    out[pos] = header & 0xFF
    out[pos + 1] = (header >> 8) & 0xFF
    out[pos + 2] = (header >> 16) & 0xFF
    return pos + 3


@numba.njit(cache=True)
def _run_end(data, words, i, stop):
    """End of the run of ``data[i]`` that starts at ``i`` (at most ``MAX_BLOCK`` long)."""
    value = data[i]
    limit = min(stop, i + MAX_BLOCK)
    j = i + 1
    while j < limit and j & 7 and data[j] == value:
        j += 1
    if j < limit and not j & 7 and data[j] == value:  # whole words while they match
        repeated = np.int64(value) * 0x0101010101010101
        while j + 8 <= limit and words[j >> 3] == repeated:
            j += 8
    while j < limit and data[j] == value:
        j += 1
    return j


@numba.njit(cache=True)
def _raw_blocks(data, start, stop, out, pos):
    """Raw blocks for ``data[start:stop]`` at ``out[pos:]``; returns (pos, last header)."""
    last = -1
    while start < stop:
        size = min(MAX_BLOCK, stop - start)
        last = pos
        pos = _block(out, pos, _RAW, size)
        out[pos : pos + size] = data[start : start + size]
        pos += size
        start += size
    return pos, last


@numba.njit(cache=True)
def _encode_part(data, words, start, stop, out):
    """Blocks for ``data[start:stop]`` into ``out``; returns (bytes used, last header pos)."""
    pos, last = 0, -1
    raw_start = i = start
    while i < stop:
        j = _run_end(data, words, i, stop)
        if j - i >= MIN_RUN:
            if raw_start < i:
                pos, last = _raw_blocks(data, raw_start, i, out, pos)
            last = pos
            pos = _block(out, pos, _RLE, j - i)
            out[pos] = data[i]
            pos += 1
            raw_start = j
        i = j
    if raw_start < stop:
        pos, last = _raw_blocks(data, raw_start, stop, out, pos)
    return pos, last


@numba.njit(cache=True, parallel=True, nogil=True)
def _encode_parts(data, words, buffers, used, lasts):
    for p in numba.prange(used.size):
        start = p * _PART
        stop = min(data.size, start + _PART)
        used[p], lasts[p] = _encode_part(data, words, start, stop, buffers[p])


class Encoder:
    """Encodes arrays of one size, reusing its buffers from call to call."""

    def __init__(self) -> None:
        self._buffers = np.empty((0, 0), dtype=np.uint8)

    def encode(self, cells: np.ndarray) -> bytes:
        """One zstd frame holding the bytes of ``cells`` (a non-empty array) in C order."""
        data = np.ascontiguousarray(cells).reshape(-1).view(np.uint8)
        if data.size == 0:
            raise ValueError("cannot encode an empty array")
        parts = -(-data.size // _PART)
        # worst case: all raw, one 3-byte header per block, blocks split at part ends
        width = _PART + 3 * (_PART // MAX_BLOCK + 1)
        if self._buffers.shape[0] < parts:
            self._buffers = np.empty((parts, width), dtype=np.uint8)
        padded = (
            data
            if data.size % 8 == 0
            else np.concatenate([data, np.zeros(8 - data.size % 8, np.uint8)])
        )
        words = padded.view(np.int64)
        used = np.zeros(parts, dtype=np.int64)
        lasts = np.zeros(parts, dtype=np.int64)
        _encode_parts(data, words, self._buffers, used, lasts)
        self._buffers[parts - 1, lasts[parts - 1]] |= 1  # Last_Block
        pieces = [_HEADER.tobytes(), int(data.size).to_bytes(8, "little")]
        pieces += [self._buffers[p, : used[p]].tobytes() for p in range(parts)]
        return b"".join(pieces)


def encode(cells: np.ndarray) -> bytes:
    """One zstd frame holding the bytes of ``cells`` (a non-empty array) in C order."""
    return Encoder().encode(cells)
