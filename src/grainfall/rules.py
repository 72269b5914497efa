"""The rule compiler: a material table in, the block transition table (LUT) out.

The table has one ``uint32`` entry for every state of a 2x2x2 block. A state's index is its
8 material ids read as base-``k`` digits, ``sum(material(c) * k**c)``, where ``k`` is the
table's *radix* (the number of materials, or 8 for the full table). With ``k = 8`` this is the
paper's 24-bit index ``sum(material(c) << 3*c)``; fewer materials give a compact table that
stays in cache (5 materials: 390,625 entries, 1.5 MiB).

An entry packs:

* bits 0-23: the gather permutation ``out[c] = in[src(c)]``, ``sum(src(c) << 3*c)``;
* bits 24-31: a rejection threshold ``q``: a block applies the permutation only when its
  random byte (bits 8-15 of its hash) is ``>= q``, and otherwise stays as it is.

The rules, applied to a block in the orientation chosen by its random symmetry:

1. **Gravity** (certain): in each of the 4 columns, a mobile upper cell over a lighter fluid
   cell swaps with it. Sand and water fall through void, sand sinks through water, water sinks
   under oil, and the void sinks under gas, which is how gas rises.
2. **Flow**, only in blocks where gravity moved nothing, with the probability of the least
   mobile material that moves:

   * *toppling*: a granular or liquid upper cell moves diagonally down into a lighter fluid
     cell when the cell above that target is a lighter fluid too (so nothing leaks through
     the corner of two solids); side neighbours first, then the body diagonal, which also
     needs both cells beside the path open. The stable heaps are the lattice's 45 degree
     slopes: 45 degrees along the axes, 35.3 degrees along the diagonals.
   * gas does the mirror image: it topples diagonally up.

   A fluid cell resting on a level surface has no move here: liquids level, and gases spread
   under ceilings, by the levelling pass, so a fluid at rest is a quiet state that sleeps
   (a rule moving such a cell sideways at random kept every partial surface layer awake).

Beyond the table, :attr:`Rules.levelling` lists the liquids and gases in the order the
levelling pass treats them (see :mod:`grainfall.backends.reference`), each with the fluids it
displaces, and :attr:`Rules.sliding` the granular materials with an angle of repose
(``Material.repose``): those never topple in the table (they fall and sink only), and the
sliding pass (:mod:`grainfall.backends.sliding`) moves them instead; :attr:`Rules.reactions`
holds the table's reactions by pair of materials, which the block steps apply after the move
(:data:`grainfall.core.REACTION_EDGES`).

Solid cells are fixed points of every entry; the compiler checks it. Compiling runs in
parallel (numba) and the result is cached on disk, keyed by the physical fields of the table
and :data:`COMPILER_VERSION`, so a table is compiled once and then loaded.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import os
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import numba
import numpy as np

from .core import (
    DEGREES_PER_UNIT,
    HEAT_SCALE,
    IDENTITY,
    INVERSE_SYMMETRIES,
    MAX_MATERIALS,
    PERM_MASK,
    REACTION_EDGES,
    REACTS,
    SLIDE_DIRECTIONS,
    SLIDE_REACH,
    SLIDE_SLACK,
    TEMPERATURE_ZERO,
    THRESHOLD_SHIFT,
    heat_units,
    material_counts,
)
from .files import write_atomic
from .materials import Kind, MaterialTable

#: Bump whenever the rules below change what any entry holds: it invalidates cached tables.
COMPILER_VERSION = 2
# The cache key also covers this file's text, so an edited rule can never load a stale table.
_SOURCE_DIGEST = hashlib.sha256(Path(__file__).read_bytes()).hexdigest()[:16]

_KIND_CODE = {Kind.VOID: 0, Kind.SOLID: 1, Kind.GRANULAR: 2, Kind.LIQUID: 3, Kind.GAS: 4}
_VOID, _SOLID, _GRANULAR, _LIQUID, _GAS = 0, 1, 2, 3, 4
_EDGES = np.array(REACTION_EDGES, dtype=np.int64)
_STACKING = 5  # a granular material with an angle of repose: it falls and sinks, never topples


@dataclass(frozen=True, eq=False)
class Levelling:
    """How the levelling pass treats one fluid material.

    Attributes:
        material: its id.
        rises: a gas: it levels under ceilings, so the pass sees the grid upside down.
        displaces: ``bool`` array of shape ``(8,)``: ``displaces[i]`` when material ``i`` is a
            fluid that this one swaps places with (lighter for a liquid, heavier for a gas).
    """

    material: int
    rises: bool
    displaces: np.ndarray


@dataclass(frozen=True, eq=False)
class Sliding:
    """How the sliding pass treats one granular material with an angle of repose.

    Attributes:
        material: its id.
        enters: ``bool`` array of shape ``(8,)``: ``enters[i]`` when a grain of it may move into
            a cell of material ``i`` (void, and liquids and gases lighter than it).
        limits: ``int64`` array of shape ``(8, SLIDE_REACH)``: a grain is unstable toward
            direction ``d`` (:data:`grainfall.core.SLIDE_DIRECTIONS`) when the ``k``-th column
            along it is open more than ``limits[d, k - 1]`` cells down from the grain's height
            (:mod:`grainfall.backends.sliding`).
    """

    material: int
    enters: np.ndarray
    limits: np.ndarray


@dataclass(frozen=True, eq=False)
class Momentum:
    """How the block steps treat falling cells of a table with momentum (``MaterialTable.
    momentum``; :mod:`grainfall.backends.reference` specifies it).

    Attributes:
        movers: ``bool`` array of shape ``(8,)``: the materials that keep a fall (granular and
            liquid).
        sinks_into: ``bool`` array of shape ``(8, 8)``: ``sinks_into[m, n]`` when a cell of
            mover ``m`` over a cell of ``n`` falls into it (``n`` void, or a liquid or gas
            lighter than ``m``).
        rubs: ``bool`` array of shape ``(8,)``: the movers that friction holds back beside a
            cell at rest (granular: grains rub, liquids do not).
    """

    movers: np.ndarray
    sinks_into: np.ndarray
    rubs: np.ndarray


@dataclass(frozen=True, eq=False)
class Heat:
    """How the block steps move heat in a table with heat (``MaterialTable.has_heat``;
    :data:`grainfall.core.HEAT_SALT` specifies it). A cell of a material that holds heat keeps
    its energy ``e`` in its aux byte; every other cell's byte is 0.

    Attributes:
        conducts: ``bool``, ``(8,)``: the materials that hold heat.
        conductance: ``uint32``, ``(8, 8)``: ``K`` of a pair, ``65536 * r * ca * cb / (ca +
            cb) / HEAT_SCALE`` rounded, ``r`` the harmonic mean of their conductivities and
            ``c`` their heat capacities: the share of the way to an even temperature that one
            exchange goes is ``r``.
        temperature: ``uint16``, ``(8, 256)``: the temperature of a cell of ``m`` holding
            ``e``, in ``HEAT_SCALE`` ths of a unit: ``HEAT_SCALE * e / heat_capacity``, or a
            phase change's temperature over the ``latent`` units of energy beside it (below it
            for the high material, above it for the low).
        phase: ``uint16``, ``(8, 256)``: what a cell of ``m`` holding ``e`` becomes after its
            exchanges, ``material | energy << 8``: itself, or past a phase change the other
            material with the same energy counted from that one's :attr:`base` (and on past its
            next change, where that lands beyond it: an entry is always one a cell keeps); a
            material of fixed temperature goes back to it.
        fresh: ``uint8``, ``(8,)``: the energy of a cell written anew (its material's
            temperature); 0 for materials without heat.
        base: ``int64``, ``(8,)``: the energy a material holds beside its cells' bytes (latent
            heats along its phase changes): ``sum(e + base[m])`` over the cells that hold heat
            is conserved, but for what materials of fixed temperature give or take.
        reacted: ``int64``, ``(8, 8, 2)``: for the reaction of a cell of ``a`` with a later one
            of ``b`` in a block (``Rules.reactions[a, b]``), what each cell's energy gains as it
            becomes its product (``[a, b, 0]`` where ``a`` was, ``[a, b, 1]`` where ``b`` was):
            ``base[a] - base[c] + heat`` where ``a`` holds heat (the energy kept), ``fresh[c] +
            heat`` where it does not (its byte is 0), ``-256`` where the product ``c`` holds
            none; the sum is clamped to ``0..255``, then taken through :attr:`phase`. Zeros
            where nothing reacts.
    """

    conducts: np.ndarray
    conductance: np.ndarray
    temperature: np.ndarray
    phase: np.ndarray
    fresh: np.ndarray
    base: np.ndarray
    reacted: np.ndarray

    @property
    def changes(self) -> np.ndarray:
        """``bool``, ``(8,)``: the materials whose cells :attr:`phase` may change (a phase
        change or a fixed temperature); the others' entries are the cells as they are."""
        kept = np.arange(8, dtype=np.uint16)[:, None] | np.arange(256, dtype=np.uint16) << 8
        return (self.phase != kept).any(axis=1)

    def energy(self, cells: np.ndarray, aux: np.ndarray) -> int:
        """The energy of a grid (``uint8`` cells and aux bytes of one shape): ``sum(e +
        base[m])`` over its cells that hold heat."""
        m = cells & 7
        held = self.conducts[m]
        return int(aux[held].astype(np.int64).sum() + self.base[m[held]].sum())

    def degrees(self, cells: np.ndarray, aux: np.ndarray) -> np.ndarray:
        """The temperature of each cell in degrees Celsius (``float64``, the grid's shape;
        NaN where the material holds no heat)."""
        m = cells & 7
        units = self.temperature[m, aux].astype(np.float64) / HEAT_SCALE
        out = TEMPERATURE_ZERO + DEGREES_PER_UNIT * units
        return np.where(self.conducts[m], out, np.nan)


