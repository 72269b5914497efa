"""The viewer's wire format: full frames and deltas decode, as the page decodes them, to the
grid sent."""

import numpy as np

import grainfall
from grainfall.viewer.wire import encode_frame, encode_update


def decode_message(data: bytes, held: np.ndarray | None) -> np.ndarray:
    """What a page holds after a frame message (full or delta) arrives, as the page does."""
    import struct

    from numcodecs import Zstd

    magic = data[:4]
    nx, ny, nz = struct.unpack_from("<III", data, 16)
    if magic == b"GF01":
        raw = Zstd().decode(data[32:])
        return np.frombuffer(raw, np.uint8).reshape(nz, ny, nx).copy()
    assert magic == b"GFD1"
    (k,) = struct.unpack_from("<I", data, 32)
    runs = struct.unpack_from(f"<{2 * k}I", data, 36)
    out = held.copy()
    if k:
        xor = np.frombuffer(Zstd().decode(data[36 + 8 * k :]), np.uint8)
        at = 0
        for lo, hi in zip(runs[::2], runs[1::2], strict=True):
            size = (hi - lo) * ny * nx
            out[lo:hi] ^= xor[at : at + size].reshape(hi - lo, ny, nx)
            at += size
    return out


def test_frames_after_the_first_carry_only_the_changed_layers():
    # sand falling through a fixed lattice of solid noise, which a full frame must carry
    rng = np.random.default_rng(1)
    grid = np.where(rng.random((48, 48, 48)) < 0.2, 1, 0).astype(np.uint8)
    grid[40:, 10:30, 10:30] = 4
    sim = grainfall.Simulation(grid, backend="cpu")
    sim.step(4)
    first = sim.cells & 7
    message = encode_update(1, sim.t, 0, first, None)
    assert message[:4] == b"GF01" and np.array_equal(decode_message(message, None), first)
    held = first
    for _ in range(3):
        sim.step(5)
        cells = sim.cells & 7
        message = encode_update(2, sim.t, 0, cells, held)
        assert message[:4] == b"GFD1" and len(message) < len(encode_frame(2, sim.t, 0, cells))
        held = decode_message(message, held)
        assert np.array_equal(held, cells)
    assert len(encode_update(3, sim.t, 0, cells, held)) == 32 + 4  # nothing changed
    other = np.zeros((4, 4, 4), np.uint8)
    assert encode_update(4, 0, 0, other, held)[:4] == b"GF01"  # another shape: a full frame


def test_a_full_frame_goes_where_it_is_smaller_than_the_delta():
    rng = np.random.default_rng(0)
    base = rng.integers(0, 5, (16, 16, 16), dtype=np.uint8)  # noise: every layer changes
    cells = np.zeros_like(base)  # ...into one run of void, a few bytes as a full frame
    message = encode_update(1, 0, 0, cells, base)
    assert message[:4] == b"GF01" and np.array_equal(decode_message(message, base), cells)
