"""A run as a ParaView time series: one VTK XML image data file (``.vti``) per frame and a
``.pvd`` collection that gives each file its step as its time, so ParaView (or any VTK
reader) opens the whole run as one animated dataset.

Each ``.vti`` is an image of ``nx x ny x nz`` cells of size 1 with the origin at the grid's
corner (x, y, z as the grid's, z up) and two cell arrays, ``UInt8`` in VTK's order (x
fastest, then y, then z: the grid's C order): ``material`` (the material id) and ``tag`` (the
high 5 bits, ``cell >> 3``); a run with aux bytes adds a ``Float32`` array, ``temperature``
(degrees Celsius, NaN where a cell has none: a table with heat) or ``speed`` (a falling
cell's speed in cells per step, 0 at rest: a table with momentum). Its field data holds
``step`` and ``material_names`` (a string per id). The arrays are appended raw and
zlib-compressed, as VTK's own writer stores them (``header_type="UInt64"``, in blocks of 32
MiB).
"""

from __future__ import annotations

import zlib
from collections.abc import Callable, Iterable
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..core import FALL_AGE_MAX, MATERIAL_MASK, fall_state
from ..files import new_folder
from ..materials import MaterialTable
from ..rules import heat_of, momentum_of

#: Bytes of one compressed block of an array (VTK's readers take any size).
BLOCK_BYTES = 1 << 25


def _compressed(data: bytes) -> bytes:
    """``data`` as VTK's zlib compressor stores an appended array: a header of UInt64s
    (blocks, block size, last block's size, each block's compressed size), then the blocks."""
    blocks = [data[i : i + BLOCK_BYTES] for i in range(0, len(data), BLOCK_BYTES)] or [b""]
    packed = [zlib.compress(b, 1) for b in blocks]
    partial = len(blocks[-1]) % BLOCK_BYTES  # 0: the last block is whole
    header = np.array([len(blocks), BLOCK_BYTES, partial, *map(len, packed)], "<u8")
    return header.tobytes() + b"".join(packed)


def _string_array(name: str, strings: list[str]) -> str:
    """A VTK XML string array in ASCII: each string's bytes as numbers, each ending in 0."""
    codes = " ".join(" ".join(map(str, [*s.encode(), 0])) for s in strings)
    return (f'<DataArray type="String" Name={quoteattr(name)} NumberOfTuples="{len(strings)}" '
            f'format="ascii">{codes}</DataArray>')  # fmt: skip


def aux_arrays(cells: np.ndarray, aux: np.ndarray, materials: MaterialTable) -> dict:
    """The cell arrays of a frame's aux bytes (``uint8``, ``cells``' shape), by name:
    ``temperature`` with heat, ``speed`` with momentum (``float32``, the cells' shape)."""
    if materials.has_heat:
        return {"temperature": heat_of(materials).degrees(cells, aux).astype(np.float32)}
    age, _ = fall_state(aux.astype(np.int64))
    movers = momentum_of(materials).movers[cells & MATERIAL_MASK]
    return {"speed": np.where(movers, age / FALL_AGE_MAX, 0.0).astype(np.float32)}


def vti(
    cells: np.ndarray, materials: MaterialTable, step: int, aux: np.ndarray | None = None
) -> bytes:
    """One frame as a ``.vti`` file: ``cells`` ``uint8`` ``(nz, ny, nx)``, and with ``aux``
    (their aux bytes, a table with heat or momentum) :func:`aux_arrays` beside them."""
    nz, ny, nx = cells.shape
    flat = np.ascontiguousarray(cells).ravel()
    arrays = [
        ("material", "UInt8", (flat & MATERIAL_MASK).tobytes()),
        ("tag", "UInt8", (flat >> 3).tobytes()),
    ]
    if aux is not None:
        for name, values in aux_arrays(cells, aux, materials).items():
            arrays.append((name, "Float32", values.astype("<f4").ravel().tobytes()))
    arrays.append(("step", "Int64", np.array([step], "<i8").tobytes()))
    appended, offsets = [], []
    at = 0
    for _, _, data in arrays:
        offsets.append(at)
        appended.append(_compressed(data))
        at += len(appended[-1])
    extent = f"0 {nx} 0 {ny} 0 {nz}"
    cell_arrays = "".join(
        f'<DataArray type="{kind}" Name="{name}" format="appended" offset="{offset}"/>\n'
        for (name, kind, _), offset in zip(arrays[:-1], offsets, strict=False)
    )
    head = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="ImageData" version="1.0" byte_order="LittleEndian" header_type="UInt64"'
        ' compressor="vtkZLibDataCompressor">\n'
        f'<ImageData WholeExtent="{extent}" Origin="0 0 0" Spacing="1 1 1">\n'
        "<FieldData>\n"
        f'<DataArray type="Int64" Name="step" NumberOfTuples="1" format="appended" '
        f'offset="{offsets[-1]}"/>\n'
        f"{_string_array('material_names', list(materials.names))}\n"
        "</FieldData>\n"
        f'<Piece Extent="{extent}">\n'
        f'<CellData Scalars="material">\n{cell_arrays}'
        "</CellData>\n</Piece>\n</ImageData>\n"
        '<AppendedData encoding="raw">\n_'
    )
    return head.encode() + b"".join(appended) + b"\n</AppendedData>\n</VTKFile>\n"


def pvd(files: Iterable[tuple[int, str]]) -> str:
    """The ``.pvd`` collection of ``(step, file name)`` pairs, in order."""
    rows = "".join(f'<DataSet timestep="{t}" part="0" file={quoteattr(name)}/>\n'
                   for t, name in files)  # fmt: skip
    return ('<?xml version="1.0"?>\n<VTKFile type="Collection" version="1.0">\n<Collection>\n'
            f"{rows}</Collection>\n</VTKFile>\n")  # fmt: skip


def write_series(
    folder: str | Path,
    frames: Iterable[tuple[int, np.ndarray, np.ndarray | None]],
    materials: MaterialTable,
    name: str,
    progress: Callable[[int], None] | None = None,
) -> Path:
    """Write the frames ``(step, cells, aux)`` (``aux``: their aux bytes, or None) as
    ``folder/NAME_K.vti`` and ``folder/NAME.pvd``
    (open the ``.pvd`` in ParaView). The folder is built beside its place and renamed into
    it, so a failure leaves nothing half written; it must not exist yet. ``progress(k)``
    after each frame. Returns the ``.pvd``'s path."""
    folder = Path(folder)
    with new_folder(folder, f"--vtk {folder}") as build:
        listed = []
        for k, (step, cells, aux) in enumerate(frames):
            file = f"{name}_{k:05d}.vti"
            (build / file).write_bytes(vti(cells, materials, step, aux))
            listed.append((step, file))
            if progress is not None:
                progress(k)
        (build / f"{name}.pvd").write_text(pvd(listed))
    return folder / f"{name}.pvd"
