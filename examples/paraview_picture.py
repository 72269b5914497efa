"""A picture of a run exported for ParaView, drawn by VTK off screen as ParaView would show it:
every cell that is not void, as a surface coloured by its material's colour (solids faint).

    grainfall run hourglass --size 48 --steps 900 --every 100 --out hg.zarr
    grainfall export hg.zarr --vtk hg-paraview
    python examples/paraview_picture.py hg-paraview/hg.pvd picture.png [--frame K]

It reads the ``.pvd`` collection and one of its ``.vti`` files (the last by default) with
VTK's own readers (``pip install vtk``), the same files ParaView opens with File > Open.
"""

from __future__ import annotations

import argparse
import xml.etree.ElementTree as ET
from pathlib import Path

import vtk

from grainfall import materials


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("pvd", type=Path)
    parser.add_argument("png", type=Path)
    parser.add_argument("--frame", type=int, default=-1)
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    args = parser.parse_args()

    datasets = ET.parse(args.pvd).getroot().find("Collection")
    dataset = list(datasets)[args.frame]
    reader = vtk.vtkXMLImageDataReader()
    reader.SetFileName(str(args.pvd.parent / dataset.get("file")))
    reader.Update()
    image = reader.GetOutput()
    names = image.GetFieldData().GetAbstractArray("material_names")
    known = {m.name: m for m in materials.default().materials}

    table = vtk.vtkLookupTable()  # material id -> its colour (a solid faint, void unseen)
    table.SetNumberOfTableValues(8)
    table.SetRange(0, 7)
    for i in range(8):
        name = names.GetValue(i) if i < names.GetNumberOfValues() else ""
        r, g, b, a = known[name].color if name in known else (150, 150, 150, 255)
        table.SetTableValue(i, r / 255, g / 255, b / 255, 0.15 if name == "solid" else a / 255)
    table.Build()

    renderer = vtk.vtkRenderer()
    renderer.SetBackground(0.93, 0.94, 0.96)
    for lo, hi in ((1, 1), (2, 7)):  # the solids, then everything that moves
        keep = vtk.vtkThreshold()
        keep.SetInputData(image)
        keep.SetInputArrayToProcess(0, 0, 0, vtk.vtkDataObject.FIELD_ASSOCIATION_CELLS,
                                    "material")  # fmt: skip
        keep.SetLowerThreshold(lo)
        keep.SetUpperThreshold(hi)
        surface = vtk.vtkDataSetSurfaceFilter()
        surface.SetInputConnection(keep.GetOutputPort())
        mapper = vtk.vtkPolyDataMapper()
        mapper.SetInputConnection(surface.GetOutputPort())
        mapper.SetScalarModeToUseCellFieldData()
        mapper.SelectColorArray("material")
        mapper.SetLookupTable(table)
        mapper.UseLookupTableScalarRangeOn()
        mapper.SetColorModeToMapScalars()
        actor = vtk.vtkActor()
        actor.SetMapper(mapper)
        renderer.AddActor(actor)
    camera = renderer.GetActiveCamera()
    camera.SetViewUp(0, 0, 1)
    camera.SetPosition(1, -2.2, 1.2)
    camera.SetFocalPoint(0, 0, 0)
    renderer.ResetCamera()
    camera.Zoom(1.3)

    window = vtk.vtkRenderWindow()
    window.SetOffScreenRendering(1)
    window.AddRenderer(renderer)
    window.SetSize(args.width, args.height)
    window.Render()
    grab = vtk.vtkWindowToImageFilter()
    grab.SetInput(window)
    writer = vtk.vtkPNGWriter()
    writer.SetFileName(str(args.png))
    writer.SetInputConnection(grab.GetOutputPort())
    writer.Write()
    print(f"wrote {args.png}: step {dataset.get('timestep')} of {args.pvd}")


if __name__ == "__main__":
    main()
