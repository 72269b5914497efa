"""Silo discharge: the flow out of a round orifice against fill height and orifice size.

A flat-bottomed cylindrical silo of sand drains through a round orifice of diameter ``D`` in
its floor; grains that leave are removed at the bottom of the grid. The sand has momentum
(:meth:`~grainfall.materials.MaterialTable.with_momentum`): Beverloo's law needs grains that
gather speed as they fall; the exponent without it is reported beside. Real grains flow at a rate
independent of the fill height while it is above about one orifice diameter (the walls carry
the weight: Janssen), and the rate follows Beverloo's law ``W ~ (D - k d)^(5/2)`` (Mankoc et
al., Granular Matter 9, 2007: k about 1.5). A flat floor keeps a dead zone of grains at the
angle of repose around the orifice, so the flow stops before the silo is empty; only the span
while the fill is above 1.5 D and grains still flow is measured.
"""

from __future__ import annotations

import numpy as np

from ..materials import default
from ..scenes.builtin import silo_of
from ..simulation import Simulation
from .result import Result

SAND = default().id("sand")
#: The references of the silo's experiments (:class:`~grainfall.validate.Result` fields).
BEVERLOO = {
    "unit": "exponent beta of W ~ (D - k)^beta",
    "reference": 2.5,
    "tolerance": 0.3,
    "source": "Beverloo's law in 3D, beta = 5/2 (Mankoc et al., Granular Matter 9, 2007)",
}
JANSSEN = {
    "reference": 1.0,
    "tolerance": 0.1,
    "source": "Janssen effect: the rate does not depend on the fill above ~1 D (Beverloo 1961)",
}


def silo(radius: int = 10, height: int = 40, orifice: float = 4.0, below: int = 6):
    """A silo grid and the drain under it (the built-in ``silo`` scene's geometry,
    :func:`grainfall.scenes.builtin.silo_of`). The floor is at ``z = below``; the sand fills
    the cylinder above it to ``height``; the orifice is the disc of diameter ``orifice`` at the
    centre of the floor. Returns ``(cells, drain, floor z)``."""
    scene = silo_of(radius, height, orifice, below)
    return scene.cells(), scene.sources()[0], below


def discharge(radius=10, height=40, orifice=4.0, window=20, backend="auto", seed=0, materials=None):
    """Fill height (cells above the floor, mean over the silo) and discharge rate (grains per
    step) over windows of ``window`` steps while sand remains in the silo; ``materials``: the
    default table if None."""
    cells, drain, floor = silo(radius, height, orifice)
    sim = Simulation(cells, materials, backend=backend, seed=seed, sources=[drain])
    area = float(np.count_nonzero((cells[floor + 1] & 7) == SAND))
    inside = int(((cells[floor + 1 :] & 7) == SAND).sum())
    fills, rates = [], []
    while inside > 0.02 * area * height and sim.t < 400 * height:
        sim.step(window)
        now = int(((sim.cells[floor + 1 :] & 7) == SAND).sum())
        fills.append((inside + now) / 2 / area)
        rates.append((inside - now) / window)
        inside = now
        if len(rates) > 3 and max(rates[-3:]) == 0:
            break  # the dead zone is all that is left
    return np.array(fills), np.array(rates)


def beverloo_fit(diameters, rates) -> tuple[float, float]:
    """``(beta, k)`` of ``W = C (D - k)^beta`` (k on a grid below the smallest D)."""
    diameters, rates = np.asarray(diameters, float), np.asarray(rates, float)
    best = (np.inf, 0.0, 0.0)
    for k in np.linspace(0.0, diameters.min() * 0.95, 96):
        x = np.log(diameters - k)
        beta, c = np.polyfit(x, np.log(rates), 1)
        residual = float(np.sum((np.log(rates) - beta * x - c) ** 2))
        best = min(best, (residual, float(beta), float(k)))
    return best[1], best[2]