@dataclass(frozen=True, eq=False)
class Rules:
    """A compiled transition table.

    Attributes:
        materials: the table it was compiled from.
        radix: ``k``; a state's index is ``sum(material(c) * k**c)``.
        table: ``uint32`` array of ``k**8`` entries (see the module docstring).
        key: hex digest identifying the table: the physics of ``materials`` it depends on
            and the compiler version (:func:`rules_key`).
        levelling: the fluids of the levelling pass, in the order it treats them (by id).
        sliding: the granular materials with an angle of repose, which the sliding pass
            moves after the levelling pass (by id).
        momentum: how falling cells accelerate, or None (a table without momentum).
        reactions: ``uint32`` array of shape ``(8, 8)``: ``reactions[a, b]``, for a cell of
            ``a`` and a later one of ``b`` in a block (:data:`~grainfall.core.REACTION_EDGES`),
            ``c | d << 3 | threshold << 8 | REACTS`` where they react to ``c`` and ``d``, 0
            where they do not; None for a table without reactions.
        heat: how heat moves and materials change phase, or None (a table without heat).
    """

    materials: MaterialTable
    radix: int
    table: np.ndarray
    key: str
    levelling: tuple[Levelling, ...] = ()
    sliding: tuple[Sliding, ...] = ()
    momentum: Momentum | None = None
    reactions: np.ndarray | None = None
    heat: Heat | None = None

    @property
    def has_aux(self) -> bool:
        """Whether each cell carries an aux byte: a fall (momentum) or an energy (heat)."""
        return self.momentum is not None or self.heat is not None

    @property
    def fresh_aux(self) -> np.ndarray:
        """The aux byte of a cell written anew, by material: ``uint8``, ``(8,)`` (with heat
        its material's energy, :attr:`Heat.fresh`; else 0: at rest)."""
        return self.heat.fresh if self.heat is not None else np.zeros(MAX_MATERIALS, np.uint8)

    def fresh_state(self, old: np.ndarray, values: np.ndarray) -> np.ndarray:
        """The ``uint16`` states (aux byte high) of ``values`` (``uint8`` cells) written over
        ``old`` (the states there, one shape): a cell written unchanged keeps its aux byte, one
        written anew gets :attr:`fresh_aux`."""
        fresh = values.astype(np.uint16) | self.fresh_aux[values & 7].astype(np.uint16) << 8
        return np.where((old & 0xFF) == values, old, fresh)

    def index(self, block_materials) -> int:
        """Index of a block state given its 8 material ids in cell order."""
        return sum(int(m) * self.radix**c for c, m in enumerate(block_materials))

    def transition(self, block_materials) -> tuple[list[int], int]:
        """``(src, threshold)`` of a block state: ``out[c] = in[src[c]]``."""
        entry = int(self.table[self.index(block_materials)])
        src = [(entry >> (3 * c)) & 7 for c in range(8)]
        return src, entry >> THRESHOLD_SHIFT

    @property
    def weights(self) -> np.ndarray:
        """``weights[s, p]``: the base-radix weight of physical cell ``p`` of a block under
        symmetry ``s``, so the block's index is ``sum(material(p) * weights[s, p])``; int64,
        shape ``(8, 8)``."""
        return self.radix ** INVERSE_SYMMETRIES.astype(np.int64)

    @cached_property
    def quiet(self) -> np.ndarray:
        """``quiet[i]``: the block whose physical cells hold the base-radix digits of ``i``
        (cell ``p`` the digit of ``radix**p``) stays as it is under every symmetry and every
        random byte. ``bool``, shape ``(radix**8,)``; what lets settled regions sleep."""
        out = np.empty(self.table.size, dtype=np.bool_)
        reactive = np.zeros((MAX_MATERIALS, MAX_MATERIALS), dtype=np.bool_)
        if self.reactions is not None:
            reactive = self.reactions != 0  # a block that may react is never quiet
        _fill_quiet(out, self.table, self.radix, self.weights, reactive, _EDGES)
        return out

    def pass_materials_in(self, cells: np.ndarray) -> frozenset[int]:
        """The ids of the materials in ``cells`` (``uint8``, any shape) that the levelling or
        the sliding pass moves, and any such that a reaction makes (:attr:`products`)."""
        movers = [f.material for f in self.levelling] + [s.material for s in self.sliding]
        if not movers:
            return frozenset()
        present = material_counts(cells)
        return frozenset(m for m in movers if present[m] or m in self.products)

    @cached_property
    def products(self) -> frozenset[int]:
        """The ids of the materials that a reaction or a phase change makes (none without
        either)."""
        made = [self.materials.id(n) for c in self.materials.phase_changes for n in (c.low, c.high)]
        if self.reactions is not None:
            entries = self.reactions[self.reactions != 0]
            made += [int(m) for m in np.concatenate([entries & 7, (entries >> 3) & 7])]
        return frozenset(made)


