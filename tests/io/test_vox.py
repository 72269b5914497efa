import numpy as np
import pytest

from grainfall import materials, scenes
from grainfall.io import vox


@pytest.mark.parametrize("shape", [(5, 6, 7), (20, 300, 270)], ids=["one-model", "split"])
def test_round_trip_is_exact(tmp_path, shape):
    table = materials.default().with_material(materials.OIL)
    cells = scenes.random_fill(shape, table, seed=1) & 7
    vox.write(tmp_path / "g.vox", cells, table)
    assert np.array_equal(vox.read(tmp_path / "g.vox", table), cells)


def test_large_grids_are_split_into_models_of_at_most_256(tmp_path):
    cells = np.zeros((10, 10, 600), np.uint8)
    cells[:, :, ::7] = 4
    vox.write(tmp_path / "w.vox", cells)
    data = (tmp_path / "w.vox").read_bytes()
    assert data.count(b"SIZE") == 3 and data.count(b"nSHP") == 3
    assert np.array_equal(vox.read(tmp_path / "w.vox"), cells)


def test_files_we_write_read_in_another_tool(tmp_path):
    midvoxio = pytest.importorskip("midvoxio.voxio")
    table = materials.default()
    cells = np.zeros((6, 5, 4), np.uint8)  # (z, y, x)
    cells[0] = table.id("solid")
    cells[3, 2, 1] = table.id("sand")
    vox.write(tmp_path / "g.vox", cells, table)
    rgba = np.asarray(midvoxio.vox_to_arr(str(tmp_path / "g.vox")))  # (x, y, z, rgba) in 0..1
    assert rgba.shape == (4, 5, 6, 4)
    assert np.allclose(rgba[1, 2, 3] * 255, table["sand"].color)
    assert np.allclose(rgba[0, 0, 0] * 255, table["solid"].color)
    assert np.count_nonzero(rgba[..., 3]) == np.count_nonzero(cells)


def test_files_another_tool_writes_read_here(tmp_path):
    midvoxio = pytest.importorskip("midvoxio.voxio")
    table = materials.default()
    palette = np.zeros((256, 4), np.uint8)
    palette[:, 3] = 255
    for i, m in enumerate(table):
        if i:
            palette[i - 1] = m.color
    rgba = np.zeros((4, 5, 6, 4))  # (x, y, z, rgba)
    rgba[1, 2, 3] = np.array(table["sand"].color) / 255
    rgba[2, 4, 0] = np.array(table["water"].color) / 255
    midvoxio.write_list_to_vox(rgba, str(tmp_path / "m.vox"), palette_arr=palette.tolist())
    cells = vox.read(tmp_path / "m.vox", table)
    assert cells.shape == (6, 5, 4)
    assert cells[3, 2, 1] == table.id("sand") and cells[0, 4, 2] == table.id("water")
    assert np.count_nonzero(cells) == 2


@pytest.mark.parametrize(
    "content, message",
    [
        (b"PNG\x89 not voxels", "not a MagicaVoxel .vox file"),
        (b"VOX \xc8\x00\x00\x00MAI", "truncated"),
        (b"VOX \xc8\x00\x00\x00MAIN\x00\x00\x00\x00\x40\x00\x00\x00SIZE", "truncated"),
    ],
)
def test_bad_files_are_named(tmp_path, content, message):
    (tmp_path / "bad.vox").write_bytes(content)
    with pytest.raises(vox.VoxError, match=f"bad.vox: .*{message}|bad.vox: {message}"):
        vox.read(tmp_path / "bad.vox")


def test_a_truncated_real_file_is_refused(tmp_path):
    vox.write(tmp_path / "g.vox", scenes.bowl(16))
    data = (tmp_path / "g.vox").read_bytes()
    (tmp_path / "cut.vox").write_bytes(data[: len(data) // 2])
    with pytest.raises(vox.VoxError, match=r"cut\.vox: truncated"):
        vox.read(tmp_path / "cut.vox")


@pytest.mark.parametrize("where", ["main", "chunk"])
def test_a_negative_chunk_size_is_refused_at_once(tmp_path, where):
    """It made the reader loop forever; an alarm turns a hang into a failure."""
    import signal
    import struct

    if where == "main":
        data = b"VOX " + struct.pack("<i", 200) + b"MAIN" + struct.pack("<ii", -12, 0)
    else:
        chunk = b"SIZE" + struct.pack("<ii", -12, 0)
        data = b"VOX " + struct.pack("<i", 200) + b"MAIN" + struct.pack("<ii", 0, len(chunk))
        data += chunk
    (tmp_path / "bad.vox").write_bytes(data)
    signal.alarm(5)
    try:
        with pytest.raises(vox.VoxError, match="negative size"):
            vox.read(tmp_path / "bad.vox")
    finally:
        signal.alarm(0)


def test_models_spread_over_a_huge_extent_are_refused_before_any_allocation(tmp_path):
    """Two 1-voxel models placed far apart would need a grid of 2**45 cells."""
    import struct

    def chunk(tag, content=b"", children=b""):
        return tag + struct.pack("<ii", len(content), len(children)) + content + children

    def attrs(pairs):
        out = struct.pack("<i", len(pairs))
        for k, v in pairs:
            out += struct.pack("<i", len(k)) + k + struct.pack("<i", len(v)) + v
        return out

    body = b""
    for _ in range(2):
        body += chunk(b"SIZE", struct.pack("<3i", 1, 1, 1))
        body += chunk(b"XYZI", struct.pack("<i", 1) + bytes([0, 0, 0, 4]))
    for model, offset in ((0, b"0 0 0"), (1, b"32000 32000 32000")):
        trn = struct.pack("<i", 10 + model) + attrs([]) + struct.pack("<4i", 20 + model, -1, 0, 1)
        body += chunk(b"nTRN", trn + attrs([(b"_t", offset)]))
        shp = struct.pack("<i", 20 + model) + attrs([]) + struct.pack("<i", 1)
        body += chunk(b"nSHP", shp + struct.pack("<i", model) + attrs([]))
    data = b"VOX " + struct.pack("<i", 200) + chunk(b"MAIN", b"", body)
    (tmp_path / "far.vox").write_bytes(data)
    with pytest.raises(vox.VoxError, match="span 32001x32001x32001 cells"):
        vox.read(tmp_path / "far.vox")
