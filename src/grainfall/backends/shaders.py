"""The WGSL sources of the wgpu backend and the page, assembled in one place.

A shader is the constants, uniform structs and binding numbers it shares with Python
(generated here from the modules that define them, never typed into WGSL), then
``common.wgsl`` (what both shaders use), then its own file: ``step.wgsl`` (block steps and
sparse stepping) or ``passes.wgsl`` (the levelling and sliding passes). The page fetches the
same assembled sources from its bundle (:func:`grainfall.viewer.bundle.page_files`).
"""

from __future__ import annotations

import functools
import importlib.resources

import numpy as np

from .. import core
from ..rules import Rules
from . import bricks, passes

SHADERS = ("step.wgsl", "passes.wgsl")

#: The fields of ``step.wgsl``'s ``Params`` uniform (16 u32), one record per dispatch of a
#: block step: ``key`` (``step_key(t, seed)``), the step's offset ``ox, oy, oz``, ``parity``
#: (which words: ``w = stride * i + parity``), ``jz_first`` and ``nbz`` (the first block layer
#: of the slab and how many), ``nby``, ``x_last`` (the largest first-cell x of a block, padded
#: coordinates), ``words_per_row``, ``rows_per_layer``, ``layer_first`` (padded z of the
#: slab's first stored layer), ``words_per_pass``, ``stride``, ``sparse`` (1: skip invocations
#: in sleeping bricks, offset by the box of ``control``) and ``jz_origin`` (block layers below
#: the grid's first, for a part of a larger grid).
STEP_PARAMS = (
    "key", "ox", "oy", "oz", "parity", "jz_first", "nbz", "nby", "x_last", "words_per_row",
    "rows_per_layer", "layer_first", "words_per_pass", "stride", "sparse", "jz_origin",
)  # fmt: skip


#: The bindings of each shader's group 0, by number (the shader reads ``@binding(BINDING_NAME)``,
#: generated; the wgpu backend and the page bind by these names).
BINDINGS = {
    "step.wgsl": ("P", "cells", "table", "consts", "bricks", "control", "quiet", "control_out",
                  "G"),
    "passes.wgsl": ("P", "cells", "labels", "lists", "scratch", "bricks", "tables", "args", "G"),
}  # fmt: skip


def binding(shader: str, name: str) -> int:
    """The number of binding ``name`` of ``shader``."""
    return BINDINGS[shader].index(name)


def structs() -> dict[str, tuple[str, ...]]:
    """Every uniform struct a shader reads, by name: its ``u32`` fields in order (the packers
    fill them by these names: the wgpu backend, the cuda backend's passes, the page)."""
    return {"Grid": passes.GRID, "Params": STEP_PARAMS, "PassParams": passes.PARAMS}


def constants() -> dict[str, int | tuple[int, ...]]:
    """Every constant a shader reads, by name: u32 values, and i32 arrays (tuples)."""
    return {
        "SLIDE_DY": tuple(dy for dy, _ in core.SLIDE_DIRECTIONS),
        "SLIDE_DX": tuple(dx for _, dx in core.SLIDE_DIRECTIONS),
        "IDENTITY": core.IDENTITY,
        "SOLID_ID": core.SOLID_ID,
        "FALL_AGE_MAX": core.FALL_AGE_MAX,
        "FALL_AGES": core.FALL_AGES,
        "FALL_GAIN": tuple(int(g) for g in core.FALL_GAIN),
        "CONSTS_MOMENTUM": CONSTS_MOMENTUM,
        "CONSTS_REACTIONS": CONSTS_REACTIONS,
        "CONSTS_HEAT": CONSTS_HEAT,
        "HEAT_CONDUCTANCE": HEAT_CONDUCTANCE,
        "HEAT_TEMPERATURE": HEAT_TEMPERATURE,
        "HEAT_PHASE": HEAT_PHASE,
        "HEAT_REACTED": HEAT_REACTED,
        "HEAT_SALT": core.HEAT_SALT,
        "HEAT_DEAD": core.HEAT_DEAD,
        "TAG_MASK": core.TAG_MASK,
        "REACTION_SALT": core.REACTION_SALT,
        "REACTION_PAIRS": len(core.REACTION_EDGES),
        "REACTION_P": tuple(p for p, _ in core.REACTION_EDGES),
        "REACTION_Q": tuple(q for _, q in core.REACTION_EDGES),
        "JET_HEAD": core.JET_HEAD,
        "SLIDE_REACH": core.SLIDE_REACH,
        "PERMUTE_ODD_0": core.PERMUTE_MULTIPLIERS[0],
        "PERMUTE_ODD_1": core.PERMUTE_MULTIPLIERS[1],
        "BRICK_SHIFT": bricks.BRICK_SHIFT,
        "CALM_STEPS": bricks.CALM_STEPS,
        "CALM_SHIFT": bricks.CALM_SHIFT,
        "CALM_BITS": bricks.CALM_BITS,
        "CHANGED_SHIFT": bricks.CHANGED_SHIFT,
        "HOLDS_SHIFT": bricks.HOLDS_SHIFT,
        "AWAKE": bricks.AWAKE,
        "MARKED": bricks.MARKED,
        "LISTED": bricks.LISTED,
        **passes.constants(),
    }


