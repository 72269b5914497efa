"""The levelling and sliding passes where the grid lives: the pass program of ``passes.wgsl``.

A GPU backend (wgpu, cuda) and the page run the passes as a fixed sequence of data-parallel
kernels over buffers on the device (``passes.wgsl`` says what each kernel does; the cuda
backend has a twin of each). This module is what those executors share:

* :func:`program`: the kernels of one pass, in order, each with its parameters and the size
  of its dispatch (direct, or read from the ``args`` buffer that earlier kernels wrote, so
  that no count comes back to the host);
* :class:`Layout`: the sizes of the pass's buffers for a grid;
* :func:`tables`: the per-material records the kernels read (what a fluid displaces, the
  jet's acceptance, a granular material's limits and its slopes ranked as integers, so that
  every language compares them alike);
* the constants of the buffers' layouts, which :mod:`grainfall.backends.shaders` writes into
  the WGSL.

The results equal :func:`grainfall.backends.reference.passes` bit for bit. A pass per
material: on a fluid, it first finds the work set (bricks within one of a brick that may
hold the fluid) and does nothing more when the fluid found no move at its last pass and no
brick of the set changed since; the sliding pass looks only at grains near bricks awake or
changed lately, as the cpu backend's does.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core import JET_ACCEPT, SLIDE_DIRECTIONS, SLIDE_REACH, level_key, slide_key
from ..rules import Levelling, Rules, Sliding
from .bricks import BRICK, brick_counts
from .sliding import _STEPS, _by_steepness, reach

#: Control words at the start of ``scratch``: the list of bricks' length, whether the
#: fluid's pass is needed, sources and exits, whether a pair moved or could (live), whether
#: any cell moved in this pass, the pass's keys (the host writes them: the only words a pass
#: sends), and per material id whether its last pass was live.
CTRL_LIST, CTRL_NEEDED, CTRL_SOURCES, CTRL_EXITS, CTRL_LIVE, CTRL_MOVED = range(6)
CTRL_LEVEL_KEY, CTRL_SLIDE_KEY = 6, 7
CTRL_LIVE_OF = 8
#: Words of control at the start of ``scratch``; per row counts of sources, then of exits,
#: follow.
ROWS_AT = 16
#: Indirect dispatches' workgroup counts in ``args``, 3 words each: over the listed bricks,
#: the radix tiles, the candidates and the sources (the grains with a move, while sliding).
ARGS_BRICKS, ARGS_TILES, ARGS_ENTRIES, ARGS_SOURCES = 0, 3, 6, 9
ARGS_WORDS = 12
#: Entries of the radix sort's tiles (one workgroup each).
RADIX_TILE = 1024
#: A root's label word while a fluid levels: ROOT, REST (the body rests), then its highest
#: source + 1 and its lowest exit in two 15-bit fields.
ROOT = 1 << 31
REST = 1 << 30
#: A list entry: the cell's frame index, EXIT for an exit, MOVE once its pair moves.
EXIT = 1 << 31
MOVE = 1 << 30
#: A grain's move code (in ``labels`` while it slides) gets WIN when the grain moves.
WIN = 1 << 31
#: Largest grid the passes can index (a frame index below MOVE) and the most layers (15 bits).
MAX_CELLS = MOVE
MAX_LAYERS = 0x7FFE

#: The fields of ``passes.wgsl``'s ``PassParams`` uniform (16 u32, declared by
#: :mod:`grainfall.backends.shaders`): the material of the pass and whether it rises (a gas's
#: frame is the grid upside down), where its record starts in ``tables``, a radix pass's first
#: key bit, input and output in ``lists``, the key bits of a height and of a body, how many
#: bricks under a changed brick the sliding grains read, ``every_brick`` (no record of what
#: changed: every brick counts as changed) and ``always`` (list_args dispatches the list even
#: when nothing is needed).
PARAMS = (
    "material", "rises", "table", "shift", "src", "dst", "bits_z", "bits_body", "below",
    "every_brick", "always", "pad0", "pad1", "pad2", "pad3", "pad4",
)  # fmt: skip
#: The fields of ``common.wgsl``'s ``Grid`` uniform (16 u32): bricks along z, y, x; cells
#: along z, y, x (unpadded); the padded layout's words per row and rows per layer; the radix
#: of the transition table's index; where the radix sort's histograms and the list of bricks
#: start in ``scratch``, and the most radix tiles a sort may need (the passes').
GRID = (
    "nbrz", "nbry", "nbrx", "nz", "ny", "nx", "words_per_row", "rows_per_layer", "radix",
    "hist_at", "list_at", "tiles", "aux_at", "pad1", "pad2", "pad3",
)  # fmt: skip
WORKGROUP = 64


def constants() -> dict[str, int]:
    """The constants of this module that ``passes.wgsl`` reads, by name."""
    names = (
        "CTRL_LIST", "CTRL_NEEDED", "CTRL_SOURCES", "CTRL_EXITS", "CTRL_LIVE", "CTRL_MOVED",
        "CTRL_LEVEL_KEY", "CTRL_SLIDE_KEY", "CTRL_LIVE_OF", "ROWS_AT", "ARGS_BRICKS",
        "ARGS_TILES", "ARGS_ENTRIES", "ARGS_SOURCES", "RADIX_TILE", "ROOT", "REST", "EXIT",
        "MOVE", "WIN",
    )  # fmt: skip
    return {name: globals()[name] for name in names}


@dataclass(frozen=True)
class Layout:
    """The sizes of the pass buffers for a grid of ``shape``, in u32 words."""

    shape: tuple[int, int, int]

    @property
    def cells(self) -> int:
        return int(np.prod(self.shape))

    @property
    def rows(self) -> int:
        return self.shape[0] * self.shape[1]

    @property
    def bricks(self) -> int:
        return int(np.prod(brick_counts(self.shape)))

    @property
    def brick_rows(self) -> int:
        nbrz, nbry, _ = brick_counts(self.shape)
        return nbrz * nbry

    @property
    def brick_words(self) -> int:
        """The bricks buffer of ``step.wgsl``: a state per brick, 7 counters, then the list of
        the next step (2 words per row of bricks)."""
        return self.bricks + 7 + 2 * self.brick_rows

    @property
    def tiles(self) -> int:
        """The most radix tiles a sort may need (one candidate per cell at most)."""
        return -(-self.cells // RADIX_TILE)

    @property
    def hist_at(self) -> int:
        return ROWS_AT + 2 * self.rows

    @property
    def list_at(self) -> int:
        return self.hist_at + 256 * self.tiles

    @property
    def scratch(self) -> int:
        return self.list_at + self.bricks

    @property
    def labels(self) -> int:
        return self.cells

    @property
    def lists(self) -> int:
        """Two lists of up to one entry per cell: the candidates and the sort's other half."""
        return 2 * self.cells

    def grid_words(
        self, words_per_row: int, rows_per_layer: int, radix: int, aux_at: int = 0
    ) -> np.ndarray:
        """The ``Grid`` uniform of ``common.wgsl``: uint32, ``(16,)``; ``aux_at``: the word of
        the cells' buffer where their aux bytes begin (0: none)."""
        nz, ny, nx = self.shape
        nbrz, nbry, nbrx = brick_counts(self.shape)
        values = {
            "nbrz": nbrz, "nbry": nbry, "nbrx": nbrx, "nz": nz, "ny": ny, "nx": nx,
            "words_per_row": words_per_row, "rows_per_layer": rows_per_layer, "radix": radix,
            "hist_at": self.hist_at, "list_at": self.list_at, "tiles": self.tiles,
            "aux_at": aux_at,
        }  # fmt: skip
        return np.array([values.get(name, 0) for name in GRID], dtype=np.uint32)

    def fits(self, binding_bytes: int) -> str | None:
        """Why the passes cannot run on a device whose storage bindings hold ``binding_bytes``
        each, or None where they can."""
        if self.cells >= MAX_CELLS or self.shape[0] > MAX_LAYERS:
            return f"a grid of {self.cells} cells is beyond what the device passes index"
        largest = 4 * max(self.lists, self.scratch)
        if largest > binding_bytes:
            return f"the passes need {largest} bytes in one storage binding, over {binding_bytes}"
        return None


