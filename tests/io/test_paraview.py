"""A run as a ParaView time series, read back with VTK's own readers, bit for bit."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from vtkmodules.util.numpy_support import vtk_to_numpy
from vtkmodules.vtkIOXML import vtkXMLImageDataReader

from grainfall import materials, scenes
from grainfall.cli import main
from grainfall.core import FALL_AGE_MAX, FALL_AGES
from grainfall.io import paraview
from grainfall.io.runs import open_run
from grainfall.rules import compile


def read_vti(path):
    reader = vtkXMLImageDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    image = reader.GetOutput()
    assert reader.GetErrorCode() == 0 and image.GetNumberOfCells() > 0, path
    nx, ny, nz = (n - 1 for n in image.GetDimensions())
    cells = image.GetCellData()
    field = image.GetFieldData()
    names = field.GetAbstractArray("material_names")
    return {
        "material": vtk_to_numpy(cells.GetArray("material")).reshape(nz, ny, nx),
        "tag": vtk_to_numpy(cells.GetArray("tag")).reshape(nz, ny, nx),
        "step": int(vtk_to_numpy(field.GetArray("step"))[0]),
        "names": [names.GetValue(i) for i in range(names.GetNumberOfValues())],
        "bounds": image.GetBounds(),
        **{
            name: vtk_to_numpy(cells.GetArray(name)).reshape(nz, ny, nx)
            for name in ("temperature", "speed")
            if cells.HasArray(name)
        },
    }


def test_export_vtk_writes_every_frame_and_a_pvd_that_vtk_reads(tmp_path, capsys):
    run_path = tmp_path / "hg.zarr"
    assert main(["run", "hourglass", "--size", "24", "--steps", "40", "--every", "8",
                 "--out", str(run_path)]) == 0  # fmt: skip
    out = tmp_path / "paraview"
    assert main(["export", str(run_path), "--vtk", str(out)]) == 0
    assert "open it in ParaView" in capsys.readouterr().out
    run = open_run(run_path)
    collection = ET.parse(out / "hg.pvd").getroot().find("Collection")
    listed = [(int(d.get("timestep")), d.get("file")) for d in collection]
    assert [t for t, _ in listed] == run.steps
    for k, (step, file) in enumerate(listed):
        frame = read_vti(out / file)
        cells = run.frame(k)
        assert np.array_equal(frame["material"], cells & 7)
        assert np.array_equal(frame["tag"], cells >> 3) and frame["step"] == step
        assert frame["names"] == list(run.materials.names)
        assert frame["bounds"] == (0.0, 24.0, 0.0, 24.0, 0.0, 24.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hg.zarr", "paraview"]
    assert main(["export", str(run_path), "--vtk", str(out)]) == 2  # never over a folder
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize("shape", [(20, 10, 10), (21, 10, 10), (3, 5, 7)])
def test_arrays_in_several_compressed_blocks_read_back(tmp_path, monkeypatch, shape):
    monkeypatch.setattr(paraview, "BLOCK_BYTES", 1000)  # 2000 cells: two whole blocks
    cells = scenes.random_fill(shape, materials.default(), seed=4)
    (tmp_path / "f.vti").write_bytes(paraview.vti(cells, materials.default(), 77))
    frame = read_vti(tmp_path / "f.vti")
    assert np.array_equal(frame["material"], cells & 7) and frame["step"] == 77
    assert np.array_equal(frame["tag"], cells >> 3)


def test_the_example_draws_an_exported_run_off_screen(tmp_path):
    import subprocess
    import sys
    from pathlib import Path

    import imageio.v3 as iio

    run_path, out = tmp_path / "hg.zarr", tmp_path / "pv"
    assert main(["run", "hourglass", "--size", "24", "--steps", "200", "--every", "100",
                 "--out", str(run_path)]) == 0  # fmt: skip
    assert main(["export", str(run_path), "--vtk", str(out)]) == 0
    example = Path(__file__).resolve().parents[2] / "examples" / "paraview_picture.py"
    png = tmp_path / "pv.png"
    done = subprocess.run([sys.executable, str(example), str(out / "hg.pvd"), str(png),
                           "--width", "320", "--height", "240"], capture_output=True, text=True,
                          timeout=300)  # fmt: skip
    assert done.returncode == 0, done.stderr
    pixels = iio.imread(png)[..., :3].astype(int)
    sand = np.array(materials.SAND.color[:3])
    shaded = pixels / np.maximum(pixels.sum(-1, keepdims=True), 1) - sand / sand.sum()
    assert pixels.shape == (240, 320, 3) and (np.abs(shaded).sum(-1) < 0.05).sum() > 500


@pytest.mark.parametrize(
    ("scene", "flag", "array"),
    [("kettle", [], "temperature"), ("hourglass", ["--momentum"], "speed")],
)
def test_a_run_with_aux_bytes_exports_temperatures_or_speeds(tmp_path, scene, flag, array):
    run_path = tmp_path / "run.zarr"
    assert main(["run", scene, "--size", "24", "--steps", "60", "--every", "30", *flag,
                 "--out", str(run_path)]) == 0  # fmt: skip
    assert main(["export", str(run_path), "--vtk", str(tmp_path / "vtk")]) == 0
    run = open_run(run_path)
    frame = read_vti(tmp_path / "vtk" / "run_00002.vti")
    cells, aux = run.frame(2), run.aux(2)
    other = {"temperature": "speed", "speed": "temperature"}[array]
    assert other not in frame and frame[array].dtype == np.float32
    if array == "temperature":
        expected = compile(run.materials).heat.degrees(cells, aux)
        assert np.array_equal(frame[array], expected.astype(np.float32), equal_nan=True)
        assert np.nanmax(frame[array]) >= 150.0, "the hot plate"
    else:
        age = aux % FALL_AGES * compile(run.materials).momentum.movers[cells & 7]
        assert np.allclose(frame[array], age / FALL_AGE_MAX) and frame[array].max() > 0
