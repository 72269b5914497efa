"""How a distributed run cuts its grid: slabs of whole layers, one per process.

A process *owns* the layers ``lo .. hi - 1`` of the grid and holds, besides them, up to
:data:`HALO` layers of each neighbour (its *halo*). Slab boundaries fall on multiples of a
*unit* of layers: even, so that every process's blocks line up with the whole grid's, and the
depth of the zarr chunks of a distributed run, so that each process writes whole chunks.
Cutting along z only keeps every row ``(z, y)`` in one process, which the levelling pass uses.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from ..errors import InputError

#: Layers in the chunks of a distributed run, and the smallest slab (but the last).
UNIT = 8
#: Halo layers on each side: after ``k`` block steps without an exchange the outer ``k``
#: layers of a process's layers are wrong (their blocks saw the edge as solid), so a halo of
#: ``HALO`` layers keeps the owned layers exact for ``HALO`` steps, and the layer just beside
#: them (which the levelling pass reads) for ``HALO - 1``: the steps between two exchanges.
HALO = 8


@dataclass(frozen=True)
class Part:
    """One process's share of a grid of ``nz`` layers.

    Attributes:
        rank: the process (0 .. size - 1); rank 0 holds the floor.
        lo, hi: the layers it owns, ``lo .. hi - 1``.
        below, above: halo layers it holds under ``lo`` and over ``hi``.
    """

    rank: int
    lo: int
    hi: int
    below: int
    above: int

    @property
    def first(self) -> int:
        """The grid layer of the first layer it holds (even)."""
        return self.lo - self.below

    @property
    def held(self) -> tuple[int, int]:
        """The layers it holds, owned and halo: ``(first, last + 1)``."""
        return self.first, self.hi + self.above

    @property
    def owned(self) -> slice:
        """Its owned layers within the layers it holds."""
        return slice(self.below, self.below + self.hi - self.lo)


def plan(nz: int, size: int, unit: int = UNIT) -> list[Part]:
    """Cut ``nz`` layers into ``size`` slabs of whole ``unit``s, as even as they come (the
    last unit may be short, for a grid that is not a multiple of it)."""
    if unit % 2 or (size > 1 and unit < HALO):
        raise InputError(
            f"slabs of {unit} layers cannot be stepped apart (they must be even and at least "
            f"{HALO} layers)"
        )
    units = -(-nz // unit)
    if size > units:
        raise InputError(
            f"a grid of {nz} layers splits into at most {units} slab(s) of {unit} layers: "
            f"run it on at most {units} process(es), not {size}"
        )
    base, extra = divmod(units, size)
    bounds = [0]
    for rank in range(size):
        bounds.append(min(nz, bounds[-1] + (base + (rank < extra)) * unit))
    return [
        Part(r, lo, hi, min(HALO, lo), min(HALO, nz - hi))
        for r, (lo, hi) in enumerate(itertools.pairwise(bounds))
    ]
