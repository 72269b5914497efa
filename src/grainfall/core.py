"""Grid layout, block encoding, the counter-based hash and the partition offsets.

Everything here is shared by every backend and is the data contract of ``docs/design.md``:

* A grid is a ``numpy.uint8`` array of shape ``(nz, ny, nx)``, C order, ``z = 0`` the floor.
* A cell's low 3 bits (:data:`MATERIAL_MASK`) hold its material id; the high 5 bits are
  reserved per-cell data that travels unchanged with the cell.
* The 8 cells of a 2x2x2 block are numbered ``c = dx + 2*dy + 4*dz``.
* Step ``t`` cuts the grid into blocks at partition offset :func:`offset` ``(t)``. Along an axis
  with offset ``o``, block ``j`` covers cells ``2*j - o`` and ``2*j - o + 1``; cells outside the
  grid act as solid (material 1) and are never written.
* Each block of each step draws 32 random bits from :func:`block_hash` of its block indices
  ``(jz, jy, jx)``, the step and the seed. Bits 0-2 choose one of the 8 horizontal symmetries
  of the square (:data:`SYMMETRIES`), bits 8-15 are the byte compared with a transition's
  probability threshold.
* With reactions, a block then draws a second hash, :data:`REACTION_SALT`, for a pair of its
  cells that may react (:data:`REACTION_EDGES`).
* After every step ``t`` with ``levels_after(t)`` (one in :data:`LEVEL_EVERY`), the levelling
  pass lets each resting liquid body find its level (gases: the mirror image under ceilings).
  Its ties are broken by :func:`cell_hash` with the key :func:`level_key` ``(t, seed)``.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

MATERIAL_BITS = 3
MATERIAL_MASK = 0b111
MAX_MATERIALS = 1 << MATERIAL_BITS
TAG_MASK = 0xFF ^ MATERIAL_MASK

VOID_ID = 0
SOLID_ID = 1  # also what the closed-box boundary looks like to the rules

#: Packed gather permutation that leaves a block unchanged: ``sum(c << 3*c)``.
#: The largest step counter: kernels count steps in 64-bit integers and add a run of steps
#: to the counter, so it stays well below 2**63.
MAX_STEP = 1 << 62

IDENTITY = 0o76543210
PERM_MASK = 0xFFFFFF
THRESHOLD_SHIFT = 24

#: Partition offsets ``(oz, oy, ox)`` of the fixed 8-cycle. ``oz`` alternates every step, so a
#: falling cell is in the upper half of a block on every step and falls one cell per step;
#: ``ox`` and ``oy`` change often so that cells cross block borders sideways quickly.
OFFSETS = (
    (0, 0, 0),
    (1, 1, 1),
    (0, 0, 1),
    (1, 1, 0),
    (0, 1, 1),
    (1, 0, 0),
    (0, 1, 0),
    (1, 0, 1),
)

#: Momentum (``MaterialTable.momentum``): a grain or liquid cell keeps its fall in an aux byte
#: (:data:`AUX_DTYPE`, one per cell, beside the grid) that travels with it: its *fall age*
#: ``a`` (steps since it began to fall, at most :data:`FALL_AGE_MAX`) and its *balance* ``b``,
#: the cells of fall it is owed (1), or has moved ahead of (-1), or neither (0), as
#: ``a + FALL_AGES * (b if b >= 0 else 2)`` (:func:`fall_byte`; 0: at rest). A cell of age
#: ``a`` has fallen ``a**2 // (2 * FALL_AGE_MAX)`` cells give or take one, so gravity is
#: ``1 / FALL_AGE_MAX`` cell per step squared, and a cell reaches the lattice's top speed, one
#: cell per step, after ``FALL_AGE_MAX`` steps and ``FALL_AGE_MAX / 2`` cells of fall.
FALL_AGE_MAX = 80
FALL_AGES = FALL_AGE_MAX + 1
AUX_DTYPE = np.uint8
_FALLEN = np.arange(FALL_AGE_MAX + 2) ** 2 // (2 * FALL_AGE_MAX)  # by age: cells fallen
#: ``FALL_GAIN[a]``: the cells of fall a cell gains as its age goes from ``a`` to ``a + 1``
#: (0 or 1; 1 at the top speed, ``a = FALL_AGE_MAX``). ``uint8``, ``FALL_AGES``.
FALL_GAIN = np.append(np.diff(_FALLEN)[:FALL_AGE_MAX], 1).astype(np.uint8)
del _FALLEN


def fall_state(aux):
    """``(age, balance)`` of aux bytes (ints, or int arrays) of movers: see :data:`FALL_AGES`
    (a byte beyond the code's range counts as balance -1)."""
    code = np.minimum(aux // FALL_AGES, 2)
    return aux % FALL_AGES, np.where(code == 2, -1, code)


def fall_byte(age, balance):
    """The aux byte of a mover of fall ``age`` and ``balance`` (clipped to -1..1), the
    inverse of :func:`fall_state`."""
    balance = np.clip(balance, -1, 1)
    return age + FALL_AGES * np.where(balance < 0, 2, balance)


def widen(cells: np.ndarray, aux: np.ndarray) -> np.ndarray:
    """A grid and its aux bytes (both ``uint8``, ``(nz, ny, nx)``) as one ``uint16`` grid,
    each cell's aux byte in its high byte: how the reference and the cuda backend keep them,
    so that moving a cell moves its byte."""
    return cells.astype(np.uint16) | aux.astype(np.uint16) << 8


def split(wide: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The inverse of :func:`widen`: ``(cells, aux)``, both ``uint8``."""
    return cells_of(wide), (wide >> 8).astype(AUX_DTYPE)


def cells_of(state: np.ndarray) -> np.ndarray:
    """The cells of ``state``: ``uint8`` cells, or ``uint16`` ones with their aux bytes high
    (:func:`widen`), any shape; a fresh ``uint8`` array."""
    return (state & 0xFF).astype(np.uint8, copy=False)


#: Reactions (``MaterialTable.reactions``): after its move, each block of a step draws
#: ``r = mix32(h ^ REACTION_SALT)`` from its hash ``h`` and looks at one pair of its cells
#: that touch by a face, ``REACTION_EDGES[(r >> 8) % 12]`` (physical cells ``(p, q)``, ``p <
#: q``); where the table holds a reaction of their materials ``(a, b)`` (``Rules.reactions[a,
#: b]``) and ``r & 0xFF`` is at least its threshold, the two become its products (their tags
#: kept; with momentum, their aux bytes 0: at rest; with heat, each product's energy is its
#: cell's plus ``Heat.reacted[a, b, side]``, clamped to ``0..255``, then ``Heat.phase`` of it:
#: the product's material and energy). A pair of touching cells lies in
#: one block in half the steps, so it reacts with ``1 / (2 * len(REACTION_EDGES))`` of a
#: reaction's probability per step.
REACTION_EDGES = (
    (0, 1), (2, 3), (4, 5), (6, 7),  # along x
    (0, 2), (1, 3), (4, 6), (5, 7),  # along y
    (0, 4), (1, 5), (2, 6), (3, 7),  # along z
)  # fmt: skip
REACTION_SALT = 0x3C6EF372
#: A ``Rules.reactions`` entry: ``product_p | product_q << 3 | threshold << 8 | REACTS``.
REACTS = 1 << 16


#: Heat (``MaterialTable.has_heat``): a cell of a material with a conductivity holds its
#: energy ``e`` (0..255 units) in its aux byte, and its temperature is ``Heat.temperature[m,
#: e]`` in :data:`HEAT_SCALE` ths of a unit (``e / heat_capacity`` units, or a phase change's
#: temperature while the cell takes or gives its latent heat). After its move and reactions,
#: each block (hash ``h``) draws an axis, ``a = (h >> 16) % 3`` (0: x, 1: y, 2: z), and takes
#: its 4 pairs of cells along it, ``REACTION_EDGES[4 a + k]``, which hold each cell once: a
#: pair that both hold heat and differ by at least :data:`HEAT_DEAD` moves ``f = (K * |d| +
#: (u << 8)) >> 16`` units from the warmer to the cooler (``d`` the difference, ``K`` =
#: ``Heat.conductance`` of their materials, ``u`` byte ``k`` of ``mix32(h ^ HEAT_SALT)``; ``f``
#: at most what the warmer holds and what the cooler has room for): an exact integer exchange,
#: unbiased by the random rounding (to 1/256 of a unit). Then each cell becomes
#: ``Heat.phase[m, e]`` (its tags kept): itself, or the material of a phase change that its
#: energy passed, with the energy it brings (a cell whose energy did not change stays as it is:
#: an entry of ``Heat.phase`` is always one a cell keeps).
HEAT_SALT = 0x510E527F
HEAT_SCALE = 12  # divisible by every heat capacity, 1..4: temperatures are exact integers
#: Touching cells whose temperatures differ by less than this (a unit) exchange nothing: a
#: body of a heat capacity above 1 whose energies differ by at most a unit from cell to cell
#: is at rest (and may sleep), while cells of heat capacity 1 exchange down to a single unit
#: (no gradient is too gentle to carry heat).
HEAT_DEAD = HEAT_SCALE
#: The model's temperature unit 0 in degrees Celsius, and the degrees of one unit.
TEMPERATURE_ZERO = -100.0
DEGREES_PER_UNIT = 4.0


def heat_units(celsius: float) -> int:
    """A temperature in degrees Celsius as the model's nearest unit of temperature."""
    return round((celsius - TEMPERATURE_ZERO) / DEGREES_PER_UNIT)


#: The levelling pass runs after every step ``t`` with ``(t + 1) % LEVEL_EVERY == 0``.
LEVEL_EVERY = 4
#: The head (in cells) at which the levelling pass pushes fluid into an open exit (one with a
#: displaceable cell under it: an orifice, a spill over an edge) on every pass; below it, a
#: move into such an exit happens with probability ``sqrt(head / JET_HEAD)``, as the speed of
#: a jet grows with the square root of its head (Torricelli).
JET_HEAD = 32
#: ``JET_ACCEPT[d]``: a move into an open exit ``d`` cells below its source happens when 16
#: bits of the exit's hash (:func:`jet_bits`) are below this; shape ``(JET_HEAD + 1,)``, int64.
JET_ACCEPT = np.array([round(65536 * (d / JET_HEAD) ** 0.5) for d in range(JET_HEAD + 1)])

#: The sliding pass (angles of repose): the 8 horizontal directions ``(dy, dx)`` a grain
#: may slide in, axes first, and how many columns along each it looks (and slides at most).
SLIDE_DIRECTIONS = ((0, 1), (1, 0), (0, -1), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))
SLIDE_REACH = 8
#: Cells of roughness a slope may show within the reach before it counts as too steep.
SLIDE_SLACK = 1.0

#: Salts of the hash chain (:func:`step_key`, :func:`level_key`, :func:`slide_key`); a page that
#: steps a scene repeats them (:func:`grainfall.viewer.bundle.contract`).
GOLDEN = 0x9E3779B9
LEVEL_SALT = 0x6A09E667
SLIDE_SALT = 0xBB67AE85
_U32 = 0xFFFFFFFF


def offset(t: int) -> tuple[int, int, int]:
    """Partition offset ``(oz, oy, ox)`` of step ``t``."""
    return OFFSETS[t % 8]


def padded_shape(shape: tuple[int, int, int]) -> tuple[int, int, int]:
    """The shape of a grid as the cpu and GPU backends hold it: a layer of solid cells on every
    side (what the closed box looks like to the rules), rows rounded up to 8 cells (so a row
    reads as whole 64-bit words). Cell ``(z, y, x)`` lies at ``(z + 1, y + 1, x + 1)``."""
    nz, ny, nx = (int(n) for n in shape)
    return nz + 2, ny + 2, (nx + 2 + 7) // 8 * 8


def block_counts(shape: tuple[int, int, int], t: int) -> tuple[int, int, int]:
    """Number of blocks ``(nbz, nby, nbx)`` that cover a grid of ``shape`` at step ``t``."""
    return tuple((n + o + 1) // 2 for n, o in zip(shape, offset(t), strict=True))


def mix32(x):
    """The 32-bit integer finaliser behind :func:`block_hash` (works on ints and uint32 arrays).

    ``x ^= x >> 16; x *= 0x7FEB352D; x ^= x >> 15; x *= 0x846CA68B; x ^= x >> 16``, all modulo
    2**32. Written out here so every backend (numba, WGSL, numpy) reproduces it exactly.
    """
    if isinstance(x, np.ndarray):
        x = x.astype(np.uint32, copy=True)
        x ^= x >> np.uint32(16)
        x *= np.uint32(0x7FEB352D)
        x ^= x >> np.uint32(15)
        x *= np.uint32(0x846CA68B)
        x ^= x >> np.uint32(16)
        return x
    x &= _U32
    x ^= x >> 16
    x = (x * 0x7FEB352D) & _U32
    x ^= x >> 15
    x = (x * 0x846CA68B) & _U32
    x ^= x >> 16
    return x


def step_key(t: int, seed: int) -> int:
    """The part of :func:`block_hash` shared by all blocks of step ``t``: a uint32 as int."""
    return mix32(mix32((seed & _U32) ^ GOLDEN) ^ (t & _U32))


def block_hash(jz, jy, jx, t: int, seed: int):
    """32 random bits of block ``(jz, jy, jx)`` at step ``t``; ints or broadcastable arrays.

    ``mix32(mix32(mix32(step_key(t, seed) ^ jz) ^ jy) ^ jx)``.
    """
    return cell_hash(jz, jy, jx, step_key(t, seed))


def levels_after(t: int) -> bool:
    """Whether the levelling pass runs after step ``t``."""
    return (t + 1) % LEVEL_EVERY == 0


def stretch_end(t: int, end: int, periods: Iterable[int] = ()) -> int:
    """The one schedule of every stepper: stepping from step ``t`` towards ``end``, the step
    at which to stop and act: ``end``, or sooner the first ``s > t`` that a period ``p``
    divides (something acts after step ``s - 1``: the passes with ``LEVEL_EVERY``, a source
    with its ``every``). The page's ``simulation.js`` repeats it as ``stretchEnd``."""
    return min([end, *(t + p - t % p for p in periods)])


def segments(t: int, n: int) -> list[tuple[int, int, bool]]:
    """Steps ``t .. t+n-1`` cut at the levelling passes: ``(first step, steps, level after)``.

    A backend runs each segment's block steps and then, where the flag is set, the pass.
    """
    out = []
    end = t + n
    while t < end:
        stop = stretch_end(t, end, (LEVEL_EVERY,))
        out.append((t, stop - t, levels_after(stop - 1)))
        t = stop
    return out


def level_key(t: int, seed: int) -> int:
    """The key of the levelling pass after step ``t``: a uint32 as int."""
    return mix32(step_key(t, seed) ^ LEVEL_SALT)


def slide_key(t: int, seed: int) -> int:
    """The key of the sliding pass after step ``t``: a uint32 as int."""
    return mix32(step_key(t, seed) ^ SLIDE_SALT)


def cell_hash(z, y, x, key: int):
    """32 random bits of cell ``(z, y, x)`` for a pass with ``key``; ints or arrays.

    ``mix32(mix32(mix32(key ^ z) ^ y) ^ x)``, the same chain as :func:`block_hash`.
    """
    if any(isinstance(j, np.ndarray) for j in (z, y, x)):
        u = np.uint32
        hz = mix32(np.asarray(z, dtype=u) ^ u(key))
        hy = mix32(hz ^ np.asarray(y, dtype=u))
        return mix32(hy ^ np.asarray(x, dtype=u))
    return mix32(mix32(mix32(key ^ z) ^ y) ^ x)


#: Odd multipliers of :func:`permute`'s two rounds (below 2**31, so that a product of one with a
#: 32-bit value fits an int64 in numba).
PERMUTE_MULTIPLIERS = (0x2545F491, 0x4F6CDD1D)


def class_key(key: int, z, exits: bool):
    """The key of :func:`permute` for the cells of one height ``z`` (in a fluid's frame; an
    int or an int64 array) of the levelling pass with ``key``: its sources, or with
    ``exits`` its exits."""
    if isinstance(z, np.ndarray):
        tag = mix32((z.astype(np.int64) << 1) | int(exits))
        return mix32(tag ^ np.uint32(key & _U32)).astype(np.int64)
    return mix32((key ^ mix32((int(z) << 1) | int(exits))) & _U32)


def permute(r, n, key):
    """A keyed permutation of ``0 .. n - 1`` (``n >= 1``): the place of ``r`` (a value below
    ``n``) in the order it defines. ``r``, ``n`` and ``key`` are ints, or int64 arrays of one
    shape (each element with its own ``n`` and key).

    Two rounds of ``x = ((x ^ k) * odd) mod 2**m; x ^= x >> ceil(m / 2)`` (``k`` the key, then
    its high half) make a bijection of ``0 .. 2**m - 1`` for the least ``m`` with
    ``2**m >= n``; a value that lands at ``n`` or beyond is mapped again until it lands below
    ``n`` (cycle walking), which makes a bijection of ``0 .. n - 1``. Only 32-bit arithmetic,
    so that every language computes it alike.
    """
    if not isinstance(r, np.ndarray):
        m = (int(n) - 1).bit_length()
        mask, shift = (1 << m) - 1, (m + 1) // 2
        p = _permute_rounds(int(r), mask, shift, key & _U32, (key >> 16) & _U32)
        while p >= n:
            p = _permute_rounds(p, mask, shift, key & _U32, (key >> 16) & _U32)
        return p
    r, n, key = np.broadcast_arrays(np.asarray(r, np.int64), np.asarray(n, np.int64),
                                    np.asarray(key, np.int64))  # fmt: skip
    m = np.zeros(n.shape, dtype=np.int64)
    rest = n - 1
    while rest.any():
        m += rest > 0
        rest = rest >> 1
    mask, shift = (np.int64(1) << m) - 1, (m + 1) // 2
    low, high = key & _U32, (key >> 16) & _U32
    p = _permute_rounds(r, mask, shift, low, high)
    beyond = np.flatnonzero(p >= n)
    while beyond.size:
        p[beyond] = _permute_rounds(p[beyond], mask[beyond], shift[beyond], low[beyond],
                                    high[beyond])  # fmt: skip
        beyond = beyond[p[beyond] >= n[beyond]]
    return p


def _permute_rounds(x, mask, shift, low, high):
    for k, odd in ((low, PERMUTE_MULTIPLIERS[0]), (high, PERMUTE_MULTIPLIERS[1])):
        x = ((x ^ k) * odd) & mask
        x ^= x >> shift
    return x


def class_places(owner: np.ndarray, z: np.ndarray, key: int, exits: bool) -> np.ndarray:
    """The place of each cell among the cells of its class: ``owner`` and ``z`` (int64,
    ``(k,)``) sorted by owner, then height, and in C order within one ``(owner, z)`` class;
    the cell numbered ``r`` of a class of ``n`` takes place :func:`permute` ``(r, n, k)``,
    ``k`` the :func:`class_key` of its height. int64, ``(k,)``."""
    if not z.size:
        return np.empty(0, dtype=np.int64)
    first = np.ones(z.size, dtype=bool)
    first[1:] = (np.diff(owner) != 0) | (np.diff(z) != 0)
    starts = np.flatnonzero(first)
    sizes = np.diff(np.r_[starts, z.size])
    start = np.repeat(starts, sizes)
    return permute(np.arange(z.size) - start, np.repeat(sizes, sizes), class_key(key, z, exits))


def jet_bits(h):
    """The 16 bits of a cell hash ``h`` (int or uint32 array) compared with :data:`JET_ACCEPT`:
    ``mix32(h) & 0xFFFF``, independent of the bits that order the cells."""
    return mix32(h) & 0xFFFF


def jet_pushed(h, drop):
    """The jet rule: whether an open exit (over a cell its fluid displaces) with cell hash
    ``h`` takes the fluid of a source ``drop`` cells above it; ints or arrays. Pressure grows
    with the drop, up to :data:`JET_HEAD` (``passes.wgsl`` and the numba and cuda kernels
    compare the same :data:`JET_ACCEPT`)."""
    return jet_bits(h) < JET_ACCEPT[np.clip(drop, 0, JET_HEAD)]


def _symmetry_gather(s: int) -> list[int]:
    """Physical cell seen as logical cell ``c`` under horizontal symmetry ``s``.

    Bit 2 of ``s`` swaps x and y, then bit 0 mirrors x and bit 1 mirrors y.
    """
    cells = []
    for c in range(8):
        dx, dy, dz = c & 1, (c >> 1) & 1, c >> 2
        if s & 4:
            dx, dy = dy, dx
        dx ^= s & 1
        dy ^= (s >> 1) & 1
        cells.append(dx + 2 * dy + 4 * dz)
    return cells


#: ``SYMMETRIES[s, c]``: the physical cell of a block that the rules see as cell ``c`` when the
#: block's hash chose symmetry ``s``. Shape ``(8, 8)``, dtype ``int64``. Each row is one of the 8
#: symmetries of the square acting on (x, y); z is never mirrored (gravity has a direction).
SYMMETRIES = np.array([_symmetry_gather(s) for s in range(8)], dtype=np.int64)

#: ``INVERSE_SYMMETRIES[s, p]``: the logical cell that physical cell ``p`` is under symmetry ``s``.
INVERSE_SYMMETRIES = np.argsort(SYMMETRIES, axis=1).astype(np.int64)


def pack_permutation(src) -> int:
    """Pack a gather permutation ``out[c] = in[src[c]]`` into 24 bits: ``sum(src[c] << 3*c)``."""
    return sum(int(s) << (3 * c) for c, s in enumerate(src))


def unpack_permutation(packed: int) -> list[int]:
    """Inverse of :func:`pack_permutation` (ignores the threshold byte)."""
    return [(packed >> (3 * c)) & 7 for c in range(8)]


#: Cells that work done a stretch of layers at a time (:func:`stretches`) takes at once:
#: its temporaries stay this small whatever the grid's size.
STRETCH_CELLS = 1 << 19


def stretches(lo: int, hi: int, layer_cells: int):
    """Runs of layers ``(a, b)`` that cover layers ``lo .. hi - 1``, about
    :data:`STRETCH_CELLS` cells each (at least one layer) for layers of ``layer_cells``."""
    step = max(1, STRETCH_CELLS // max(1, layer_cells))
    for a in range(lo, hi, step):
        yield a, min(hi, a + step)


def material_counts(cells: np.ndarray) -> np.ndarray:
    """Cells of each material id in ``cells`` (``uint8``, any shape): int64, ``(8,)``;
    counted a stretch at a time, so that a huge grid needs no copy of itself."""
    flat = cells.reshape(-1)
    tally = np.zeros(MAX_MATERIALS, dtype=np.int64)
    for a, b in stretches(0, flat.size, 1):
        ids = flat[a:b] & MATERIAL_MASK
        # a comparison per id beats bincount, which first widens every cell to 8 bytes
        tally += [np.count_nonzero(ids == k) for k in range(MAX_MATERIALS)]
    return tally


def check_grid(cells: object, n_materials: int, what: str = "cells") -> np.ndarray:
    """Validate a grid and return it as a C-contiguous ``uint8`` array of shape ``(nz, ny, nx)``.

    Raises ``TypeError``/``ValueError`` naming the problem: not an array, wrong dtype or number
    of dimensions, an axis shorter than 2, or a material id at or beyond ``n_materials``.
    """
    if not isinstance(cells, np.ndarray):
        raise TypeError(f"{what} must be a numpy array, got {type(cells).__name__}")
    if cells.dtype != np.uint8:
        raise TypeError(f"{what} must have dtype uint8, got {cells.dtype}")
    if cells.ndim != 3:
        raise ValueError(f"{what} must have 3 dimensions (nz, ny, nx), got shape {cells.shape}")
    if min(cells.shape) < 2:
        raise ValueError(
            f"{what} must be at least 2 cells along every axis, got shape {cells.shape}"
        )
    present = material_counts(cells)
    beyond = np.nonzero(present[n_materials:])[0]
    if beyond.size:
        bad = int(beyond[0]) + n_materials
        where = tuple(int(i) for i in np.argwhere((cells & MATERIAL_MASK) == bad)[0])
        raise ValueError(
            f"{what} holds material id {bad} at (z, y, x) = {where}, but the material table "
            f"has only ids 0..{n_materials - 1}"
        )
    return np.ascontiguousarray(cells)
