"""The passes on the host: what runs after every ``LEVEL_EVERY``-th block step where a
backend keeps its grid in host memory (the cpu backend, and a GPU backend whose grid is too
large for its device passes). :func:`run` runs the levelling pass of each fluid
(:mod:`grainfall.backends.levelling`) and then the sliding pass of the grains with an angle of
repose (:mod:`grainfall.backends.sliding`), and equals
:func:`grainfall.backends.reference.passes`, their specification, bit for bit. On a device,
:mod:`grainfall.backends.passes` is the same as a program of kernels.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from ..core import level_key
from ..rules import Rules
from . import levelling, sliding
from .bricks import bricks_of


@dataclass(frozen=True)
class PassResult:
    """What one round of the passes did.

    Attributes:
        moved: ``(k, 3)`` int64 ``(z, y, x)`` of the cells it swapped (each move is 2 cells).
        waiting: ``(k, 3)`` int64 ``(z, y, x)`` of the grains that would have slid but waited
            (:func:`grainfall.backends.sliding.fast_slide`): a sparse backend keeps their
            bricks awake, for the next pass to look at them again.
        settled: no body of any fluid had a source above an exit and no grain slid, so the
            passes moved nothing and move nothing, whatever their keys, until some cell
            changes.
    """

    moved: np.ndarray
    waiting: np.ndarray
    settled: bool


def run(
    view: np.ndarray,
    rules: Rules,
    t: int,
    seed: int,
    awake: np.ndarray | None = None,
    present: Collection[int] | None = None,
    aux: np.ndarray | None = None,
    calm: dict[int, np.ndarray] | None = None,
) -> PassResult:
    """The passes after step ``t`` on ``view`` (uint8, (nz, ny, nx)), in place: the levelling
    pass of each fluid (:mod:`grainfall.backends.levelling`), then the sliding pass
    (:mod:`grainfall.backends.sliding`).

    ``view`` may be a strided view (such as a padded grid's interior). ``awake``: a sparse
    backend's map of the bricks changed lately (``uint8``, :func:`~grainfall.backends.bricks.
    brick_counts` of the grid; every brick changed since the last passes), which spares the
    sliding pass the grains far from them; None looks at every grain. ``present``: the ids of
    the materials the grid holds, where the caller knows them (a pass over a material that is
    absent is skipped). ``calm``, with ``awake``: a sparse backend's record, which this keeps,
    of the fluids whose last pass found no source above an exit, each with the bricks within
    one brick of those that held it then (``bool``); such a fluid's pass is skipped while no
    brick of them has changed (its bodies, their sources and exits are as they were), unless
    a reaction or a phase change may make it (:attr:`~grainfall.rules.Rules.products`: it may
    appear anywhere). The caller forgets a fluid it writes anew. The result is the same.
    ``aux``: the cells' aux bytes (``uint8``, ``view``'s shape, or a view of them), which the
    moves carry with their cells (momentum).
    """
    if present is not None:
        rules = dataclasses.replace(
            rules,
            levelling=tuple(f for f in rules.levelling if f.material in present),
            sliding=tuple(s for s in rules.sliding if s.material in present),
        )
    key = level_key(t, seed)
    nz, ny, nx = view.shape
    settled = True
    moved = []
    if awake is not None:
        awake = awake.copy()  # and each pass's moves, for those after it
    keep_calm = calm is not None and awake is not None
    for fluid in rules.levelling:
        near = calm.get(fluid.material) if keep_calm else None
        if near is not None and not awake[near].any():
            continue
        holds = np.zeros(awake.shape if keep_calm else (0, 0, 0), np.uint8)
        target = view[::-1] if fluid.rises else view
        live, flat = levelling.level_fluid(target, np.int64(fluid.material), fluid.displaces,
                                           np.int64(key), holds, fluid.rises)  # fmt: skip
        settled &= not live
        if keep_calm:
            calm.pop(fluid.material, None)
            if not live and fluid.material not in rules.products:
                calm[fluid.material] = _within_a_brick(holds)
        if aux is not None:  # the pairs of cells swapped, in order
            sliding.swap_pairs(aux[::-1] if fluid.rises else aux, flat[0::2], flat[1::2])
        z, y, x = np.unravel_index(flat, (nz, ny, nx))
        cells = np.stack([nz - 1 - z if fluid.rises else z, y, x], axis=1)
        moved.append(cells)
        if awake is not None:  # the grains and fluids beside the moves look again
            awake[bricks_of(cells)] = 1
    # grains with an angle of repose
    slid, waiting = sliding.fast_slide(view, rules, t, seed, awake, aux)
    settled &= not slid.size
    cells = np.concatenate([*moved, slid])
    return PassResult(cells.astype(np.int64, copy=False), waiting, settled)


def _within_a_brick(holds: np.ndarray) -> np.ndarray:
    """The bricks within one brick (of 26 around) of those set in ``holds``, ``bool``."""
    return ndimage.binary_dilation(holds, np.ones((3, 3, 3), dtype=bool))
