"""Smooth surface meshes of a grid: one mesh per material, from marching cubes.

Each material's cells become a 0/1 volume, padded with a layer of zeros so every surface
closes, lightly blurred (a Gaussian of 0.6 cells) so the surface is smooth rather than
stair-stepped, and contoured at 0.5, which keeps the enclosed volume close to the number of
cells. Coordinates are ``(x, y, z)`` in cell units, a cell spanning ``[i, i + 1]``.

A run becomes a *mesh sequence* for Blender and other renderers (:func:`write_sequence`): a
folder per material (named as the material, ``_`` for any character unfit for a file name)
holding one binary PLY per frame, ``MATERIAL/NAME_K.ply`` (``K`` the frame, five digits; an
empty mesh where the frame lacks the material, so every folder numbers every frame), each
vertex coloured with the material's RGBA; and ``sequence.json``, the steps of the frames and
each material's colour and files. A mesh-sequence add-on of Blender (Stop-motion-OBJ reads PLY
sequences) loads a material's folder as one animated object.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from ..core import MATERIAL_MASK, VOID_ID
from ..errors import InputError
from ..files import new_folder, write_atomic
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


def write_sequence(
    folder: str | Path,
    frames: Iterable[tuple[int, np.ndarray]],
    materials: MaterialTable,
    name: str,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write the frames ``(step, cells)`` as a mesh sequence in ``folder`` (module
    docstring), which must not exist yet; it is built beside its place and renamed into it.
    ``progress(k)`` after each frame. Returns the path of ``sequence.json``."""
    folder = Path(folder)
    places = _folders([m.name for m in materials][1:])  # every material but the void
    with new_folder(folder, f"--mesh-sequence {folder}") as build:
        for place in places.values():
            (build / place).mkdir()
        steps = []
        for k, (step, cells) in enumerate(frames):
            parts = meshes(cells, materials)
            for material, place in places.items():
                surface = parts.get(material)
                data = _empty_ply() if surface is None else _coloured_ply(surface)
                (build / place / f"{name}_{k:05d}.ply").write_bytes(data)
            steps.append(step)
            if progress is not None:
                progress(k)
        index = {
            "steps": steps,
            "materials": {
                material: {
                    "color": list(materials[material].color),
                    "files": [f"{place}/{name}_{k:05d}.ply" for k in range(len(steps))],
                }
                for material, place in places.items()
            },
        }
        (build / "sequence.json").write_text(json.dumps(index, indent=1))
    return folder / "sequence.json"


def _folders(names: list[str]) -> dict[str, str]:
    """A folder name for each material name: its letters, digits, ``.``, ``_`` and ``-``
    (others become ``_``), made unique with a number where two would meet."""
    out: dict[str, str] = {}
    for name in names:
        place = re.sub(r"[^A-Za-z0-9._-]", "_", name).strip(".") or "material"
        while place in out.values():
            place += "_"
        out[name] = place
    return out


def _coloured_ply(surface) -> bytes:
    """A binary PLY of ``surface`` with its face colour on every vertex (Blender's PLY
    importer reads vertex colours, not face colours)."""
    colour = surface.visual.face_colors[0]
    surface = surface.copy()
    surface.visual.vertex_colors = np.tile(colour, (len(surface.vertices), 1))
    return surface.export(file_type="ply")


def _empty_ply() -> bytes:
    import trimesh

    return trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)).export(file_type="ply")
