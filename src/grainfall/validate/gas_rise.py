"""Gas rising time: a layer of gas released at the floor rises to the lid.

A bubble rises at a constant terminal velocity (Davies and Taylor, Proc. R. Soc. A 200,
1950), so the rise time grows linearly with the height: the fitted exponent of
``time ~ H^p`` is compared with 1.
"""

from __future__ import annotations

import numpy as np

from ..materials import default
from ..simulation import Simulation
from .result import Result

GAS = default().id("gas")


def rise_time(height: int, backend: str = "auto", seed: int = 0) -> int:
    """Steps until a 2-cell layer of gas released at the floor of an 8 x 8 column ``height``
    high fills the top 2 layers."""
    cells = np.zeros((height, 8, 8), np.uint8)
    cells[:2] = GAS
    sim = Simulation(cells, backend=backend, seed=seed)
    while not ((sim.cells[-2:] & 7) == GAS).all():
        sim.step(2)
        if sim.t > 20 * height:
            raise RuntimeError(f"gas not at the top after {sim.t} steps")
    return sim.t


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    heights = [16, 32, 64] if quick else [16, 32, 64, 128]
    times = [rise_time(h, backend) for h in heights]
    exponent = float(np.polyfit(np.log(heights), np.log(times), 1)[0])

    def plot(ax):
        ax.plot(heights, times, "o-")
        ax.set_xlabel("column height (cells)")
        ax.set_ylabel("steps to reach the lid")

    return Result(
        "gas-rise",
        exponent,
        "exponent of time ~ H^p",
        1.0,
        0.1,
        "bubbles rise at a constant terminal velocity (Davies and Taylor 1950)",
        note=", ".join(f"H={h}: {t} steps" for h, t in zip(heights, times, strict=True)),
        plot=plot,
        data={"heights": heights, "times": times},
    )
