"""The viewer's commands without a browser: validation and the brush."""

import json

import numpy as np
import pytest

import grainfall
from grainfall import scenes
from grainfall.viewer.brush import brush_region, paint
from grainfall.viewer.server import (
    BadMessage,
    Viewer,
    encode_frame,
    encode_update,
)


@pytest.fixture
def viewer():
    return Viewer(scenes.builtin("pile", 16), backend="reference")


@pytest.mark.parametrize(
    "message, reason",
    [
        ({"type": "paint", "x": 1, "y": 1, "z": 1, "radius": 1, "tool": "pour"}, "material"),
        ({"type": "paint", "x": 16, "y": 1, "z": 1, "radius": 1, "tool": "pour", "material": 4},
         r"paint.x: expected a number in \[0, 15\]"),
        ({"type": "step", "n": True}, "step.n"),
        ({"type": "speed", "steps_per_second": "fast"}, "steps_per_second"),
        ({"type": "speed", "steps_per_second": 1e-300}, r"steps_per_second: .* in \[0.1,"),
        ({"type": "speed", "steps_per_second": 1e-6}, "steps_per_second"),
        ({"type": "pause", "now": 1}, "unknown field"),
        ({"type": "explode"}, "unknown message type 'explode'"),
        ([1, 2], "not a JSON object"),
    ],
)  # fmt: skip
def test_bad_commands_are_refused_with_a_reason(viewer, message, reason):
    with pytest.raises(BadMessage, match=reason):
        viewer.validate(json.dumps(message))


def test_defaults_fill_optional_fields(viewer):
    assert viewer.validate('{"type": "step"}') == {"type": "step", "n": 1}
    assert viewer.validate('{"type": "speed"}')["steps_per_second"] is None
    with pytest.raises(BadMessage, match="binary"):
        viewer.validate(b"\x00")


def test_the_brush_pours_into_void_only_and_erases_everything():
    block = np.zeros((5, 5, 5), np.uint8)
    block[:2] = 1  # a solid floor
    region, mask = brush_region(block.shape, (2, 2, 2), 2)  # centre (x, y, z), radius 2
    assert mask.sum() == 33  # the cells within 2 of the centre: 1 + 6 + 12 + 8 + 6
    void_in_brush = np.count_nonzero(mask & (block[region] == 0))
    part = block[region]  # a view: paint writes into block
    assert paint(part, mask, "pour", 4) == void_in_brush
    assert ((block[region] == 4) == (mask & (block[region] != 1))).all()  # the floor stays
    assert paint(part, mask, "erase", 0) == np.count_nonzero(mask)
    assert not block[region][mask].any()


def test_reset_and_step_commands(viewer):
    viewer.handle({"type": "pause"})
    viewer.handle({"type": "step", "n": 3})
    assert viewer.source._pending_steps == 3
    before = viewer.source.sim
    viewer.handle({"type": "reset"})
    assert viewer.source.sim is not before and viewer.source.sim.t == 0
    with pytest.raises(BadMessage, match="seek is for saved runs"):
        viewer.handle({"type": "seek", "frame": 0})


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
