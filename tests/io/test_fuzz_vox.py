"""Any .vox file, well formed or not, ends in a grid or a one-line VoxError, quickly."""

import struct

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from grainfall.io import vox

TAGS = [b"SIZE", b"XYZI", b"RGBA", b"nTRN", b"nSHP", b"nGRP", b"MAIN", b"PACK", b"junk"]
sizes = st.integers(-20, 300) | st.integers(-(2**31), 2**31 - 1)
chunks = st.builds(
    lambda tag, a, b, body: tag + struct.pack("<ii", a, b) + body,
    st.sampled_from(TAGS),
    sizes,
    st.integers(-4, 40) | sizes,
    st.binary(max_size=64),
)


def vox_file(chunk_list, main_sizes):
    body = b"".join(chunk_list)
    content, children = main_sizes if main_sizes is not None else (0, len(body))
    return b"VOX " + struct.pack("<i", 200) + b"MAIN" + struct.pack("<ii", content, children) + body


@settings(max_examples=1200, deadline=1000, derandomize=True, database=None)
@given(st.lists(chunks, max_size=6), st.none() | st.tuples(sizes, sizes))
def test_any_chunks_are_a_grid_or_a_vox_error(tmp_path_factory, chunk_list, main_sizes):
    path = tmp_path_factory.mktemp("fuzz") / "fuzz.vox"
    path.write_bytes(vox_file(chunk_list, main_sizes))
    try:
        cells = vox.read(path)
    except vox.VoxError as exc:
        assert str(exc).startswith(str(path)) and "\n" not in str(exc)
    else:
        assert cells.dtype == np.uint8 and cells.ndim == 3
