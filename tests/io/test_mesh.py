import numpy as np
import pytest
import trimesh

from grainfall import materials
from grainfall.io import mesh


def sphere(n=30, r=9.0, material=4):
    z, y, x = np.mgrid[:n, :n, :n]
    cells = np.zeros((n, n, n), np.uint8)
    cells[(x + 0.5 - n / 2) ** 2 + (y + 0.5 - n / 2) ** 2 + (z + 0.5 - n / 2) ** 2 <= r * r] = (
        material
    )
    return cells


def test_a_sphere_of_sand_is_watertight_with_the_volume_of_its_cells():
    cells = sphere()
    ((name, m),) = mesh.meshes(cells).items()
    assert name == "sand" and m.is_watertight
    assert abs(m.volume - np.count_nonzero(cells)) < 0.05 * np.count_nonzero(cells)
    centre = m.vertices.mean(axis=0)
    assert np.allclose(centre, [15, 15, 15], atol=0.3)  # x, y, z in cell units


def test_one_coloured_mesh_per_material():
    table = materials.default()
    cells = sphere()
    cells[:3] = table.id("solid")
    parts = mesh.meshes(cells, table)
    assert set(parts) == {"sand", "solid"}
    assert (parts["solid"].visual.face_colors[0] == table["solid"].color).all()
    assert parts["solid"].bounds[1][2] == pytest.approx(3.0, abs=0.1)  # a 3-cell slab


@pytest.mark.parametrize("suffix", mesh.FORMATS)
def test_every_format_loads_back(tmp_path, suffix):
    cells = sphere()
    cells[:2] = 1
    assert mesh.export(tmp_path / f"m{suffix}", cells) == 2
    loaded = trimesh.load(tmp_path / f"m{suffix}")
    if suffix == ".glb":
        assert set(loaded.geometry) == {"sand", "solid"}
    else:
        assert len(loaded.faces) > 1000


def test_unknown_format_and_empty_grids_write_nothing(tmp_path):
    with pytest.raises(ValueError, match=r"unknown mesh format '\.fbx'"):
        mesh.export(tmp_path / "m.fbx", sphere())
    with pytest.raises(ValueError, match="no material to mesh"):
        mesh.export(tmp_path / "m.glb", np.zeros((4, 4, 4), np.uint8))
    assert list(tmp_path.iterdir()) == []
