"""The cuda backend's levelling and sliding passes on the device: a numba-cuda twin of every
kernel of ``passes.wgsl``, run by the pass program of :mod:`grainfall.backends.passes`.

Each kernel here does what the WGSL kernel of the same name does, on the same buffers (the
pass's labels, lists, scratch, brick states, tables and dispatch sizes), so the two stay easy
to hold side by side; ``passes.wgsl`` documents the algorithm. Differences of the device:
cells are one byte each (the cuda backend's padded grid, not packed words), so a swap writes
its two bytes without atomics; the backend keeps no brick states (dense stepping), so the
program runs with every brick in every work set; and CUDA has no indirect launch, so after
each kernel that writes dispatch sizes the executor reads those few words back. Values are
int64 holding uint32s, as in :mod:`grainfall.backends.hashing`, whose hash this compiles.
"""

from __future__ import annotations

import numpy as np
from numba import config, cuda

from ..core import JET_HEAD, PERMUTE_MULTIPLIERS, SLIDE_REACH, padded_shape
from . import hashing, passes
from .bricks import AWAKE, CALM_BITS, CALM_SHIFT, CHANGED_SHIFT, HOLDS_SHIFT, LISTED, MARKED
from .passes import (
    ARGS_BRICKS,
    ARGS_ENTRIES,
    ARGS_SOURCES,
    ARGS_TILES,
    ARGS_WORDS,
    CTRL_EXITS,
    CTRL_LEVEL_KEY,
    CTRL_LIST,
    CTRL_LIVE,
    CTRL_LIVE_OF,
    CTRL_MOVED,
    CTRL_NEEDED,
    CTRL_SLIDE_KEY,
    CTRL_SOURCES,
    EXIT,
    GRID,
    MOVE,
    PARAMS,
    RADIX_TILE,
    REST,
    ROOT,
    ROWS_AT,
    START,
    WIN,
    Layout,
)  # fmt: skip

#: A device function; on the simulator a plain function, which it calls far faster (it swaps
#: module globals around every call of a device function).
device = (lambda f: f) if config.ENABLE_CUDASIM else cuda.jit(device=True, inline=True)
#: A loaded uint32 as int64 (on the simulator a Python int: no numpy overflow warnings where a
#: product wraps, as it may in the hash).
int64 = int if config.ENABLE_CUDASIM else np.int64
_mix32 = device(hashing.mix32.py_func)
_cell_hash = device(hashing.cell_hash.py_func)
_ODD_0, _ODD_1 = PERMUTE_MULTIPLIERS
_NONE = 0xFFFFFFFF
_FIELD = 0x7FFF
_TOP_SHIFT = 15
_INDEX = 0x3FFFFFFF
#: A brick's state word with its calm steps cleared (and-ed in).
_CALM_CLEARED = 0xFFFFFFFF ^ (((1 << CALM_BITS) - 1) << CALM_SHIFT)
_U32 = 0xFFFFFFFF
# where the kernels find the fields of PassParams (P) and Grid (G)
(_MATERIAL, _RISES, _TABLE, _SHIFT, _SRC, _DST, _BITS_Z, _BITS_BODY, _BELOW, _EVERY_BRICK,
 _ALWAYS) = (PARAMS.index(name) for name in (
    "material", "rises", "table", "shift", "src", "dst", "bits_z", "bits_body", "below",
    "every_brick", "always"))  # fmt: skip
_NBRZ, _NBRY, _NBRX, _NZ, _NY, _NX, _HIST_AT, _LIST_AT = (
    GRID.index(name) for name in ("nbrz", "nbry", "nbrx", "nz", "ny", "nx", "hist_at", "list_at")
)


def _u32(x):
    return np.uint32(x & _U32)


u32 = device(_u32)


@device
def sync():
    """The block's barrier; a block of one thread (the simulator's) needs none."""
    if cuda.blockDim.x > 1:
        cuda.syncthreads()


@device
def cell(grid, z, y, x):
    return int64(grid[z + 1, y + 1, x + 1])


@device
def material(grid, z, y, x):
    return cell(grid, z, y, x) & 7


@device
def inside(G, z, y, x):
    return 0 <= z < G[_NZ] and 0 <= y < G[_NY] and 0 <= x < G[_NX]


@device
def brick_of(G, z, y, x):
    return ((z >> 3) * G[_NBRY] + (y >> 3)) * G[_NBRX] + (x >> 3)


@device
def brick_count(G):
    return G[_NBRZ] * G[_NBRY] * G[_NBRX]


@device
def mark(grid, bricks, scratch, G, z, y, x):
    """passes.wgsl ``mark`` for the cell at (z, y, x), which now holds what it holds."""
    bits = MARKED | (0xFF << CHANGED_SHIFT) | (1 << (HOLDS_SHIFT + material(grid, z, y, x)))
    cuda.atomic.or_(bricks, brick_of(G, z, y, x), u32(bits))
    scratch[CTRL_MOVED] = 1