def cache_dir() -> Path:
    """Where compiled tables are kept: ``$GRAINFALL_CACHE_DIR`` or ``~/.cache/grainfall``."""
    env = os.environ.get("GRAINFALL_CACHE_DIR")
    return Path(env) if env else Path.home() / ".cache" / "grainfall"


def rules_key(materials: MaterialTable, radix: int) -> str:
    """Digest of what the table depends on: kinds, densities, mobilities, which materials
    have an angle of repose (not the angles: they shape only :attr:`Rules.sliding`), radix,
    compiler."""
    physics = [
        (m.kind.value, float(m.density), float(m.mobility), m.repose is not None) for m in materials
    ]
    blob = json.dumps(
        {"v": COMPILER_VERSION, "src": _SOURCE_DIGEST, "radix": radix, "materials": physics}
    )
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


_memory_cache: dict[tuple[str, tuple], Rules] = {}


def compile(materials: MaterialTable, *, full: bool = False, cache: bool = True) -> Rules:
    """Compile (or load from cache) the transition table of ``materials``.

    Args:
        materials: the material table.
        full: build the paper's full 8^8 table (radix 8) even when the table has fewer
            materials; ids beyond the table then behave as solids.
        cache: look in and write to the on-disk cache (:func:`cache_dir`).
    """
    if not isinstance(materials, MaterialTable):
        raise TypeError(f"materials must be a MaterialTable, got {type(materials).__name__}")
    radix = MAX_MATERIALS if full else len(materials)
    key = rules_key(materials, radix)
    # what shapes the rules beside the table
    shaping = (
        tuple(
            (m.repose, m.cohesion, m.conductivity, m.heat_capacity, m.temperature,
             m.fixed_temperature)
            for m in materials
        ),
        materials.momentum,
        materials.reactions,
        materials.phase_changes,
    )  # fmt: skip
    if cache and (key, shaping) in _memory_cache:
        return _memory_cache[key, shaping]
    path = cache_dir() / f"rules-{key}.npy"
    table = _load_cached(path, radix) if cache else None
    if table is None:
        table = compile_table(materials, radix)
        if cache:
            _save_cached(path, table)
    rules = Rules(
        materials, radix, table, key, levelling_of(materials), sliding_of(materials),
        momentum_of(materials), reactions_of(materials), heat_of(materials),
    )  # fmt: skip
    if cache:
        _memory_cache[key, shaping] = rules
    return rules


