"""The brush: what a stroke of the viewer (the page, the notebook widget) does to the grid.

Its JavaScript twin, ``static/brush.js``, does the same on a page that steps the scene
itself; the tests hold the two equal.
"""

from __future__ import annotations

import numpy as np

from ..core import MATERIAL_MASK, SOLID_ID, VOID_ID


def brush_region(shape: tuple[int, int, int], centre: tuple[int, int, int], radius: int):
    """``(region, mask)``: the grid's ``(z, y, x)`` slices around ``centre`` (x, y, z) and the
    cells of them within ``radius`` of it."""
    x, y, z = centre
    nz, ny, nx = shape
    region = tuple(
        slice(max(0, c - radius), min(n, c + radius + 1)) for c, n in ((z, nz), (y, ny), (x, nx))
    )
    zz, yy, xx = np.ogrid[region]
    mask = (xx - x) ** 2 + (yy - y) ** 2 + (zz - z) ** 2 <= radius * radius
    return region, mask


def paint(block: np.ndarray, mask: np.ndarray, tool: str, material: int) -> int:
    """Apply a brush to ``block`` in place; returns the cells changed. ``pour`` fills void
    cells with ``material``, ``solid`` fills void cells with solid, ``erase`` voids all."""
    ids = block & MATERIAL_MASK
    if tool == "erase":
        hit = mask & (ids != VOID_ID)
        block[hit] = VOID_ID
    else:
        hit = mask & (ids == VOID_ID)
        block[hit] = material if tool == "pour" else SOLID_ID
    return int(np.count_nonzero(hit))