@device
def swap_cells(grid, za, ya, xa, zb, yb, xb):
    held = grid[za + 1, ya + 1, xa + 1]
    grid[za + 1, ya + 1, xa + 1] = grid[zb + 1, yb + 1, xb + 1]
    grid[zb + 1, yb + 1, xb + 1] = held


@device
def indirect_args(args, at, count):
    args[at] = min(count, 65535)
    args[at + 1] = (count + 65534) // 65535
    args[at + 2] = 1


@device
def entry():
    return cuda.blockIdx.y * 65535 + cuda.blockIdx.x


@device
def listed_brick(scratch, G):
    e = entry()
    if e >= scratch[CTRL_LIST]:
        return _NONE
    return int64(scratch[G[_LIST_AT] + e])


@device
def brick_cell(G, b, k):
    """(z, y, x) of the cell of brick b that this thread handles in round k (of
    ``512 // blockDim`` rounds: any block size that divides 512 works)."""
    bx = b % G[_NBRX]
    by = (b // G[_NBRX]) % G[_NBRY]
    bz = b // (G[_NBRX] * G[_NBRY])
    c = cuda.threadIdx.x + cuda.blockDim.x * k
    return 8 * bz + (c >> 6), 8 * by + ((c >> 3) & 7), 8 * bx + (c & 7)


@device
def is_listed(bricks, G, z, y, x):
    return (bricks[brick_of(G, z, y, x)] & LISTED) != 0


# --- the work set ----------------------------------------------------------------------------


@cuda.jit
def pass_start(grid, labels, lists, scratch, bricks, tables, args, G, P):
    scratch[CTRL_MOVED] = 0


@cuda.jit
def begin(grid, labels, lists, scratch, bricks, tables, args, G, P):
    scratch[CTRL_LIST] = 0
    scratch[CTRL_SOURCES] = 0
    scratch[CTRL_EXITS] = 0
    scratch[CTRL_LIVE] = 0
    scratch[CTRL_NEEDED] = scratch[CTRL_LIVE_OF + P[_MATERIAL]] | P[_EVERY_BRICK]


@device
def holds(bricks, G, P, bz, by, bx):
    state = bricks[(bz * G[_NBRY] + by) * G[_NBRX] + bx]
    return (state & (1 << (HOLDS_SHIFT + P[_MATERIAL]))) != 0


@cuda.jit
def list(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = cuda.grid(1)
    if b >= brick_count(G):
        return
    bx = b % G[_NBRX]
    by = (b // G[_NBRX]) % G[_NBRY]
    bz = b // (G[_NBRX] * G[_NBRY])
    changed = 1 << (CHANGED_SHIFT + P[_MATERIAL])
    clear = LISTED | (changed if P[_ALWAYS] == 0 else 0)
    state = int64(cuda.atomic.and_(bricks, b, u32(~clear)))
    member = P[_EVERY_BRICK] == 1
    if not member and P[_ALWAYS] == 0:  # a fluid
        for z in range(max(bz, 1) - 1, min(bz + 1, G[_NBRZ] - 1) + 1):
            for y in range(max(by, 1) - 1, min(by + 1, G[_NBRY] - 1) + 1):
                for x in range(max(bx, 1) - 1, min(bx + 1, G[_NBRX] - 1) + 1):
                    member = member or holds(bricks, G, P, z, y, x)
        if member and (state & changed) != 0:
            scratch[CTRL_NEEDED] = 1
    elif not member and holds(bricks, G, P, bz, by, bx):  # a granular material
        for z in range(max(bz, P[_BELOW]) - P[_BELOW], bz + 1):
            for y in range(max(by, 1) - 1, min(by + 1, G[_NBRY] - 1) + 1):
                for x in range(max(bx, 1) - 1, min(bx + 1, G[_NBRX] - 1) + 1):
                    state_near = bricks[(z * G[_NBRY] + y) * G[_NBRX] + x]
                    member = member or (state_near & 3) != 0  # awake or marked
    if member:
        cuda.atomic.or_(bricks, b, u32(LISTED))
        e = cuda.atomic.add(scratch, CTRL_LIST, u32(1))
        scratch[G[_LIST_AT] + e] = b


@cuda.jit
def list_args(grid, labels, lists, scratch, bricks, tables, args, G, P):
    count = int64(scratch[CTRL_LIST])
    if P[_ALWAYS] == 0 and scratch[CTRL_NEEDED] == 0:
        count = 0
        scratch[CTRL_LIST] = 0
    indirect_args(args, ARGS_BRICKS, count)


# --- levelling: bodies ------------------------------------------------------------------------


@device
def frame_z(G, P, z):
    return G[_NZ] - 1 - z if P[_RISES] == 1 else z


@device
def frame_index(G, P, z, y, x):
    return (frame_z(G, P, z) * G[_NY] + y) * G[_NX] + x


@device
def frame_cell(G, P, i):
    layer = G[_NY] * G[_NX]
    return frame_z(G, P, i // layer), (i // G[_NX]) % G[_NY], i % G[_NX]


@device
def frame_up(G, P, z, up):
    """The grid layer one up (or down) from z in the fluid's frame; -1 past the grid."""
    zf = frame_z(G, P, z) + (1 if up else -1)
    if zf < 0 or zf >= G[_NZ]:
        return -1
    return frame_z(G, P, zf)


@device
def is_fluid(grid, G, P, z, y, x):
    return inside(G, z, y, x) and material(grid, z, y, x) == P[_MATERIAL]


@device
def displaces(tables, P, m):
    return tables[P[_TABLE] + m] != 0


@device
def displaced(grid, tables, G, P, z, y, x):
    return inside(G, z, y, x) and displaces(tables, P, material(grid, z, y, x))


@device
def find(labels, i):
    p = int64(labels[i])
    while p != i and (p & ROOT) == 0:
        i = p
        p = int64(labels[i])
    return i


@device
def join(labels, a, b):
    a = find(labels, a)
    b = find(labels, b)
    while a != b:
        if a < b:
            a, b = b, a
        old = int64(cuda.atomic.min(labels, a, u32(b)))
        if old == a:
            return
        a = find(labels, old)
        b = find(labels, b)


@cuda.jit
def lv_init(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if inside(G, z, y, x):
            i = frame_index(G, P, z, y, x)
            labels[i] = i if is_fluid(grid, G, P, z, y, x) else _NONE


@cuda.jit
def lv_union(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not is_fluid(grid, G, P, z, y, x):
            continue
        i = frame_index(G, P, z, y, x)
        if x > 0 and is_fluid(grid, G, P, z, y, x - 1):
            join(labels, i, i - 1)
        if y > 0 and is_fluid(grid, G, P, z, y - 1, x):
            join(labels, i, i - G[_NX])
        under = frame_up(G, P, z, False)
        if under >= 0 and is_fluid(grid, G, P, under, y, x):
            join(labels, i, i - G[_NX] * G[_NY])


@cuda.jit
def lv_compress(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not is_fluid(grid, G, P, z, y, x):
            continue
        i = frame_index(G, P, z, y, x)
        root = find(labels, i)
        labels[i] = ROOT | _FIELD if root == i else root


@device
def root_of(labels, i):
    p = int64(labels[i])
    return i if (p & ROOT) != 0 else p


@cuda.jit
def lv_rest(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not is_fluid(grid, G, P, z, y, x):
            continue
        under = frame_up(G, P, z, False)
        if under < 0 or not (
            is_fluid(grid, G, P, under, y, x) or displaced(grid, tables, G, P, under, y, x)
        ):
            cuda.atomic.or_(labels, root_of(labels, frame_index(G, P, z, y, x)), u32(REST))


@cuda.jit
def lv_top(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not is_fluid(grid, G, P, z, y, x):
            continue
        above = frame_up(G, P, z, True)
        if above < 0 or not displaced(grid, tables, G, P, above, y, x):
            continue
        root = root_of(labels, frame_index(G, P, z, y, x))
        word = int64(labels[root])
        if (word & REST) != 0:
            top = (frame_z(G, P, z) + 1) << _TOP_SHIFT
            cuda.atomic.max(labels, root, u32((word & ~(_FIELD << _TOP_SHIFT)) | top))


@device
def nearer(grid, labels, G, P, owner, z, y, x):
    if z >= 0 and is_fluid(grid, G, P, z, y, x):
        return min(owner, root_of(labels, frame_index(G, P, z, y, x)))
    return owner


@cuda.jit
def lv_exits(grid, labels, lists, scratch, bricks, tables, args, G, P):
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not displaced(grid, tables, G, P, z, y, x):
            continue
        owner = int64(_NONE)
        owner = nearer(grid, labels, G, P, owner, z, y, x - 1)
        owner = nearer(grid, labels, G, P, owner, z, y, x + 1)
        owner = nearer(grid, labels, G, P, owner, z, y - 1, x)
        owner = nearer(grid, labels, G, P, owner, z, y + 1, x)
        owner = nearer(grid, labels, G, P, owner, frame_up(G, P, z, False), y, x)
        owner = nearer(grid, labels, G, P, owner, frame_up(G, P, z, True), y, x)
        if owner == _NONE:
            continue
        word = int64(labels[owner])
        zf = frame_z(G, P, z)
        if (word & REST) != 0 and zf + 1 < ((word >> _TOP_SHIFT) & _FIELD):
            labels[frame_index(G, P, z, y, x)] = owner
            cuda.atomic.min(labels, owner, u32((word & ~_FIELD) | zf))


# --- levelling: the candidates in C order -----------------------------------------------------


@device
def candidate(grid, labels, tables, G, P, z, y, x):
    i = frame_index(G, P, z, y, x)
    if not is_fluid(grid, G, P, z, y, x):
        if displaced(grid, tables, G, P, z, y, x) and labels[i] != _NONE:
            return 2
        return 0
    above = frame_up(G, P, z, True)
    if above < 0 or not displaced(grid, tables, G, P, above, y, x):
        return 0
    word = int64(labels[root_of(labels, i)])
    lowest = word & _FIELD
    if (word & REST) != 0 and lowest != _FIELD and frame_z(G, P, z) > lowest:
        return 1
    return 0


@device
def row_candidates(grid, labels, lists, scratch, bricks, tables, G, P, r, fill):
    z, y = r // G[_NY], r % G[_NY]
    rows = G[_NZ] * G[_NY]
    sources, exits, at_source, at_exit = 0, 0, 0, 0
    if fill:
        at_source = int64(scratch[ROWS_AT + r])
        at_exit = int64(scratch[CTRL_SOURCES]) + int64(scratch[ROWS_AT + rows + r])
    for bx in range(G[_NBRX]):
        if not is_listed(bricks, G, z, y, 8 * bx):
            continue
        for x in range(8 * bx, min(8 * bx + 8, G[_NX])):
            kind = candidate(grid, labels, tables, G, P, z, y, x)
            if kind == 1:
                if fill:
                    lists[at_source + sources] = frame_index(G, P, z, y, x)
                sources += 1
            elif kind == 2:
                if fill:
                    lists[at_exit + exits] = frame_index(G, P, z, y, x) | EXIT
                exits += 1
    if not fill:
        scratch[ROWS_AT + r] = sources
        scratch[ROWS_AT + rows + r] = exits


@cuda.jit
def lv_count(grid, labels, lists, scratch, bricks, tables, args, G, P):
    r = cuda.grid(1)
    rows = G[_NZ] * G[_NY]
    if r >= rows:
        return
    if scratch[CTRL_NEEDED] != 0:
        row_candidates(grid, labels, lists, scratch, bricks, tables, G, P, r, False)
    else:
        scratch[ROWS_AT + r] = 0
        scratch[ROWS_AT + rows + r] = 0


@cuda.jit
def lv_fill(grid, labels, lists, scratch, bricks, tables, args, G, P):
    r = cuda.grid(1)
    if r < G[_NZ] * G[_NY] and scratch[CTRL_NEEDED] != 0:
        row_candidates(grid, labels, lists, scratch, bricks, tables, G, P, r, True)


@device
def scan_words(scratch, sums, at, count):
    """passes.wgsl ``scan_words``, by a block of up to 256 threads."""
    lid = cuda.threadIdx.x
    lanes = cuda.blockDim.x
    per = (count + lanes - 1) // lanes
    lo = min(count, lid * per)
    hi = min(count, lo + per)
    total = 0
    for i in range(lo, hi):
        total += int64(scratch[at + i])
    sums[lid] = total
    sync()
    step = 1
    while step < lanes:
        add = 0
        if lid >= step:
            add = int64(sums[lid - step])
        sync()
        sums[lid] += add
        sync()
        step <<= 1
    running = int64(sums[lid]) - total
    for i in range(lo, hi):
        value = int64(scratch[at + i])
        scratch[at + i] = running
        running += value
    whole = int64(sums[lanes - 1])
    sync()
    return whole


@cuda.jit
def lv_scan(grid, labels, lists, scratch, bricks, tables, args, G, P):
    sums = cuda.shared.array(256, dtype=np.uint32)
    rows = G[_NZ] * G[_NY]
    sources = scan_words(scratch, sums, ROWS_AT, rows)
    exits = scan_words(scratch, sums, ROWS_AT + rows, rows)
    if cuda.threadIdx.x == 0:
        scratch[CTRL_SOURCES] = sources
        scratch[CTRL_EXITS] = exits
        indirect_args(args, ARGS_TILES, (sources + exits + RADIX_TILE - 1) // RADIX_TILE)
        indirect_args(args, ARGS_ENTRIES, (sources + exits + 63) // 64)
        indirect_args(args, ARGS_SOURCES, (sources + 63) // 64)


# --- levelling: the radix sort -----------------------------------------------------------------


@device
def candidates(scratch):
    return int64(scratch[CTRL_SOURCES]) + int64(scratch[CTRL_EXITS])


@device
def bits8(value, first):
    return 0 if first >= 32 else (value >> first) & 0xFF


@device
def body_of(labels, e):
    i = e & _INDEX
    if (e & EXIT) != 0:
        return int64(labels[i])
    return root_of(labels, i)


@device
def height_key(G, e):
    zf = (e & _INDEX) // (G[_NY] * G[_NX])
    return zf if (e & EXIT) != 0 else G[_NZ] - 1 - zf


@device
def digit(labels, G, P, e, first):
    body_at = P[_BITS_Z]
    exit_at = P[_BITS_Z] + P[_BITS_BODY]
    d = bits8(height_key(G, e), first)
    if first >= body_at:
        d |= bits8(body_of(labels, e), first - body_at)
    elif first + 8 > body_at:
        d |= body_of(labels, e) << (body_at - first)
    if first <= exit_at < first + 8:
        d |= (1 if (e & EXIT) != 0 else 0) << (exit_at - first)
    return d & 0xFF


@cuda.jit
def rx_hist(grid, labels, lists, scratch, bricks, tables, args, G, P):
    counts = cuda.shared.array(256, dtype=np.uint32)
    lid = cuda.threadIdx.x
    t = entry()
    n = candidates(scratch)
    tiles = (n + RADIX_TILE - 1) // RADIX_TILE
    if t >= tiles:
        return
    lanes = cuda.blockDim.x
    for d in range(lid, 256, lanes):
        counts[d] = 0
    sync()
    for k in range(lid, RADIX_TILE, lanes):
        at = t * RADIX_TILE + k
        if at < n:
            e = int64(lists[P[_SRC] + at])
            cuda.atomic.add(counts, digit(labels, G, P, e, P[_SHIFT]), u32(1))
    sync()
    for d in range(lid, 256, lanes):
        scratch[G[_HIST_AT] + d * tiles + t] = counts[d]


@cuda.jit
def rx_scan(grid, labels, lists, scratch, bricks, tables, args, G, P):
    sums = cuda.shared.array(256, dtype=np.uint32)
    tiles = (candidates(scratch) + RADIX_TILE - 1) // RADIX_TILE
    scan_words(scratch, sums, G[_HIST_AT], 256 * tiles)


@cuda.jit
def rx_scatter(grid, labels, lists, scratch, bricks, tables, args, G, P):
    counts = cuda.shared.array(256, dtype=np.uint32)
    lanes = cuda.shared.array(256, dtype=np.uint32)
    lid = cuda.threadIdx.x
    width = cuda.blockDim.x
    t = entry()
    n = candidates(scratch)
    tiles = (n + RADIX_TILE - 1) // RADIX_TILE
    if t >= tiles:
        return
    for d in range(lid, 256, width):
        counts[d] = scratch[G[_HIST_AT] + d * tiles + t]
    sync()
    in_tile = min(RADIX_TILE, n - t * RADIX_TILE)
    for r in range((in_tile + width - 1) // width):  # in order: a stable sort
        at = t * RADIX_TILE + r * width + lid
        e = 0
        d = _NONE
        if at < n:
            e = int64(lists[P[_SRC] + at])
            d = digit(labels, G, P, e, P[_SHIFT])
        lanes[lid] = d
        sync()
        if at < n:
            rank = 0
            for j in range(lid):
                if lanes[j] == d:
                    rank += 1
            lists[P[_DST] + int64(counts[d]) + rank] = e
        sync()
        if at < n:
            cuda.atomic.add(counts, d, u32(1))
        sync()


# --- levelling: the order within a body, and the moves -----------------------------------------


@device
def lower_bound(lists, scratch, labels, G, P, part, body, height):
    lo, hi = 0, candidates(scratch)
    while lo < hi:
        mid = (lo + hi) // 2
        m = int64(lists[P[_SRC] + mid])
        below = (m & EXIT) < part
        if (m & EXIT) == part:
            mb = body_of(labels, m)
            below = mb < body or (mb == body and height_key(G, m) < height)
        if below:
            lo = mid + 1
        else:
            hi = mid
    return lo


@device
def permute_rounds(x, mask, shift, key):
    x = ((x ^ key) * _ODD_0) & mask
    x ^= x >> shift
    x = ((x ^ (key >> 16)) * _ODD_1) & mask
    x ^= x >> shift
    return x


@device
def permute(r, n, key):
    m = 0
    while (1 << m) < n:
        m += 1
    mask = (1 << m) - 1
    shift = (m + 1) // 2
    p = permute_rounds(r, mask, shift, key)
    while p >= n:
        p = permute_rounds(p, mask, shift, key)
    return p


@cuda.jit
def lv_place(grid, labels, lists, scratch, bricks, tables, args, G, P):
    j = cuda.grid(1)
    if j >= candidates(scratch):
        return
    e = int64(lists[P[_SRC] + j])
    part = e & EXIT
    body = body_of(labels, e)
    height = height_key(G, e)
    first = lower_bound(lists, scratch, labels, G, P, part, body, height)
    end = lower_bound(lists, scratch, labels, G, P, part, body, height + 1)
    zf = (e & _INDEX) // (G[_NY] * G[_NX])
    key = _mix32(int64(scratch[CTRL_LEVEL_KEY]) ^ _mix32((zf << 1) | (1 if part != 0 else 0)))
    lists[P[_DST] + first + permute(j - first, end - first, key)] = e


@device
def partner(lists, scratch, labels, G, P, j):
    body = body_of(labels, int64(lists[P[_DST] + j]))
    k = j - lower_bound(lists, scratch, labels, G, P, 0, body, 0)
    lo = lower_bound(lists, scratch, labels, G, P, EXIT, body, 0)
    if k >= lower_bound(lists, scratch, labels, G, P, EXIT, body + 1, 0) - lo:
        return _NONE
    return int64(lists[P[_DST] + lo + k])


@cuda.jit
def lv_decide(grid, labels, lists, scratch, bricks, tables, args, G, P):
    j = cuda.grid(1)
    if j >= scratch[CTRL_SOURCES]:
        return
    s = int64(lists[P[_DST] + j])
    e = partner(lists, scratch, labels, G, P, j)
    if e == _NONE:
        return
    layer = G[_NY] * G[_NX]
    zs = (s & _INDEX) // layer
    ze = (e & _INDEX) // layer
    if zs <= ze:
        return
    scratch[CTRL_LIVE] = 1
    z, y, x = frame_cell(G, P, e & _INDEX)
    under = frame_up(G, P, z, False)
    if under >= 0 and displaced(grid, tables, G, P, under, y, x):  # an open exit: a jet
        jet = _mix32(_cell_hash(ze, y, x, int64(scratch[CTRL_LEVEL_KEY]))) & 0xFFFF
        if jet >= tables[P[_TABLE] + 8 + min(zs - ze, JET_HEAD)]:
            return
    lists[P[_DST] + j] = s | MOVE


@cuda.jit
def lv_swap(grid, labels, lists, scratch, bricks, tables, args, G, P):
    j = cuda.grid(1)
    if j >= scratch[CTRL_SOURCES]:
        return
    s = int64(lists[P[_DST] + j])
    if (s & MOVE) == 0:
        return
    za, ya, xa = frame_cell(G, P, s & _INDEX)
    zb, yb, xb = frame_cell(G, P, partner(lists, scratch, labels, G, P, j) & _INDEX)
    swap_cells(grid, za, ya, xa, zb, yb, xb)
    mark(grid, bricks, scratch, G, za, ya, xa)
    mark(grid, bricks, scratch, G, zb, yb, xb)


@cuda.jit
def lv_end(grid, labels, lists, scratch, bricks, tables, args, G, P):
    scratch[CTRL_LIVE_OF + P[_MATERIAL]] = scratch[CTRL_LIVE]


# --- sliding -------------------------------------------------------------------------------------


@device
def enters(tables, P, m):
    return tables[P[_TABLE] + m] != 0


@device
def direction(tables, P, d):
    """(dy, dx) of direction d (stored as uint32 bit patterns of int32)."""
    dy = int64(tables[P[_TABLE] + 200 + d])
    dx = int64(tables[P[_TABLE] + 208 + d])
    return (dy - (1 << 32) if dy >= 1 << 31 else dy), (dx - (1 << 32) if dx >= 1 << 31 else dx)


@device
def open_cell(grid, tables, G, P, z, y, x):
    return inside(G, z, y, x) and enters(tables, P, material(grid, z, y, x))


@device
def deeper(grid, tables, P, z, y, x, lim):
    for i in range(lim + 1):
        if i > z or not enters(tables, P, material(grid, z - i, y, x)):
            return False
    return True


@device
def move_of(grid, tables, G, P, key, z, y, x, steep, landing):
    """passes.wgsl ``move_of`` (``key``: the sliding key); ``steep`` and ``landing`` are
    scratch (8 each)."""
    t = P[_TABLE]
    best = -1
    for d in range(8):
        steep[d] = -1
        landing[d] = -1
        dy, dx = direction(tables, P, d)
        if int64(tables[t + 136 + 8 * d + tables[t + 72 + 8 * d]]) < best:
            continue
        for k in range(1, SLIDE_REACH + 1):
            cy, cx = y + k * dy, x + k * dx
            if not open_cell(grid, tables, G, P, z, cy, cx):
                break
            if enters(tables, P, material(grid, z - 1, cy, cx)):
                landing[d] = k
                break
        if landing[d] < 0:
            continue
        for j in range(SLIDE_REACH):
            k = int64(tables[t + 72 + 8 * d + j])
            ratio = int64(tables[t + 136 + 8 * d + k])
            if ratio < best:
                break
            cy, cx = y + (k + 1) * dy, x + (k + 1) * dx
            lim = int64(tables[t + 8 + 8 * d + k])
            if inside(G, z, cy, cx) and deeper(grid, tables, P, z, cy, cx, lim):
                steep[d] = ratio
                break
        best = max(best, steep[d])
    if best < 0:
        return 0
    tied = 0
    for d in range(8):
        if steep[d] == best:
            tied += 1
    pick = _cell_hash(z, y, x, key) % tied
    for d in range(8):
        if steep[d] == best:
            if pick == 0:
                return 1 + d * SLIDE_REACH + landing[d] - 1
            pick -= 1
    return 0


@cuda.jit
def sl_moves(grid, labels, lists, scratch, bricks, tables, args, G, P):
    steep = cuda.local.array(8, dtype=np.int64)
    landing = cuda.local.array(8, dtype=np.int64)
    key = int64(scratch[CTRL_SLIDE_KEY])
    b = listed_brick(scratch, G)
    if b == _NONE:
        return
    for k in range(512 // cuda.blockDim.x):
        z, y, x = brick_cell(G, b, k)
        if not inside(G, z, y, x) or material(grid, z, y, x) != P[_MATERIAL]:
            continue
        code = 0
        if z > 0 and not enters(tables, P, material(grid, z - 1, y, x)):
            beside = False
            for d in range(8):
                dy, dx = direction(tables, P, d)
                beside = beside or open_cell(grid, tables, G, P, z, y + dy, x + dx)
            if beside:
                code = move_of(grid, tables, G, P, key, z, y, x, steep, landing)
        i = (z * G[_NY] + y) * G[_NX] + x
        labels[i] = code
        if code != 0:
            lists[cuda.atomic.add(scratch, CTRL_SOURCES, u32(1))] = i


@cuda.jit
def sl_args(grid, labels, lists, scratch, bricks, tables, args, G, P):
    indirect_args(args, ARGS_SOURCES, (int64(scratch[CTRL_SOURCES]) + 63) // 64)


@device
def move_at(grid, labels, bricks, G, P, z, y, x):
    if not inside(G, z, y, x) or material(grid, z, y, x) != P[_MATERIAL]:
        return 0
    if not is_listed(bricks, G, z, y, x):
        return 0
    return int64(labels[(z * G[_NY] + y) * G[_NX] + x]) & ~WIN


@device
def target_of(tables, P, z, y, x, code):
    dy, dx = direction(tables, P, (code - 1) // SLIDE_REACH)
    k = (code - 1) % SLIDE_REACH + 1
    return z - 1, y + k * dy, x + k * dx


@device
def waits(grid, labels, bricks, G, P, z, y, x, tz, ty, tx):
    below_grain = move_at(grid, labels, bricks, G, P, z - 1, y, x)
    return below_grain != 0 or move_at(grid, labels, bricks, G, P, tz - 1, ty, tx) != 0


@device
def listed_grain(lists, scratch, G):
    g = cuda.grid(1)
    if g >= scratch[CTRL_SOURCES]:
        return -1, 0, 0
    i = int64(lists[g])
    return i // (G[_NY] * G[_NX]), (i // G[_NX]) % G[_NY], i % G[_NX]


@cuda.jit
def sl_resolve(grid, labels, lists, scratch, bricks, tables, args, G, P):
    z, y, x = listed_grain(lists, scratch, G)
    if z < 0:
        return
    tz, ty, tx = target_of(tables, P, z, y, x, move_at(grid, labels, bricks, G, P, z, y, x))
    if waits(grid, labels, bricks, G, P, z, y, x, tz, ty, tx):
        return
    key = int64(scratch[CTRL_SLIDE_KEY])
    mine = _cell_hash(z, y, x, key)
    index = (z * G[_NY] + y) * G[_NX] + x
    for d in range(8):
        dy, dx = direction(tables, P, d)
        for reach in range(1, SLIDE_REACH + 1):
            gy, gx = ty - reach * dy, tx - reach * dx
            aims = 1 + d * SLIDE_REACH + reach - 1
            if gy == y and gx == x:
                continue
            if move_at(grid, labels, bricks, G, P, z, gy, gx) != aims:
                continue
            if waits(grid, labels, bricks, G, P, z, gy, gx, tz, ty, tx):
                continue
            theirs = _cell_hash(z, gy, gx, key)
            other = (z * G[_NY] + gy) * G[_NX] + gx
            if theirs < mine or (theirs == mine and other < index):
                return
    cuda.atomic.or_(labels, index, u32(WIN))


@cuda.jit
def sl_swap(grid, labels, lists, scratch, bricks, tables, args, G, P):
    z, y, x = listed_grain(lists, scratch, G)
    if z < 0:
        return
    word = int64(labels[(z * G[_NY] + y) * G[_NX] + x])
    if (word & WIN) != 0:
        tz, ty, tx = target_of(tables, P, z, y, x, word & ~WIN)
        swap_cells(grid, z, y, x, tz, ty, tx)
        mark(grid, bricks, scratch, G, z, y, x)
        mark(grid, bricks, scratch, G, tz, ty, tx)
    else:  # passes.wgsl keep_awake: the next pass looks at the grain that waited again
        b = brick_of(G, z, y, x)
        cuda.atomic.and_(bricks, b, u32(_CALM_CLEARED))
        cuda.atomic.or_(bricks, b, u32(AWAKE))


_KERNELS = {name: globals()[name] for name in (
    "pass_start", "begin", "list", "list_args", "lv_init", "lv_union", "lv_compress", "lv_rest",
    "lv_top", "lv_exits", "lv_count", "lv_scan", "lv_fill", "rx_hist", "rx_scan", "rx_scatter",
    "lv_place", "lv_decide", "lv_swap", "lv_end", "sl_moves", "sl_args", "sl_resolve", "sl_swap",
)}  # fmt: skip
#: Kernels of one thread per item (a brick, a row, an entry): the program sizes them in
#: workgroups of passes.WORKGROUP; kernels of one block (the scans) or one thread; the rest
#: take a block per brick or per radix tile.
_PER_ITEM = {"list", "lv_count", "lv_fill", "lv_place", "lv_decide", "lv_swap", "sl_resolve",
             "sl_swap"}  # fmt: skip
_ONE_BLOCK = {"lv_scan", "rx_scan"}
_ONE_THREAD = {"pass_start", "begin", "list_args", "lv_end", "sl_args"}


class CudaPasses:
    """The buffers of the passes for one cuda grid, and the program that runs them."""

    def __init__(self, rules, shape, grid, traffic, threads: int = passes.WORKGROUP) -> None:
        """``threads`` per block (a divisor of 64; 256 for the scans where it is 64; a kernel of
        one thread per item takes as many blocks more as make its workgroups of 64): the
        simulator runs a Python thread per CUDA thread, so its tests take one (and no threads
        of one block then race on its plain reads and writes, nor on its atomics, which the
        simulator locks per kind of operation, not per word)."""
        layout = Layout(tuple(int(n) for n in shape))
        padded = padded_shape(shape)
        self._grid = grid
        self._traffic = traffic
        table, _ = passes.tables(rules)
        self._buffers = [
            cuda.to_device(np.zeros(n, np.uint32))
            for n in (layout.labels, layout.lists, layout.scratch, layout.bricks)
        ]
        self._buffers.append(cuda.to_device(table))
        self._args = cuda.to_device(np.zeros(ARGS_WORDS, np.uint32))
        words = layout.grid_words(padded[2] // 4, padded[1], rules.radix)
        self._sizes = tuple(int(w) for w in words)
        self.program = passes.program(rules, shape, every_brick=True)
        # parameters as tuples: passed by value, no device buffer to fill

        def record(d):
            return tuple(int(v) for v in d.fields())

        self._start = record(START)
        self._records = [[record(d) for d in stage.dispatches] for stage in self.program]
        self._threads = threads

    def run(self, t: int, seed: int, present) -> None:
        """The pass after step ``t`` over the materials ``present``; returns when it is done."""
        labels, lists, scratch, bricks, tables = self._buffers
        scratch[CTRL_LEVEL_KEY : CTRL_LEVEL_KEY + 2].copy_to_device(passes.keys(t, seed))
        self._traffic.control += 8
        work = [(START, self._start)] + [
            (d, record)
            for stage, records in zip(self.program, self._records, strict=True)
            if stage.material in present
            for d, record in zip(stage.dispatches, records, strict=True)
        ]
        args = np.zeros(ARGS_WORDS, np.int64)
        for dispatch, record in work:
            if dispatch.indirect is None:
                blocks = dispatch.size[:2]
            else:
                blocks = tuple(int(b) for b in args[dispatch.indirect : dispatch.indirect + 2])
            if 0 in blocks:
                continue
            threads = self._threads
            if dispatch.entry in _PER_ITEM:  # no barrier: the items in blocks of `threads`
                blocks = (blocks[0] * (passes.WORKGROUP // threads), *blocks[1:])
            elif dispatch.entry in _ONE_BLOCK:
                threads = 4 * threads
            elif dispatch.entry in _ONE_THREAD:
                threads = 1
            _KERNELS[dispatch.entry][blocks, threads](
                self._grid, labels, lists, scratch, bricks, tables, self._args, self._sizes,
                record,
            )  # fmt: skip
            if dispatch.writes_args:  # CUDA launches no kernel from device memory
                args = self._args.copy_to_host().astype(np.int64)
                self._traffic.control += 4 * ARGS_WORDS
        cuda.synchronize()
