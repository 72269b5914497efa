"""Silo discharge through wide orifices: Beverloo's law over orifices of 4 to 16 cells.

The ``silo`` experiment (:mod:`grainfall.validate.silo`) measures the law over orifices of 2
to 8 cells in one silo; this one asks for what real silos give up to 16 (Mankoc et al.,
Granular Matter 9, 2007: ``W ~ (D - k d)^(5/2)`` with the rate independent of the fill), in
silos wide enough for each orifice (a radius of at least 1.75 D, so the walls stand 1.25 D or
more from the orifice's rim) and tall enough to leave a steady span (at least 4.5 D of
fill). The sand has momentum, as in ``silo``.
"""

from __future__ import annotations

import math

import numpy as np

from ..materials import default
from .result import Result
from .silo import (
    BEVERLOO,
    JANSSEN,
    beverloo_fit,
    discharge,
    plot_beverloo,
    plot_discharge,
    steady_rate,
)


def geometry(orifice: float, quick: bool) -> tuple[int, int]:
    """``(radius, height)`` in cells of the silo for an orifice of diameter ``orifice``."""
    radius, height = (10, 40) if quick else (14, 56)
    return max(radius, math.ceil(1.75 * orifice)), max(height, math.ceil(4.5 * orifice))


def experiment(quick: bool = False, backend: str = "auto") -> list[Result]:
    diameters = [4.0, 8.0, 12.0] if quick else [4.0, 6.0, 8.0, 12.0, 16.0]
    momentum = default().with_momentum()
    series, rates, drifts = {}, [], []
    for d in diameters:
        radius, height = geometry(d, quick)
        series[d] = discharge(radius, height, d, backend=backend, materials=momentum)
        mean, first, last = steady_rate(*series[d], d)
        rates.append(mean)
        drifts.append(last / first)
    beta, k = beverloo_fit(diameters, rates)
    beta_k0 = float(np.polyfit(np.log(diameters), np.log(rates), 1)[0])
    mid = diameters.index(8.0)
    narrow, wide = (math.log(rates[b] / rates[a]) / math.log(diameters[b] / diameters[a])
                    for a, b in ((0, mid), (mid, -1)))  # fmt: skip
    worst = int(np.argmax(np.abs(np.log(drifts))))

    def plot_size(ax):
        plot_beverloo(ax, diameters, rates, beta, k)

    def plot_fill(ax):
        labels = {d: f"D = {d:g} (radius {geometry(d, quick)[0]})" for d in diameters}
        plot_discharge(ax, {labels[d]: series[d] for d in diameters})

    sizes = ", ".join(f"{d:g}" for d in diameters)
    return [
        Result(
            "silo-wide-beverloo",
            beta,
            **BEVERLOO,
            note=(
                f"with momentum, D = {sizes} cells: k = {k:.2f} cells (with k = 0 the exponent "
                f"is {beta_k0:.2f}); the log-log slope is {narrow:.2f} from D = "
                f"{diameters[0]:g} to 8 and {wide:.2f} from 8 to {diameters[-1]:g}"
            ),
            plot=plot_size,
            data={
                "diameters": diameters,
                "rates": rates,
                "k": k,
                "beta_k0": beta_k0,
                "slopes": [narrow, wide],
            },
        ),
        Result(
            "silo-wide-fill-height",
            drifts[worst],
            "last third / first third of the rate, the orifice furthest from 1",
            **JANSSEN,
            note=(
                f"D = {diameters[worst]:g}: {drifts[worst]:.2f}; by orifice "
                + ", ".join(f"{d:g}: {r:.2f}" for d, r in zip(diameters, drifts, strict=True))
                + (
                    " (faster under a fuller silo)"
                    if drifts[worst] < 1
                    else " (slower under a fuller silo)"
                )
            ),
            plot=plot_fill,
            data={"diameters": diameters, "drifts": drifts},
        ),
    ]
