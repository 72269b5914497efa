import numpy as np
import pytest
from numcodecs.zstd import Zstd

from grainfall import scenes
from grainfall.io import zstd


@pytest.mark.parametrize(
    "data",
    [
        np.zeros(1, np.uint8),
        np.arange(7, dtype=np.uint8),
        np.zeros(3_000_001, np.uint8),  # several parts and maximum-size RLE blocks
        np.random.default_rng(0).integers(0, 256, 1_500_000).astype(np.uint8),  # raw blocks
        np.repeat(np.arange(20000, dtype=np.uint8), np.arange(20000) % 37 + 1),  # mixed runs
    ],
    ids=["one", "short", "zeros", "noise", "runs"],
)
def test_frames_decode_with_a_standard_zstd_decoder(data):
    assert np.array_equal(np.frombuffer(Zstd().decode(zstd.encode(data)), np.uint8), data)


def test_grids_compress_and_the_encoder_reuses_buffers():
    encoder = zstd.Encoder()
    bowl = scenes.bowl(64)
    for cells in (bowl, scenes.random_fill((20, 30, 40)), bowl):
        frame = encoder.encode(cells)
        assert np.array_equal(np.frombuffer(Zstd().decode(frame), np.uint8), cells.ravel())
    assert len(encoder.encode(bowl)) < bowl.nbytes / 20


def test_empty_input_is_refused():
    with pytest.raises(ValueError, match="empty"):
        zstd.encode(np.zeros(0, np.uint8))
