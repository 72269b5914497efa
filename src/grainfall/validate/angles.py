"""Materials with their own angle of repose (``Material(..., repose=DEGREES)``): a heap from a
collapsed column and a heap from a pour stand at the angle asked for, and stay round.

Each angle is a granular material of its own beside the default table's; the heap's flank is
fitted over all directions (:func:`grainfall.validate.repose.flank_angles`), and its radius
along the lattice axes is compared with its radius along the diagonals.
"""

from __future__ import annotations

import math

from ..materials import Kind, Material, default
from .repose import collapse, flank_angles, pour, radii
from .result import Result

#: The angles measured (degrees) and the tolerance the issue asks for.
ANGLES = (25.0, 35.0, 45.0, 60.0)
TOLERANCE = 3.0
#: Radius along the axes over radius along the diagonals: round within 10%.
ROUND_TOLERANCE = 0.1


def cone_cells(radius: float, angle: float) -> int:
    """Cells in a cone of ``radius`` whose flank stands at ``angle`` degrees."""
    return round(math.pi * radius**3 * math.tan(math.radians(angle)) / 3)


def material_table(angle: float):
    """The default table and a granular material ``grains`` that stands at ``angle``."""
    grains = Material("grains", Kind.GRANULAR, 1700.0, (200, 160, 90, 255), repose=angle)
    return default().with_material(grains)


def experiment(quick: bool = False, backend: str = "auto") -> list[Result]:
    n = 40 if quick else 64
    results = []
    for angle in ANGLES:
        table = material_table(angle)
        heaps = {
            "collapse": collapse(table, "grains", n, backend, width=n // 5),
            # a cone 0.4 n in radius at that angle: the heap stays clear of the walls
            "pour": pour(
                table, "grains", n, cells_poured=cone_cells(0.4 * n, angle), backend=backend
            ),
        }
        for method, height in heaps.items():
            angles, radius = flank_angles(height), radii(height)

            def plot(ax, height=height, angles=angles, radius=radius):
                image = ax.imshow(height, origin="lower", cmap="viridis")
                ax.figure.colorbar(image, ax=ax, label="height (cells)")
                ax.set_title(
                    f"axes {angles['axes']:.1f}, diagonals {angles['diagonals']:.1f} degrees; "
                    f"radius {radius['axes']:.1f} / {radius['diagonals']:.1f}"
                )
                ax.set_xlabel("x (cells)")
                ax.set_ylabel("y (cells)")

            label = f"repose-{angle:g}-{method}"
            results.append(
                Result(
                    label,
                    angles["all"],
                    "degrees",
                    angle,
                    TOLERANCE,
                    f"the angle asked for, Material(repose={angle:g}), within 3 degrees",
                    note=f"axes {angles['axes']:.1f}, diagonals {angles['diagonals']:.1f}",
                    plot=plot,
                    data=angles,
                )
            )
            results.append(
                Result(
                    f"{label}-round",
                    radius["axes"] / radius["diagonals"],
                    "radius along the axes / along the diagonals",
                    1.0,
                    ROUND_TOLERANCE,
                    "a round heap: the same radius in every direction",
                    note=f"radius {radius['axes']:.1f} along the axes, "
                    f"{radius['diagonals']:.1f} along the diagonals",
                    plot=plot,
                    data=radius,
                )
            )
    return results