def compile_table(materials: MaterialTable, radix: int) -> np.ndarray:
    """Build the ``uint32`` table of ``radix**8`` entries (no caching)."""
    n = MAX_MATERIALS
    kind = np.full(n, _SOLID, dtype=np.int64)  # ids beyond the table (full table) are inert
    heaviness = np.zeros(n, dtype=np.int64)
    reject = np.zeros(n, dtype=np.int64)
    order = sorted(range(len(materials)), key=lambda i: materials[i].density)
    for rank, i in enumerate(order):
        m = materials[i]
        kind[i] = _STACKING if m.repose is not None else _KIND_CODE[m.kind]
        heaviness[i] = rank
        reject[i] = min(255, round((1.0 - m.mobility) * 256))
    table = np.empty(radix**8, dtype=np.uint32)
    _fill_table(table, radix, kind, heaviness, reject)
    _check_solids_fixed(table, radix, kind)
    return table


def levelling_of(materials: MaterialTable) -> tuple[Levelling, ...]:
    """The liquids and gases of ``materials`` with what each displaces, by id."""
    fluid = {Kind.VOID, Kind.LIQUID, Kind.GAS}
    out = []
    for i, m in enumerate(materials):
        if m.kind not in (Kind.LIQUID, Kind.GAS):
            continue
        rises = m.kind is Kind.GAS
        displaces = np.zeros(MAX_MATERIALS, dtype=np.bool_)
        for j, other in enumerate(materials):
            if other.kind in fluid and j != i:
                displaces[j] = other.density > m.density if rises else other.density < m.density
        out.append(Levelling(i, rises, displaces))
    return tuple(out)


