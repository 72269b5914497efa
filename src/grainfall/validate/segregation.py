"""Segregation in a poured heap of two granular materials: sand and gravel.

Half sand (33 degrees) and half gravel (denser, 38 degrees) pour from one spout onto a floor. Real
binary heaps segregate as they form: the denser (and the smaller) grains sink through the
thin flowing layer on the flank and are caught near the pouring point, so they gather in the
heap's core, while the lighter (and the larger) ones run out to its foot (Drahun and
Bridgwater, Powder Technol. 36, 1983). The measure is the gravel fraction of the heap's inner
half (distance from the axis below half the heap's radius) over that of its outer half.

In the model grains of different densities never swap (gravity moves grains through fluids
only), so whatever it shows comes from their angles of repose: gravel stops on steeper slopes
than sand, nearer the spout.
"""

from __future__ import annotations

import numpy as np

from ..materials import GRAVEL, default
from ..simulation import Simulation
from ..sources import Source
from .result import Result

TABLE = default().with_material(GRAVEL)
SAND, GRAVEL_ID = TABLE.id("sand"), TABLE.id("gravel")


def pour_mixture(n: int = 56, cells_poured: int | None = None, backend="auto", seed=0):
    """The grid after ``cells_poured`` grains (``n**3 // 12`` by default), half sand and half
    gravel, fell from a 2 x 2 spout at the top centre of an ``n**3`` box (each material on one
    of its diagonals), and came to rest."""
    cells_poured = n**3 // 12 if cells_poured is None else cells_poured
    c = n // 2
    spout = (slice(n - 2, n - 1), slice(c - 1, c + 1), slice(c - 1, c + 1))
    diagonal = np.eye(2, dtype=bool)[None]  # the two materials on the spout's two diagonals
    spouts = [Source("emit", SAND, spout, diagonal), Source("emit", GRAVEL_ID, spout, ~diagonal)]
    sim = Simulation(np.zeros((n, n, n), np.uint8), TABLE, backend, seed, sources=spouts)
    while sim.source_totals["sand"] + sim.source_totals["gravel"] < cells_poured:
        sim.step(50)
    sim.sources = ()
    sim.step(4 * n)
    return sim.cells


def radial_profile(cells: np.ndarray, bins: int = 4) -> tuple[np.ndarray, np.ndarray, float]:
    """Gravel fraction of the heap's grains in ``bins`` rings of distance from the vertical
    axis through the grid's centre, the rings' outer edges as fractions of the heap's radius,
    and the inner half's fraction over the outer half's."""
    m = cells & 7
    z, y, x = np.nonzero((m == SAND) | (m == GRAVEL_ID))
    ny, nx = cells.shape[1:]
    r = np.hypot(y + 0.5 - ny / 2, x + 0.5 - nx / 2)
    r = r / r.max()
    gravel = m[z, y, x] == GRAVEL_ID
    edges = np.linspace(0, 1, bins + 1)[1:]
    ring = np.minimum((r * bins).astype(int), bins - 1)
    profile = np.array([gravel[ring == k].mean() for k in range(bins)])
    ratio = float(gravel[r < 0.5].mean() / gravel[r >= 0.5].mean())
    return profile, edges, ratio


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    n = 40 if quick else 56
    profile, edges, ratio = radial_profile(pour_mixture(n, backend=backend))

    def plot(ax):
        ax.bar(edges - 0.5 / len(edges), profile, width=0.9 / len(edges))
        ax.axhline(0.5, color="grey", linestyle=":", label="the poured mix")
        ax.set_xlabel("distance from the axis / the heap's radius (ring centres)")
        ax.set_ylabel("gravel fraction")
        ax.set_ylim(0, 1)
        ax.legend()

    return Result(
        "segregation",
        ratio,
        "gravel fraction, inner half / outer half",
        1.1,
        0.0,
        "the denser grains gather in a poured heap's core (Drahun and Bridgwater, Powder "
        "Technol. 36, 1983); met here when the core is at least 10% richer",
        note=(
            "rings from the axis out: "
            + ", ".join(f"{p:.2f}" for p in profile)
            + "; grains never swap by density in the model: gravel, steeper (38 degrees "
            "against 33), stops nearer the spout"
        ),
        plot=plot,
        data={"edges": edges.tolist(), "gravel_fraction": profile.tolist(), "ratio": ratio},
        side="at least",
    )
