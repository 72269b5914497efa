"""Surface meshes of a grid, and of a run as a mesh sequence, read back by trimesh and VTK."""

import json

import numpy as np
import pytest
import trimesh

from grainfall import materials
from grainfall.cli import main
from grainfall.io import mesh
from grainfall.io.runs import open_run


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


def read_ply(path):
    """A PLY as VTK's reader sees it: ``(points (n, 3), RGBA per point (n, 4))``."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOPLY import vtkPLYReader

    reader = vtkPLYReader()
    reader.SetFileName(str(path))
    reader.Update()
    data = reader.GetOutput()
    if data.GetNumberOfPoints() == 0:
        return np.zeros((0, 3)), np.zeros((0, 4), np.uint8)
    colours = data.GetPointData().GetArray("RGBA")
    return vtk_to_numpy(data.GetPoints().GetData()), vtk_to_numpy(colours)


def test_export_mesh_sequence_writes_a_coloured_ply_per_frame_and_material(tmp_path, capsys):
    run_path = tmp_path / "hg.zarr"
    assert main(["run", "hourglass", "--size", "24", "--steps", "40", "--every", "8",
                 "--out", str(run_path)]) == 0  # fmt: skip
    run = open_run(run_path)
    out = tmp_path / "blender"
    assert main(["export", str(run_path), "--mesh-sequence", str(out)]) == 0
    assert "sequence.json" in capsys.readouterr().out
    index = json.loads((out / "sequence.json").read_text())
    assert index["steps"] == run.steps == [0, 8, 16, 24, 32, 40]
    assert list(index["materials"]) == [m.name for m in run.materials][1:]
    for k, step in enumerate(run.steps):
        cells = run.frame(k) & 7
        for name, entry in index["materials"].items():
            path = out / entry["files"][k]
            assert path.name == f"hg_{k:05d}.ply" and path.parent.name == name
            points, colours = read_ply(path)
            present = np.count_nonzero(cells == run.materials.id(name))
            assert (len(points) > 0) == (present > 0), (step, name)
            if present:
                assert (colours == entry["color"]).all()
                surface = trimesh.load(path, process=False)
                lo, hi = surface.bounds  # (x, y, z) within the grid, in cell units
                assert (lo >= -0.5).all() and (hi <= np.array(cells.shape[::-1]) + 0.5).all()
    solid = trimesh.load(out / "solid" / "hg_00005.ply")
    count = np.count_nonzero(run.frame(5) & 7 == 1)
    assert abs(solid.volume - count) < 0.1 * count  # the vessel, closed


def test_export_mesh_sequence_refuses_a_folder_that_exists_and_leaves_no_copy(tmp_path, capsys):
    run_path = tmp_path / "p.zarr"
    assert main(["run", "pile", "--size", "16", "--steps", "8", "--every", "8",
                 "--out", str(run_path)]) == 0  # fmt: skip
    (tmp_path / "taken").mkdir()
    assert main(["export", str(run_path), "--mesh-sequence", str(tmp_path / "taken")]) == 2
    assert "exists; choose a folder that does not" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.zarr", "taken"]
    assert not list((tmp_path / "taken").iterdir())