def sliding_of(materials: MaterialTable) -> tuple[Sliding, ...]:
    """The granular materials of ``materials`` with an angle of repose, by id: what each
    enters, and its instability limits per direction and distance, at least its cohesion (the
    sliding pass's specification, :mod:`grainfall.backends.sliding`)."""
    out = []
    for i, m in enumerate(materials):
        if m.repose is None:
            continue
        enters = _sinks_into(materials, m)
        slope = math.tan(math.radians(m.repose))
        limits = np.empty((len(SLIDE_DIRECTIONS), SLIDE_REACH), dtype=np.int64)
        for d, (dy, dx) in enumerate(SLIDE_DIRECTIONS):
            for k in range(1, SLIDE_REACH + 1):
                rise = k * math.hypot(dy, dx) * slope
                # the angle itself at the full reach, to the nearest cell; a cell of roughness
                # allowed at shorter range, where a lattice slope is a staircase
                slack = 0.5 if k == SLIDE_REACH else SLIDE_SLACK
                # a cohesive material holds a face as high as its cohesion, whatever the angle
                limits[d, k - 1] = max(math.floor(rise + slack), m.cohesion)
        out.append(Sliding(i, enters, limits))
    return tuple(out)


def momentum_of(materials: MaterialTable) -> Momentum | None:
    """What the block steps of a table with momentum need (None without): its movers, and
    what each falls into."""
    if not materials.momentum:
        return None
    movers = np.zeros(MAX_MATERIALS, dtype=np.bool_)
    sinks_into = np.zeros((MAX_MATERIALS, MAX_MATERIALS), dtype=np.bool_)
    rubs = np.zeros(MAX_MATERIALS, dtype=np.bool_)
    for i, m in enumerate(materials):
        if m.kind in (Kind.GRANULAR, Kind.LIQUID):
            movers[i] = True
            sinks_into[i] = _sinks_into(materials, m)
            rubs[i] = m.kind == Kind.GRANULAR
    return Momentum(movers, sinks_into, rubs)