def tables(rules: Rules) -> tuple[np.ndarray, dict[int, int]]:
    """Every record the kernels read, one after the other (uint32), and where each
    material's record starts, by id."""
    records = [(_levelling_record(f), f.material) for f in rules.levelling]
    records += [(_sliding_record(s), s.material) for s in rules.sliding]
    parts, starts, at = [], {}, 0
    for record, material in records:
        starts[material] = at
        parts.append(record)
        at += record.size
    words = np.concatenate(parts) if parts else np.zeros(1, np.uint32)
    return words.astype(np.uint32), starts


def _levelling_record(fluid: Levelling) -> np.ndarray:
    """displaces[8], JET_ACCEPT."""
    return np.concatenate([fluid.displaces.astype(np.uint32), JET_ACCEPT.astype(np.uint32)])


def _sliding_record(sliding: Sliding) -> np.ndarray:
    """enters[8], limits[8][8], the distances in steepest order[8][8], the rank of each
    slope among all of them[8][8], dy[8], dx[8]."""
    k = np.arange(1, SLIDE_REACH + 1)
    ratios = (sliding.limits + 1) / (k[None, :] * _STEPS[:, None])  # as the cpu pass has them
    ranks = np.searchsorted(np.unique(ratios), ratios)
    directions = np.array(SLIDE_DIRECTIONS, dtype=np.int64)
    parts = [sliding.enters, sliding.limits, _by_steepness(sliding), ranks,
             directions[:, 0], directions[:, 1]]  # fmt: skip
    return np.concatenate([np.asarray(p).ravel().astype(np.int64) for p in parts]).astype(np.uint32)


