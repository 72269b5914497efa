"""Smooth surface meshes of a grid: one mesh per material, from marching cubes.

Each material's cells become a 0/1 volume, padded with a layer of zeros so every surface
closes, lightly blurred (a Gaussian of 0.6 cells) so the surface is smooth rather than
stair-stepped, and contoured at 0.5, which keeps the enclosed volume close to the number of
cells. Coordinates are ``(x, y, z)`` in cell units, a cell spanning ``[i, i + 1]``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..core import MATERIAL_MASK, VOID_ID
from ..errors import InputError
from ..files import write_atomic
from ..materials import MaterialTable, default

FORMATS = (".glb", ".ply", ".obj", ".stl")
SMOOTHING = 0.6


def meshes(cells: np.ndarray, materials: MaterialTable | None = None) -> dict:
    """``{material name: trimesh.Trimesh}`` for every material present except the void."""
    import trimesh
    from scipy import ndimage
    from skimage.measure import marching_cubes

    table = default() if materials is None else materials
    ids = cells & MATERIAL_MASK
    out = {}
    for m in np.unique(ids):
        if m == VOID_ID:
            continue
        volume = np.pad((ids == m).astype(np.float32), 1)
        volume = ndimage.gaussian_filter(volume, SMOOTHING)
        if volume.max() <= 0.5:
            continue  # too thin to survive the contour (single scattered cells)
        verts, faces, _, _ = marching_cubes(volume, 0.5)
        # (z, y, x) of the padded volume -> (x, y, z) of cell corners; the axis swap also
        # turns the faces outward
        verts = verts[:, ::-1] - 0.5
        material = table[int(m)]
        mesh = trimesh.Trimesh(verts, faces, process=True)
        mesh.visual.face_colors = np.tile(np.array(material.color, np.uint8), (len(faces), 1))
        out[material.name] = mesh
    return out


def export(path: str | Path, cells: np.ndarray, materials: MaterialTable | None = None) -> int:
    """Write the meshes of ``cells`` to ``path`` (.glb, .ply, .obj or .stl); returns the number
    of meshes. GLB keeps one coloured node per material; PLY and OBJ one coloured mesh; STL
    (which has no colour) one mesh."""
    import trimesh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: unknown mesh format {suffix!r} (expected {', '.join(FORMATS)})")
    parts = meshes(cells, materials)
    if not parts:
        raise InputError(f"{path}: the grid holds no material to mesh")
    if suffix == ".glb":
        scene = trimesh.Scene()
        for name, mesh in parts.items():
            scene.add_geometry(mesh, node_name=name, geom_name=name)
        data = scene.export(file_type="glb")
    else:
        data = trimesh.util.concatenate(list(parts.values())).export(file_type=suffix[1:])
    write_atomic(path, data)
    return len(parts)