def reactions_of(materials: MaterialTable) -> np.ndarray | None:
    """:attr:`Rules.reactions` of ``materials`` (None without reactions): each reaction in both
    orders of its reactants."""
    if not materials.reactions:
        return None
    out = np.zeros((MAX_MATERIALS, MAX_MATERIALS), dtype=np.uint32)
    for r in materials.reactions:
        (a, b), (c, d) = ((materials.id(n) for n in pair) for pair in (r.reactants, r.products))
        threshold = min(255, round((1.0 - r.probability) * 256))
        out[a, b] = c | d << 3 | threshold << 8 | REACTS
        out[b, a] = d | c << 3 | threshold << 8 | REACTS
    return out


def heat_of(materials: MaterialTable) -> Heat | None:
    """:attr:`Rules.heat` of ``materials`` (None without heat)."""
    if not materials.has_heat:
        return None
    n = MAX_MATERIALS
    conducts = np.zeros(n, dtype=np.bool_)
    conductance = np.zeros((n, n), dtype=np.uint32)
    temperature = np.zeros((n, 256), dtype=np.uint16)
    energies = np.arange(256)
    phase = np.tile(np.arange(n, dtype=np.uint16)[:, None], 256) | energies.astype(np.uint16) << 8
    fresh = np.zeros(n, dtype=np.uint8)
    base = np.zeros(n, dtype=np.int64)
    mats = list(materials)
    for a, ma in enumerate(mats):
        conducts[a] = ma.has_heat
        if ma.has_heat:
            fresh[a] = heat_units(ma.temperature) * ma.heat_capacity
        for b, mb in enumerate(mats):
            if ma.has_heat and mb.has_heat:
                r = 2 * ma.conductivity * mb.conductivity / (ma.conductivity + mb.conductivity)
                ca, cb = ma.heat_capacity, mb.heat_capacity
                conductance[a, b] = round(65536 * r * ca * cb / (ca + cb) / HEAT_SCALE)
    below = {materials.id(c.high): c for c in materials.phase_changes}  # what m freezes to
    above = {materials.id(c.low): c for c in materials.phase_changes}  # what m melts to
    for start in range(len(mats)):
        m = start
        while m in above and start not in below:  # up each chain of changes from its bottom
            c = above[m]
            high, units = materials.id(c.high), heat_units(c.temperature)
            base[high] = base[m] + units * mats[m].heat_capacity + c.latent
            base[high] -= units * mats[high].heat_capacity
            m = high
    for m, mat in enumerate(mats):
        if not mat.has_heat:
            continue
        cap = mat.heat_capacity
        temperature[m] = HEAT_SCALE * energies // cap
        if mat.fixed_temperature:
            phase[m] = m | int(fresh[m]) << 8
            continue
        for c, side in ((below.get(m), -1), (above.get(m), 1)):
            if c is None:
                continue
            units = heat_units(c.temperature)
            at = units * cap  # the energy at the change's temperature
            other = materials.id(c.low if side < 0 else c.high)
            plateau = energies < at if side < 0 else energies >= at
            temperature[m, plateau] = HEAT_SCALE * units
            beyond = energies < at - c.latent if side < 0 else energies >= at + c.latent
            carried = np.clip(energies + base[m] - base[other], 0, 255).astype(np.uint16)
            phase[m, beyond] = other | carried[beyond] << 8
    for _ in range(len(mats)):  # a change that lands past the next one goes on through it
        phase = phase[phase & 7, phase >> 8]
    reacted = np.zeros((n, n, 2), dtype=np.int64)
    for r in materials.reactions:
        ids = [materials.id(name) for name in (*r.reactants, *r.products)]
        for a, b, c, d in (ids, (ids[1], ids[0], ids[3], ids[2])):
            for side, (was, made) in enumerate(((a, c), (b, d))):
                kept = base[was] - base[made] if conducts[was] else int(fresh[made])
                reacted[a, b, side] = kept + r.heat if conducts[made] else -256
    return Heat(conducts, conductance, temperature, phase, fresh, base, reacted)