#: Where :func:`step_consts` puts momentum's tables, the reactions' and heat's (in that order).
CONSTS_MOMENTUM = 128
CONSTS_REACTIONS = CONSTS_MOMENTUM + 9
CONSTS_HEAT = CONSTS_REACTIONS + 64
#: Within heat's part: the conductances, then the temperatures and the phases (two 16-bit
#: entries a word, the even energy low), then what reactions give their products.
HEAT_CONDUCTANCE = 1
HEAT_TEMPERATURE = HEAT_CONDUCTANCE + 64
HEAT_PHASE = HEAT_TEMPERATURE + 8 * 128
HEAT_REACTED = HEAT_PHASE + 8 * 128


def step_consts(rules: Rules) -> np.ndarray:
    """``step.wgsl``'s ``consts`` binding for ``rules``: uint32, ``(2378,)``. ``[0, 64)``:
    ``SYMMETRIES[s][c]`` at ``8 s + c``; ``[64, 128)``: the base-radix weight of physical cell
    ``p`` under symmetry ``s`` at ``64 + 8 s + p``; at ``CONSTS_MOMENTUM``: bit ``m`` set for
    each of ``Momentum.movers`` and bit ``8 + m`` for each of ``Momentum.rubs``, then per
    material ``m`` the bits ``n`` of ``Momentum.sinks_into[m, n]`` (zeros without momentum);
    at ``CONSTS_REACTIONS``, ``Rules.reactions[a, b]`` at ``8 a + b`` (zeros without
    reactions); at ``CONSTS_HEAT``, bit ``m`` set for each of ``Heat.conducts`` and bit ``8 +
    m`` for each of ``Heat.changes``, then from ``HEAT_CONDUCTANCE`` on
    ``Heat.conductance[a, b]`` at ``8 a + b``, ``Heat.temperature`` and ``Heat.phase`` (``[m,
    e]`` in the half-word ``e % 2`` of word ``128 m + e // 2``), then ``Heat.reacted[a, b]`` at
    ``8 a + b`` (side 0 the low half-word, side 1 the high, as 16-bit two's complement; zeros
    without heat)."""
    bits = np.uint32(1) << np.arange(8, dtype=np.uint32)
    movers, sinks = np.zeros(1, np.uint32), np.zeros(8, np.uint32)
    if rules.momentum is not None:
        movers[0] = (rules.momentum.movers * bits).sum() | (rules.momentum.rubs * bits).sum() << 8
        sinks[:] = (rules.momentum.sinks_into * bits).sum(axis=1)
    reactions = np.zeros(64, np.uint32) if rules.reactions is None else rules.reactions.ravel()
    heat = np.zeros(HEAT_REACTED + 64, np.uint32)
    if rules.heat is not None:
        h = rules.heat
        heat[0] = (h.conducts * bits).sum() | (h.changes * bits).sum() << 8
        heat[HEAT_CONDUCTANCE:HEAT_TEMPERATURE] = h.conductance.ravel()
        for at, half_words in ((HEAT_TEMPERATURE, h.temperature), (HEAT_PHASE, h.phase)):
            pairs = half_words.astype(np.uint32).reshape(8, 128, 2)
            heat[at : at + 8 * 128] = (pairs[..., 0] | pairs[..., 1] << 16).ravel()
        halves = (h.reacted.reshape(64, 2) & 0xFFFF).astype(np.uint32)
        heat[HEAT_REACTED:] = halves[:, 0] | halves[:, 1] << 16
    parts = [core.SYMMETRIES.ravel(), rules.weights.ravel(), movers, sinks, reactions, heat]
    return np.concatenate([p.astype(np.uint32) for p in parts])


@functools.cache
def source(name: str) -> str:
    """The assembled WGSL of shader ``name`` (one of :data:`SHADERS`)."""
    if name not in SHADERS:
        raise ValueError(f"no shader {name!r}; the shaders are {', '.join(SHADERS)}")
    files = importlib.resources.files(__package__)
    header = "".join(_declaration(k, v) for k, v in constants().items())
    header += "".join(_struct(k, fields) for k, fields in structs().items())
    header += "".join(
        f"const BINDING_{n.upper()}: u32 = {i}u;\n" for i, n in enumerate(BINDINGS[name])
    )
    banner = (
        "// Generated by grainfall.backends.shaders: constants, uniform structs, common.wgsl,"
        " then the file.\n"
    )
    return (
        banner
        + header
        + files.joinpath("common.wgsl").read_text()
        + files.joinpath(name).read_text()
    )


def _declaration(name: str, value: int | tuple[int, ...]) -> str:
    if isinstance(value, tuple):  # private, so that a shader may index it at run time
        items = ", ".join(str(v) for v in value)
        return (
            f"var<private> {name}: array<i32, {len(value)}> = array<i32, {len(value)}>({items});\n"
        )
    return f"const {name}: u32 = {value}u;\n"


def _struct(name: str, fields: tuple[str, ...]) -> str:
    body = "".join(f"    {field}: u32,\n" for field in fields)
    return f"struct {name} {{\n{body}}}\n"
