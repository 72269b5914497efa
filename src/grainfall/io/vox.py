"""MagicaVoxel ``.vox`` files, read and written from the published format description
(``MagicaVoxel-file-format-vox.txt`` and its scene-graph extension), since no maintained
Python library covers multi-model files.

A file is ``"VOX "``, a version (150, or 200 with a scene graph) and a ``MAIN`` chunk whose
children are, per model, a ``SIZE`` chunk (x, y, z) and an ``XYZI`` chunk (voxels as x, y, z,
colour index bytes), then optionally the scene graph (``nTRN`` / ``nGRP`` / ``nSHP`` nodes that
place the models) and an ``RGBA`` palette (colour index ``i`` is entry ``i - 1``). Every chunk
is its 4-byte id, the sizes of its content and of its children, then both.

A model holds at most 256 voxels per axis, so a larger grid is written as several models,
each placed by a translation node; MagicaVoxel puts a model's voxel ``(0, 0, 0)`` at its
translation minus ``size // 2``. Material ``m`` (1..7) is written as colour index ``m`` with
the material's colour in the palette; reading maps each colour index to the material of the
nearest colour (exact for files this module wrote; without a palette, index ``i`` is material
``i``, and solid beyond the table). Tags (the high 5 bits) are not kept.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from ..core import MATERIAL_MASK, SOLID_ID
from ..errors import GrainfallError
from ..files import write_atomic
from ..materials import MaterialTable, default

#: Largest model along an axis (MagicaVoxel's limit) and largest grid a file may describe.
MAX_MODEL = 256
MAX_CELLS = 2**32


class VoxError(GrainfallError, ValueError):
    """A file is not a readable ``.vox`` file; the message names it and says why."""


def write(path: str | Path, cells: np.ndarray, materials: MaterialTable | None = None) -> None:
    """Write ``cells`` (``uint8``, ``(nz, ny, nx)``) as a ``.vox`` file, atomically."""
    table = default() if materials is None else materials
    ids = cells & MATERIAL_MASK
    nz, ny, nx = ids.shape
    models = []  # (origin (x, y, z), size (x, y, z), voxels (n, 4) uint8)
    for z0 in range(0, nz, MAX_MODEL):
        for y0 in range(0, ny, MAX_MODEL):
            for x0 in range(0, nx, MAX_MODEL):
                part = ids[z0 : z0 + MAX_MODEL, y0 : y0 + MAX_MODEL, x0 : x0 + MAX_MODEL]
                z, y, x = np.nonzero(part)
                voxels = np.stack([x, y, z, part[z, y, x]], axis=1).astype(np.uint8)
                size = (part.shape[2], part.shape[1], part.shape[0])
                models.append(((x0, y0, z0), size, voxels))
    children = [_chunk(b"PACK", struct.pack("<i", len(models)))]
    for _, size, voxels in models:
        children.append(_chunk(b"SIZE", struct.pack("<3i", *size)))
        children.append(_chunk(b"XYZI", struct.pack("<i", len(voxels)) + voxels.tobytes()))
    children += _scene_graph(models)
    palette = np.zeros((256, 4), dtype=np.uint8)
    palette[:, 3] = 255
    for i, material in enumerate(table):
        if i:
            palette[i - 1] = material.color
    children.append(_chunk(b"RGBA", palette.tobytes()))
    body = b"".join(children)
    data = b"VOX " + struct.pack("<i", 200) + b"MAIN" + struct.pack("<ii", 0, len(body)) + body
    write_atomic(path, data)


def _chunk(tag: bytes, content: bytes, children: bytes = b"") -> bytes:
    return tag + struct.pack("<ii", len(content), len(children)) + content + children


def _dict(items: dict[str, str]) -> bytes:
    out = [struct.pack("<i", len(items))]
    for key, value in items.items():
        for text in (key.encode(), value.encode()):
            out.append(struct.pack("<i", len(text)) + text)
    return b"".join(out)


def _scene_graph(models) -> list[bytes]:
    """Root transform -> group -> (transform -> shape) per model."""
    n = len(models)
    nodes = [
        _chunk(b"nTRN", struct.pack("<i", 0) + _dict({})
               + struct.pack("<iiii", 1, -1, -1, 1) + _dict({})),
        _chunk(b"nGRP", struct.pack("<i", 1) + _dict({}) + struct.pack("<i", n)
               + struct.pack(f"<{n}i", *[2 + 2 * k for k in range(n)])),
    ]  # fmt: skip
    for k, (origin, size, _) in enumerate(models):
        centre = " ".join(str(o + s // 2) for o, s in zip(origin, size, strict=True))
        nodes.append(
            _chunk(b"nTRN", struct.pack("<i", 2 + 2 * k) + _dict({})
                   + struct.pack("<iiii", 3 + 2 * k, -1, 0, 1) + _dict({"_t": centre}))
        )  # fmt: skip
        nodes.append(
            _chunk(b"nSHP", struct.pack("<i", 3 + 2 * k) + _dict({})
                   + struct.pack("<ii", 1, k) + _dict({}))
        )  # fmt: skip
    return nodes


class _Reader:
    def __init__(self, data: bytes, name: str) -> None:
        self.data, self.name = data, name

    def need(self, pos: int, n: int, what: str) -> None:
        if n < 0 or pos < 0:
            raise VoxError(f"{self.name}: a negative size (in {what} at byte {pos})")
        if pos + n > len(self.data):
            raise VoxError(f"{self.name}: truncated (in {what} at byte {pos})")

    def ints(self, pos: int, n: int, what: str) -> tuple[int, ...]:
        self.need(pos, 4 * n, what)
        return struct.unpack_from(f"<{n}i", self.data, pos)

    def string(self, pos: int, what: str) -> tuple[str, int]:
        (size,) = self.ints(pos, 1, what)
        self.need(pos + 4, size, what)
        return self.data[pos + 4 : pos + 4 + size].decode("utf-8", "replace"), pos + 4 + size


def read(path: str | Path, materials: MaterialTable | None = None) -> np.ndarray:
    """Read a ``.vox`` file as a grid (``uint8``, ``(nz, ny, nx)``) of ``materials`` ids."""
    table = default() if materials is None else materials
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise VoxError(f"{path}: cannot read: {exc.strerror}") from None
    r = _Reader(data, str(path))
    if len(data) < 8 or data[:4] != b"VOX ":
        raise VoxError(f"{path}: not a MagicaVoxel .vox file (it does not start with 'VOX ')")
    r.need(8, 12, "MAIN")
    if data[8:12] != b"MAIN":
        raise VoxError(f"{path}: no MAIN chunk where one must start")
    content, children = r.ints(12, 2, "MAIN")
    if content < 0 or children < 0:
        raise VoxError(f"{path}: the MAIN chunk has a negative size")
    end = 20 + content + children
    r.need(20, content + children, "MAIN")
    sizes, voxel_sets, translations, shape_of = [], [], {}, {}
    palette = None
    pos = 20 + content
    while pos < end:
        r.need(pos, 12, "a chunk header")
        tag = data[pos : pos + 4]
        n_content, n_children = r.ints(pos + 4, 2, _tag_name(tag))
        if n_content < 0 or n_children < 0:
            raise VoxError(f"{path}: chunk {_tag_name(tag)!r} at byte {pos} has a negative size")
        body = pos + 12
        r.need(body, n_content + n_children, _tag_name(tag))
        if tag == b"SIZE":
            sizes.append(r.ints(body, 3, "SIZE"))
        elif tag == b"XYZI":
            (count,) = r.ints(body, 1, "XYZI")
            if count < 0 or 4 + 4 * count > n_content:
                raise VoxError(f"{path}: an XYZI chunk at byte {pos} counts {count} voxels")
            r.need(body + 4, 4 * count, "XYZI")
            voxel_sets.append(np.frombuffer(data, np.uint8, 4 * count, body + 4).reshape(count, 4))
        elif tag == b"RGBA":
            r.need(body, 1024, "RGBA")
            palette = np.frombuffer(data, np.uint8, 1024, body).reshape(256, 4)
        elif tag == b"nTRN":
            (node,) = r.ints(body, 1, "nTRN")
            _, p = _read_dict(r, body + 4)
            child, _reserved, _layer, frames = r.ints(p, 4, "nTRN")
            attrs, _ = _read_dict(r, p + 16) if frames else ({}, p)
            translations[child] = tuple(int(v) for v in attrs.get("_t", "0 0 0").split())
        elif tag == b"nSHP":
            (node,) = r.ints(body, 1, "nSHP")
            _, p = _read_dict(r, body + 4)
            (count,) = r.ints(p, 1, "nSHP")
            if count:
                shape_of[r.ints(p + 4, 1, "nSHP")[0]] = node
        pos = body + n_content + n_children
    if not sizes or len(sizes) != len(voxel_sets):
        raise VoxError(f"{path}: no complete model (SIZE and XYZI chunks)")
    for size in sizes:
        if not all(1 <= s <= MAX_MODEL for s in size):
            raise VoxError(f"{path}: a model's SIZE {size} is outside 1..{MAX_MODEL} per axis")
    origins = []
    for k, size in enumerate(sizes):
        node = shape_of.get(k)
        t = translations.get(node) if node is not None else None
        if t is None or len(t) != 3:
            origins.append((0, 0, 0))
        else:
            origins.append(tuple(ti - si // 2 for ti, si in zip(t, size, strict=True)))
    lo = np.min(np.array(origins), axis=0)
    hi = np.max(np.array(origins) + np.array(sizes), axis=0)
    nx, ny, nz = (hi - lo).tolist()
    if nx * ny * nz > MAX_CELLS:
        raise VoxError(
            f"{path}: its models span {nx}x{ny}x{nz} cells, more than the {MAX_CELLS:,} "
            "a grid read from a .vox file may hold"
        )
    cells = np.zeros((nz, ny, nx), dtype=np.uint8)
    lookup = _palette_to_materials(palette, table)
    for origin, size, voxels in zip(origins, sizes, voxel_sets, strict=True):
        if len(voxels) == 0:
            continue
        x, y, z, colour = (voxels[:, i].astype(np.int64) for i in range(4))
        if (x >= size[0]).any() or (y >= size[1]).any() or (z >= size[2]).any():
            raise VoxError(f"{path}: a voxel lies outside its model's SIZE")
        ox, oy, oz = (o - lo_i for o, lo_i in zip(origin, lo, strict=True))
        cells[z + oz, y + oy, x + ox] = lookup[colour]
    return cells


def _tag_name(tag: bytes) -> str:
    """A chunk tag for messages: as text when printable, else as its bytes."""
    return tag.decode("ascii") if all(33 <= b < 127 for b in tag) else repr(tag)


def _read_dict(r: _Reader, pos: int) -> tuple[dict[str, str], int]:
    (count,) = r.ints(pos, 1, "a DICT")
    pos += 4
    items = {}
    for _ in range(count):
        key, pos = r.string(pos, "a DICT")
        value, pos = r.string(pos, "a DICT")
        items[key] = value
    return items, pos


def _palette_to_materials(palette: np.ndarray | None, table: MaterialTable) -> np.ndarray:
    """Material id for each colour index 0..255 (0 is empty): the nearest material colour."""
    if palette is None:  # no palette: colour index i is material i (solid beyond the table)
        lookup = np.arange(256)
        lookup[lookup >= len(table)] = SOLID_ID
        return lookup.astype(np.uint8)
    colours = np.array([m.color for m in table], dtype=np.int64)[1:]  # not the void
    entries = np.concatenate([np.zeros((1, 4), np.uint8), palette[:255]]).astype(np.int64)
    distance = ((entries[:, None, :] - colours[None, :, :]) ** 2).sum(axis=2)
    lookup = (np.argmin(distance, axis=1) + 1).astype(np.uint8)
    lookup[0] = 0
    return lookup
