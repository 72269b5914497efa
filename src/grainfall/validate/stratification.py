"""Density stratification: the mixed ``layers`` scene sorts by density.

Sand, water, oil and gas start mixed at random. Archimedes: each ends in its own layer, densest
lowest. Purity is, for each material, the fraction of the cells of its expected band (the
layers it would fill if perfectly sorted) that hold it.
"""

from __future__ import annotations

import numpy as np

from ..scenes import builtin
from .result import Result


def purities(cells: np.ndarray, materials) -> dict[str, float]:
    """Purity of each mobile material's band, the bands stacked by density from the floor
    (gases from the lid down)."""
    m = cells & 7
    layer = cells.shape[1] * cells.shape[2]
    out = {}
    for rises in (False, True):
        view = m[::-1] if rises else m
        kinds = ("gas",) if rises else ("granular", "liquid")
        members = [i for i, mat in enumerate(materials) if mat.kind.value in kinds]
        members.sort(key=lambda i: -materials[i].density if not rises else materials[i].density)
        z = 0
        for i in members:
            count = int((m == i).sum())
            depth = max(1, round(count / layer))
            band = view[z : z + depth]
            out[materials[i].name] = float((band == i).mean())
            z += depth
    return out


def experiment(quick: bool = False, backend: str = "auto") -> Result:
    n = 48  # the scene's default size; cheap enough for quick runs
    scene = builtin("layers", n)
    sim = scene.simulation(backend=backend, seed=0)
    steps, history = [], []
    for _ in range(8):
        sim.step(500)
        steps.append(sim.t)
        history.append(purities(sim.cells, scene.materials))
    final = history[-1]

    def plot(ax):
        for name in final:
            ax.plot(steps, [h[name] for h in history], label=name)
        ax.set_xlabel("step")
        ax.set_ylabel("purity of its layer")
        ax.set_ylim(0, 1.05)
        ax.legend()

    return Result(
        "stratification",
        min(final.values()),
        "lowest layer purity",
        1.0,
        0.1,
        "Archimedes: immiscible fluids and grains settle in order of density",
        note=", ".join(f"{k} {v:.3f}" for k, v in final.items()) + f" after {steps[-1]} steps",
        plot=plot,
        data={"steps": steps, "purity": history},
    )