def _sinks_into(materials: MaterialTable, mover) -> np.ndarray:
    """``out[j]`` when a cell of ``mover`` falls into (or sinks through) a cell of material
    ``j``: the void, and liquids and gases lighter than it. ``bool``, ``(8,)``."""
    out = np.zeros(MAX_MATERIALS, dtype=np.bool_)
    for j, other in enumerate(materials):
        fluid = other.kind in (Kind.VOID, Kind.LIQUID, Kind.GAS)
        out[j] = fluid and other.density < mover.density
    return out


def _load_cached(path: Path, radix: int) -> np.ndarray | None:
    try:
        table = np.load(path, allow_pickle=False)
    except (OSError, ValueError):
        return None
    if table.dtype != np.uint32 or table.shape != (radix**8,):
        return None
    return table


def _save_cached(path: Path, table: np.ndarray) -> None:
    """Write atomically (temporary file, then rename); a read-only cache is not an error."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        buffer = io.BytesIO()
        np.save(buffer, table, allow_pickle=False)
        write_atomic(path, buffer.getvalue())
    except OSError:
        pass


def _check_solids_fixed(table: np.ndarray, radix: int, kind: np.ndarray) -> None:
    bad = _first_moved_solid(table, radix, kind, numba.get_num_threads())
    if bad >= 0:
        raise AssertionError(f"rule compiler bug: state {bad} moves a solid cell")


@numba.njit(cache=True, inline="always")
def _get(packed, c):
    return (packed >> (3 * c)) & 7


@numba.njit(cache=True, inline="always")
def _swap(packed, a, b):
    va = (packed >> (3 * a)) & 7
    vb = (packed >> (3 * b)) & 7
    packed &= ~((7 << (3 * a)) | (7 << (3 * b)))
    return packed | (vb << (3 * a)) | (va << (3 * b))


@numba.njit(cache=True, inline="always")
def _passable(state, c, mover_weight, kind, heaviness):
    """Whether cell ``c`` is a fluid lighter than a cell of heaviness ``mover_weight``."""
    m = _get(state, c)
    k = kind[m]
    return (k == _VOID or k == _LIQUID or k == _GAS) and heaviness[m] < mover_weight


@numba.njit(cache=True, inline="always")
def _buoyant(state, c, mover_weight, kind, heaviness):
    """Whether cell ``c`` is a fluid heavier than a rising cell of heaviness ``mover_weight``."""
    m = _get(state, c)
    k = kind[m]
    return (k == _VOID or k == _LIQUID or k == _GAS) and heaviness[m] > mover_weight


@numba.njit(cache=True)
def _transition(state, kind, heaviness, reject):
    """Entry for one block state (3-bit packed materials, cell order ``dx + 2dy + 4dz``)."""
    perm = IDENTITY
    # 1. gravity, column by column
    for col in range(4):
        top = _get(state, col + 4)
        if kind[top] != _SOLID and _passable(state, col, heaviness[top], kind, heaviness):
            state = _swap(state, col, col + 4)
            perm = _swap(perm, col, col + 4)
    if perm != IDENTITY:
        return perm
    threshold = 0
    done = 0  # bit c set: cell c took part in a move this step; each cell moves at most once
    # 2a. heavy movers topple diagonally down
    for col in range(4):
        u = col + 4
        m = _get(state, u)
        if (kind[m] != _GRANULAR and kind[m] != _LIQUID) or done >> u & 1:
            continue
        w = heaviness[m]
        target = -1
        for j in range(3):
            n = col ^ (1 << j) if j < 2 else col ^ 3
            if done >> n & 1 or not (
                _passable(state, n, w, kind, heaviness)
                and _passable(state, n + 4, w, kind, heaviness)
            ):
                continue
            if j == 2 and not (
                _passable(state, (col ^ 1) + 4, w, kind, heaviness)
                and _passable(state, (col ^ 2) + 4, w, kind, heaviness)
            ):
                continue
            target = n
            break
        if target >= 0:
            state = _swap(state, u, target)
            perm = _swap(perm, u, target)
            done |= (1 << u) | (1 << target)
            threshold = max(threshold, reject[m])
    # 2b. gas: the mirror image, rising diagonally
    for col in range(4):
        m = _get(state, col)
        if kind[m] != _GAS or done >> col & 1:
            continue
        w = heaviness[m]
        target = -1
        for j in range(3):
            n = col ^ (1 << j) if j < 2 else col ^ 3
            if done >> (n + 4) & 1 or not (
                _buoyant(state, n + 4, w, kind, heaviness)
                and _buoyant(state, n, w, kind, heaviness)
            ):
                continue
            if j == 2 and not (
                _buoyant(state, col ^ 1, w, kind, heaviness)
                and _buoyant(state, col ^ 2, w, kind, heaviness)
            ):
                continue
            target = n + 4
            break
        if target >= 0:
            state = _swap(state, col, target)
            perm = _swap(perm, col, target)
            done |= (1 << col) | (1 << target)
            threshold = max(threshold, reject[m])
    if perm == IDENTITY:
        return perm
    return perm | (threshold << THRESHOLD_SHIFT)


@numba.njit(cache=True, parallel=True)
def _fill_table(table, radix, kind, heaviness, reject):
    quarter = radix**4
    packed_quarter = np.empty(quarter, dtype=np.int64)  # 4 base-radix digits -> 12 packed bits
    for i in range(quarter):
        v = i
        p = 0
        for c in range(4):
            p |= (v % radix) << (3 * c)
            v //= radix
        packed_quarter[i] = p
    for hi in numba.prange(quarter):
        high = packed_quarter[hi] << 12
        base = hi * quarter
        for lo in range(quarter):
            table[base + lo] = _transition(high | packed_quarter[lo], kind, heaviness, reject)


@numba.njit(cache=True, parallel=True)
def _fill_quiet(out, table, radix, weights, reactive, edges):
    # every rule moves cells of different materials, so an entry changes its block exactly
    # when its permutation is not the identity; a pair of touching cells that may react
    # (``reactive``, over the cell pairs ``edges``) may change it too
    for i in numba.prange(out.size):
        digits = np.empty(8, dtype=np.int64)
        place = 1
        for p in range(8):
            digits[p] = (i // place) % radix
            place *= radix
        still = True
        for s in range(8):
            index = 0
            for p in range(8):
                index += digits[p] * weights[s, p]
            if (table[index] & PERM_MASK) != IDENTITY:
                still = False
                break
        for e in range(edges.shape[0]):
            still = still and not reactive[digits[edges[e, 0]], digits[edges[e, 1]]]
        out[i] = still


@numba.njit(cache=True, parallel=True)
def _first_moved_solid(table, radix, kind, parts):
    n = table.size
    bad = np.full(parts, -1, dtype=np.int64)
    chunk = (n + bad.size - 1) // bad.size
    for part in numba.prange(bad.size):
        for i in range(part * chunk, min(n, (part + 1) * chunk)):
            entry = table[i] & PERM_MASK
            v = i
            for c in range(8):
                if kind[v % radix] == _SOLID and ((entry >> (3 * c)) & 7) != c:
                    bad[part] = i
                    break
                v //= radix
            if bad[part] >= 0:
                break
    for b in bad:
        if b >= 0:
            return b
    return -1
