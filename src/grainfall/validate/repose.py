"""Angle of repose of each granular material, from a collapsed column and from a pour.

The heap's flank is fitted separately along the lattice axes and along its diagonals. Dry
sand stands at 30-35 degrees and gravel at 35-40 (e.g. Al-Hashemi and Al-Amoudi, Powder
Technology 330, 2018): the default sand and gravel have those angles of repose
(``Material.repose``); without one, a material stands at the lattice's own stable slopes, 45
degrees along the axes and 35.3 along the diagonals.
"""

from __future__ import annotations

import numpy as np

from ..materials import GRAVEL, MaterialTable, default
from ..simulation import Simulation
from ..sources import Source
from .result import Result

#: Name -> (table, reference angle in degrees, tolerance): the middle of each measured range.
MATERIALS = {
    "sand": (default(), 32.5, 2.5),
    "gravel": (default().with_material(GRAVEL), 37.5, 2.5),
}


def heightmap(cells: np.ndarray, material: int) -> np.ndarray:
    """Height of the top cell of ``material`` in each (y, x) column (0 where absent)."""
    occupied = (cells & 7) == material
    top = cells.shape[0] - np.argmax(occupied[::-1], axis=0)
    return np.where(occupied.any(axis=0), top, 0)


def flank_angles(height: np.ndarray) -> dict[str, float]:
    """Angles in degrees of the heap's flank (cells with ``0 < h < max``) fitted as ``h`` against
    the distance from the heap's centre: along the axes (within 15 degrees), along the
    diagonals, and over all directions."""
    ny, nx = height.shape
    cy, cx = np.average(np.indices(height.shape), axis=(1, 2), weights=height)
    yy, xx = np.meshgrid(np.arange(ny) - cy, np.arange(nx) - cx, indexing="ij")
    r = np.hypot(yy, xx)
    direction = np.degrees(np.arctan2(yy, xx)) % 90
    flank = (height > 0) & (height < height.max())
    picks = {
        "axes": flank & ((direction < 15) | (direction > 75)),
        "diagonals": flank & (np.abs(direction - 45) < 15),
        "all": flank,
    }
    return {
        k: float(np.degrees(np.arctan(-np.polyfit(r[m], height[m], 1)[0]))) if m.sum() > 3 else 0.0
        for k, m in picks.items()
    }


def collapse(
    table: MaterialTable, material: str, n: int = 40, backend="auto", seed=1, width: int = 4
):
    """Heightmap of a ``width x width`` column ``n`` high released in the middle of an
    ``n x n`` floor."""
    m = table.id(material)
    cells = np.zeros((n + 4, n, n), np.uint8)
    lo = n // 2 - width // 2
    cells[:n, lo : lo + width, lo : lo + width] = m
    sim = Simulation(cells, materials=table, backend=backend, seed=seed)
    sim.step(40 * n)
    return heightmap(sim.cells, m)


def pour(table: MaterialTable, material: str, n: int = 40, cells_poured: int = 6000, **kw):
    """Heightmap of ``cells_poured`` grains poured from a 2 x 2 spout at the top centre."""
    m = table.id(material)
    cells = np.zeros((n, n, n), np.uint8)
    c = n // 2
    region = (slice(n - 2, n - 1), slice(c - 1, c + 1), slice(c - 1, c + 1))
    spout = Source("emit", m, region, np.ones((1, 2, 2), bool))
    sim = Simulation(cells, materials=table, sources=[spout], **kw)
    while sim.source_totals[material] < cells_poured:
        sim.step(50)
    sim.sources = ()
    sim.step(4 * n)
    return heightmap(sim.cells, m)


def radii(height: np.ndarray) -> dict[str, float]:
    """The heap's radius (cells) along the lattice axes and along its diagonals: the 98th
    percentile of the distance from the heap's centre of its columns within 15 degrees of
    those directions (a stray grain at the toe does not count)."""
    ny, nx = height.shape
    cy, cx = np.average(np.indices(height.shape), axis=(1, 2), weights=height)
    yy, xx = np.meshgrid(np.arange(ny) - cy, np.arange(nx) - cx, indexing="ij")
    r = np.hypot(yy, xx)
    direction = np.degrees(np.arctan2(yy, xx)) % 90
    covered = height > 0
    sectors = {
        "axes": covered & ((direction < 15) | (direction > 75)),
        "diagonals": covered & (np.abs(direction - 45) < 15),
    }
    return {k: float(np.percentile(r[m], 98)) if m.any() else 0.0 for k, m in sectors.items()}


def experiment(quick: bool = False, backend: str = "auto") -> list[Result]:
    n = 40 if quick else 56
    results = []
    for name, (table, reference, tolerance) in MATERIALS.items():
        for method in ("collapse", "pour"):
            if method == "collapse":  # as wide as repose-angles' columns: a heap to measure
                height = collapse(table, name, n, backend, width=n // 5)
            else:
                height = pour(table, name, n, cells_poured=n**3 // 12, backend=backend)
            angles = flank_angles(height)

            def plot(ax, height=height, angles=angles):
                image = ax.imshow(height, origin="lower", cmap="viridis")
                ax.figure.colorbar(image, ax=ax, label="height (cells)")
                ax.set_title(
                    f"axes {angles['axes']:.1f}, diagonals {angles['diagonals']:.1f} degrees"
                )
                ax.set_xlabel("x (cells)")
                ax.set_ylabel("y (cells)")

            results.append(
                Result(
                    f"repose-{name}-{method}",
                    angles["all"],
                    "degrees",
                    reference,
                    tolerance,
                    f"dry {name}: {reference - tolerance:.0f}-{reference + tolerance:.0f} "
                    "degrees (Al-Hashemi and Al-Amoudi, Powder Technol. 330, 2018)",
                    note=(
                        f"axes {angles['axes']:.1f}, diagonals {angles['diagonals']:.1f}; "
                        f"Material(repose={table[name].repose:g})"
                    ),
                    plot=plot,
                    data=angles,
                )
            )
    return results
