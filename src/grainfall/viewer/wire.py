"""The viewer's wire format: the binary frames a server sends a streaming page
(``static/stream.js`` decodes them).

A frame is a 32-byte little-endian header -- magic, u32 sequence number, u64 step, u32 nx, ny,
nz, u32 frame index (playback) -- then, for magic ``b"GF01"``, the grid's material ids
(``uint8``, C order ``(nz, ny, nx)``) as one zstd frame of RLE and raw blocks
(:mod:`grainfall.io.zstd`: ~1 ms for 2 MiB where zlib takes ~9, and simple enough that the
page decodes it itself); for ``b"GFD1"`` (a delta, sent where it is smaller), u32 ``k``, ``k``
runs of changed layers as u32 ``lo, hi``, and the XOR of those layers with the frame that
client received last, run after run, encoded the same way (nothing where ``k == 0``: no cell
changed).
"""

from __future__ import annotations

import struct

import numpy as np

from ..io import zstd


def encode_frame(sequence: int, step: int, frame: int, cells: np.ndarray) -> bytes:
    """A full frame message (see the module docstring)."""
    return _header(b"GF01", sequence, step, frame, cells.shape) + zstd.encode(
        np.ascontiguousarray(cells, dtype=np.uint8)
    )


def encode_update(
    sequence: int, step: int, frame: int, cells: np.ndarray, base: np.ndarray | None
) -> bytes:
    """The smaller of a full frame of ``cells`` and a delta from ``base`` (the frame the
    client holds; None or another shape: a full frame)."""
    if base is None or base.shape != cells.shape:
        return encode_frame(sequence, step, frame, cells)
    runs = changed_runs(base, cells)
    delta = _header(b"GFD1", sequence, step, frame, cells.shape)
    delta += struct.pack(f"<I{2 * len(runs)}I", len(runs), *(z for run in runs for z in run))
    if runs:  # else the grid is as the client has it: the delta is the header alone
        xor = np.concatenate([np.bitwise_xor(base[lo:hi], cells[lo:hi]) for lo, hi in runs])
        delta += zstd.encode(xor)
    if len(delta) <= _SMALL_DELTA:
        return delta
    full = encode_frame(sequence, step, frame, cells)
    return delta if len(delta) < len(full) else full


#: A delta this small (bytes) is sent without encoding the full frame to compare.
_SMALL_DELTA = 1024
#: Runs of changed layers closer than this are sent as one (fewer, longer texture uploads).
_RUN_GAP = 4


def changed_runs(base: np.ndarray, cells: np.ndarray) -> list[tuple[int, int]]:
    """The runs ``(lo, hi)`` of layers in which ``cells`` differ from ``base``, compared a word
    at a time; runs less than :data:`_RUN_GAP` layers apart are joined."""
    nz = cells.shape[0]
    base, cells = base.reshape(nz, -1), cells.reshape(nz, -1)
    if cells.shape[1] % 8 == 0:
        base, cells = base.view(np.uint64), cells.view(np.uint64)
    changed = np.flatnonzero((base != cells).any(axis=1))
    runs: list[tuple[int, int]] = []
    for z in changed.tolist():
        if runs and z - runs[-1][1] < _RUN_GAP:
            runs[-1] = (runs[-1][0], z + 1)
        else:
            runs.append((z, z + 1))
    return runs


def _header(magic: bytes, sequence: int, step: int, frame: int, shape) -> bytes:
    nz, ny, nx = shape
    return magic + struct.pack("<IQIIII", sequence, step, nx, ny, nz, frame)
