"""Emitters and drains: regions that add or remove a material after every step.

They act between steps on the host, so they work the same with every backend, and they are
deterministic: a run with sources is still fully determined by (grid, materials, seed, t).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from .core import MATERIAL_MASK, MAX_STEP, VOID_ID

Region = tuple[slice, slice, slice]


@dataclass(frozen=True, eq=False)
class Source:
    """After each step ``t`` with ``t % every == 0``, an ``"emit"`` source turns the void cells
    of its region into ``material`` and a ``"drain"`` turns cells of ``material`` into void
    (the new cells carry no tags).

    Attributes:
        action: ``"emit"`` or ``"drain"``.
        material: material id.
        region: ``(z, y, x)`` slices of the grid.
        mask: boolean array of the region's shape: the cells of the region that belong to it.
        every: act after every ``every``-th step.
        energy: for an emitter of a material with heat, the energy (aux byte, 0..255) of the
            cells it makes; None: its material's temperature (``Rules.fresh_aux``).
    """

    action: Literal["emit", "drain"]
    material: int
    region: Region
    mask: np.ndarray
    every: int = 1
    energy: int | None = None

    def __post_init__(self) -> None:
        if self.action not in ("emit", "drain"):
            raise ValueError(f"source action must be 'emit' or 'drain', got {self.action!r}")
        every = self.every
        if isinstance(every, bool) or not isinstance(every, int) or not 1 <= every <= MAX_STEP:
            raise ValueError(f"source 'every' must be an integer in 1..2**62, got {every!r}")
        energy = self.energy
        if energy is not None and (
            isinstance(energy, bool) or not isinstance(energy, int) or not 0 <= energy <= 255
        ):
            raise ValueError(f"source 'energy' must be an integer in 0..255, got {energy!r}")
        if energy is not None and self.action != "emit":
            raise ValueError("a source's energy is for an emitter (a drain makes void)")

    def apply(self, block: np.ndarray) -> int:
        """Change ``block`` (the grid over ``region``) in place; return the cells changed."""
        wanted = VOID_ID if self.action == "emit" else self.material
        hit = self.mask & ((block & MATERIAL_MASK) == wanted)
        block[hit] = self.material if self.action == "emit" else VOID_ID
        return int(np.count_nonzero(hit))