def steady_rate(fills, rates, orifice):
    """Mean rate of the steady flow, and the rates of the first and last third of its span:
    from when the fill has dropped by one orifice diameter (the column over the just-opened
    orifice falls freely first) while it is above 1.5 diameters and grains flow (until the
    rate, a running mean over 5 windows, first falls under a fifth of its largest)."""
    smooth = np.convolve(rates, np.ones(5) / 5, mode="same")
    flowing = smooth >= 0.2 * smooth.max()
    end = int(np.argmin(flowing[1:])) + 1 if not flowing[1:].all() else rates.size
    fills, rates = fills[:end], rates[:end]
    span = rates[(fills <= fills[0] - orifice) & (fills > 1.5 * orifice)]
    third = max(1, span.size // 3)
    return float(span.mean()), float(span[:third].mean()), float(span[-third:].mean())


def plot_discharge(ax, series: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
    """Draw each labelled ``(fills, rates)`` of :func:`discharge` against the emptying fill."""
    for label, (fills, rates) in series.items():
        ax.plot(fills, rates, label=label)
    ax.set_xlabel("fill height (cells)")
    ax.set_ylabel("discharge (grains per step)")
    ax.invert_xaxis()
    ax.legend()


def plot_beverloo(ax, diameters, rates, beta: float, k: float) -> None:
    """Draw the steady ``rates`` against the orifice ``diameters`` (log-log) and the fit
    ``(D - k)^beta`` through the widest."""
    ax.loglog(diameters, rates, "o", label="measured")
    d = np.linspace(min(diameters), max(diameters), 50)
    scale = rates[-1] / (diameters[-1] - k) ** beta
    ax.loglog(d, scale * (d - k) ** beta, "--", label=f"(D - {k:.2f})^{beta:.2f}")
    ax.set_xlabel("orifice diameter D (cells)")
    ax.set_ylabel("discharge (grains per step)")
    ax.legend()


def experiment(quick: bool = False, backend: str = "auto") -> list[Result]:
    radius, height = (10, 40) if quick else (14, 56)
    diameters = [2.0, 4.0, 6.0] if quick else [2.0, 4.0, 6.0, 8.0]
    momentum = default().with_momentum()
    series = {d: discharge(radius, height, d, backend=backend, materials=momentum)
              for d in diameters}  # fmt: skip
    means, firsts, lasts = zip(*(steady_rate(*series[d], d) for d in diameters), strict=True)
    beta, k = beverloo_fit(diameters, means)
    plain = [steady_rate(*discharge(radius, height, d, backend=backend), d)[0] for d in diameters]
    paper_beta, paper_k = beverloo_fit(diameters, plain)
    mid = diameters.index(4.0)
    drift = lasts[mid] / firsts[mid]

    def plot_fill(ax):
        plot_discharge(ax, {f"D = {d:g}": series[d] for d in diameters})

    def plot_size(ax):
        plot_beverloo(ax, diameters, means, beta, k)

    return [
        Result(
            "silo-fill-height",
            drift,
            "last third / first third of the rate",
            **JANSSEN,
            note=(
                f"with momentum, D = 4: {firsts[mid]:.2f} then {lasts[mid]:.2f} grains/step (a "
                "grain carried down over a falling one but beside one at rest is held by "
                "friction, so the column over the orifice does not fall as one)"
            ),
            plot=plot_fill,
            data={"diameters": diameters, "first": list(firsts), "last": list(lasts)},
        ),
        Result(
            "silo-beverloo",
            beta,
            **BEVERLOO,
            note=(
                f"with momentum, k = {k:.2f} cells: grains at rest over the orifice start to fall "
                "where the grains under them have left, and gather speed as they fall, so the "
                "wider the orifice, the faster they leave it; without momentum (every grain "
                f"at one cell per step) the exponent is {paper_beta:.2f} (k = {paper_k:.2f})"
            ),
            plot=plot_size,
            data={"diameters": diameters, "rates": list(means), "k": k, "without": plain},
        ),
    ]