@dataclass(frozen=True)
class Dispatch:
    """One kernel of a pass: its entry point in ``passes.wgsl`` (and the cuda twin's name),
    its PassParams, and its size: a direct dispatch of ``size`` workgroups, or an indirect one
    from word ``indirect`` of ``args``. ``writes_args``: it writes ``args`` (so it is bound
    where no indirect dispatch reads them). The parameters of a program's dispatches never
    change: they go to the device once, and a pass sends only its keys (:func:`keys`)."""

    entry: str
    params: tuple[tuple[str, int], ...]
    size: tuple[int, int, int] | None = None
    indirect: int | None = None
    writes_args: bool = False

    def fields(self) -> np.ndarray:
        """Its PassParams: uint32, ``(16,)``."""
        values = dict(self.params)
        return np.array([values.get(name, 0) for name in PARAMS], dtype=np.uint32)

    def as_json(self) -> dict:
        """The dispatch as the page reads it."""
        return {
            "entry": self.entry,
            "params": self.fields().tolist(),
            "size": list(self.size) if self.size else None,
            "indirect": self.indirect,
            "writes_args": self.writes_args,
        }


def keys(t: int, seed: int) -> np.ndarray:
    """The words a pass after step ``t`` writes at ``CTRL_LEVEL_KEY``: its levelling key, then
    its sliding key (uint32, ``(2,)``)."""
    return np.array([level_key(t, seed), slide_key(t, seed)], dtype=np.uint32)


@dataclass(frozen=True)
class Stage:
    """The kernels of one material's pass; skipped while the grid lacks the material."""

    material: int
    dispatches: tuple[Dispatch, ...]


#: The kernel every pass starts with, whatever the grid holds.
START = Dispatch("pass_start", (), size=(1, 1, 1))


def program(rules: Rules, shape: tuple[int, int, int], every_brick: bool) -> tuple[Stage, ...]:
    """The kernels of one pass over a grid of ``shape`` after :data:`START`: each fluid's
    levelling, by id, then each granular material's sliding
    (:mod:`grainfall.backends.reference`'s order).

    ``every_brick``: the backend keeps no record of what changed (dense stepping), so every
    brick is in every work set and every fluid's pass is needed.
    """
    layout = Layout(tuple(int(n) for n in shape))
    _, starts = tables(rules)
    per_brick = (-(-layout.bricks // WORKGROUP), 1, 1)
    per_row = (-(-layout.rows // WORKGROUP), 1, 1)
    one = (1, 1, 1)
    bits_z = max(1, (shape[0] - 1).bit_length())
    bits_body = max(1, (layout.cells - 1).bit_length())
    sort_passes = math.ceil((bits_z + bits_body + 1) / 8)
    stages = []
    for fluid in rules.levelling:
        base = (("material", fluid.material), ("rises", int(fluid.rises)),
                ("table", starts[fluid.material]), ("every_brick", int(every_brick)))  # fmt: skip
        bricks = {"indirect": ARGS_BRICKS}
        work = [
            Dispatch("begin", base, size=one),
            Dispatch("list", base, size=per_brick),
            Dispatch("list_args", base, size=one, writes_args=True),
            *(Dispatch(name, base, **bricks)
              for name in ("lv_init", "lv_union", "lv_compress", "lv_rest", "lv_top", "lv_exits")),
            Dispatch("lv_count", base, size=per_row),
            Dispatch("lv_scan", base, size=one, writes_args=True),
            Dispatch("lv_fill", base, size=per_row),
        ]  # fmt: skip
        src, dst = 0, layout.cells
        sort = (*base, ("bits_z", bits_z), ("bits_body", bits_body))
        for p in range(sort_passes):
            step = (*sort, ("shift", 8 * p), ("src", src), ("dst", dst))
            work += [
                Dispatch("rx_hist", step, indirect=ARGS_TILES),
                Dispatch("rx_scan", step, size=one),
                Dispatch("rx_scatter", step, indirect=ARGS_TILES),
            ]
            src, dst = dst, src
        pair = (*sort, ("src", src), ("dst", dst))
        work += [
            Dispatch("lv_place", pair, indirect=ARGS_ENTRIES),
            Dispatch("lv_decide", pair, indirect=ARGS_SOURCES),
            Dispatch("lv_swap", pair, indirect=ARGS_SOURCES),
            Dispatch("lv_end", base, size=one),
        ]
        stages.append(Stage(fluid.material, tuple(work)))
    for sliding in rules.sliding:
        below = -(-reach(sliding)[0] // BRICK)
        base = (("material", sliding.material), ("table", starts[sliding.material]),
                ("below", below), ("every_brick", int(every_brick)), ("always", 1))  # fmt: skip
        work = [
            Dispatch("begin", base, size=one),
            Dispatch("list", base, size=per_brick),
            Dispatch("list_args", base, size=one, writes_args=True),
            Dispatch("sl_moves", base, indirect=ARGS_BRICKS),
            Dispatch("sl_args", base, size=one, writes_args=True),
            Dispatch("sl_resolve", base, indirect=ARGS_SOURCES),
            Dispatch("sl_swap", base, indirect=ARGS_SOURCES),
        ]
        stages.append(Stage(sliding.material, tuple(work)))
    return tuple(stages)
