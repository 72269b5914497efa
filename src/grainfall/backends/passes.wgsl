// The levelling and sliding passes on the device, for the wgpu backend and the page: the
// passes of grainfall/backends/reference.py and sliding.py, bit for bit, as data-parallel
// kernels. grainfall/backends/passes.py says which kernel runs when (the pass program) and
// lays out the buffers; the generated constants and common.wgsl come before this file.
//
// The levelling pass of one fluid, in the fluid's frame (a gas sees the grid upside down):
//   begin, list, list_args   the work set: bricks within one brick of one that may hold the
//                            fluid; nothing to do (every later kernel is empty) when the fluid
//                            found no move at its last pass and no brick of the set changed
//   lv_init .. lv_compress   bodies: union-find over the set's cells, every link from a cell
//                            to a smaller index, so a body's root is its first cell in C order
//   lv_rest, lv_top          a root's word: ROOT, REST (the body rests), its highest source
//   lv_exits                 each exit's owner (the lowest body beside it), the lowest exit
//   lv_count .. lv_fill      sources and exits that can move, in C order, row by row
//   rx_*                     a stable radix sort of them by (exit, body, height)
//   lv_place                 each goes to its place in its body's order (a class's cells in
//                            the order of `permute`)
//   lv_decide, lv_swap       the k-th source and the k-th exit of a body swap while the source
//                            lies higher (into an open exit only when the jet passes)
// The sliding pass of one granular material, on the grid as the levelling left it:
//   begin, list, list_args   the bricks whose grains may read a brick that changed lately
//   sl_moves                 each resting grain's move (a code in `labels`); the grains with
//                            one, listed
//   sl_args, sl_resolve      per listed grain the waits and the contests: winners get WIN
//   sl_swap                  each winner swaps with its target

@group(0) @binding(BINDING_P) var<uniform> P: PassParams;
@group(0) @binding(BINDING_CELLS) var<storage, read_write> cells: array<atomic<u32>>;
// per cell (in the pass's frame): a label while a fluid levels, a move while grains slide
@group(0) @binding(BINDING_LABELS) var<storage, read_write> labels: array<atomic<u32>>;
// two lists of cells, `cells_count` words each: the candidates and the sort's other half
@group(0) @binding(BINDING_LISTS) var<storage, read_write> lists: array<u32>;
// control words (CTRL_*), per row the counts of sources and exits (ROWS_AT), the radix
// histograms (G.hist_at), the list of bricks (G.list_at)
@group(0) @binding(BINDING_SCRATCH) var<storage, read_write> scratch: array<atomic<u32>>;
@group(0) @binding(BINDING_BRICKS) var<storage, read_write> bricks: array<atomic<u32>>;
// per material of the passes its record: levelling: displaces[8], JET_ACCEPT; sliding:
// enters[8], limits[8][8], steepest distances[8][8], steepness ranks[8][8], dy[8], dx[8]
@group(0) @binding(BINDING_TABLES) var<storage, read> tables: array<u32>;
// workgroup counts of indirect dispatches, 3 words each (ARGS_*): list_args and lv_scan
// write them; no kernel dispatched from them binds this buffer
@group(0) @binding(BINDING_ARGS) var<storage, read_write> args: array<u32>;
@group(0) @binding(BINDING_G) var<uniform> G: Grid;

const NONE: u32 = 0xFFFFFFFFu;
const FIELD: u32 = 0x7FFFu;         // a height field of a root's word
const TOP_SHIFT: u32 = 15u;
const INDEX: u32 = 0x3FFFFFFFu;     // the cell of a list entry (EXIT and MOVE above it)

fn cells_count() -> u32 {
    return G.nz * G.ny * G.nx;
}

fn rows_count() -> u32 {
    return G.nz * G.ny;
}

// A cell of the grid (unpadded coordinates), and whether it lies in the grid.
struct At {
    z: u32,
    y: u32,
    x: u32,
    inside: bool,
}

fn at(z: u32, y: u32, x: u32) -> At {
    return At(z, y, x, z < G.nz && y < G.ny && x < G.nx);
}

fn flat(c: At) -> u32 {
    return (c.z * G.ny + c.y) * G.nx + c.x;
}

// The material id and the whole byte of interior cell (z, y, x).
fn cell(z: u32, y: u32, x: u32) -> u32 {
    return byte_of(atomicLoad(&cells[padded_word(z + 1u, y + 1u, x + 1u)]), (x + 1u) & 3u);
}

fn material(z: u32, y: u32, x: u32) -> u32 {
    return cell(z, y, x) & 7u;
}

// Swap the bytes of cells a and b, and their aux bytes (G.aux_at: step.wgsl): xor keeps the
// other cells of their words.
fn swap_cells(a: At, b: At) -> vec2<u32> {
    let word_a = padded_word(a.z + 1u, a.y + 1u, a.x + 1u);
    let word_b = padded_word(b.z + 1u, b.y + 1u, b.x + 1u);
    let shift_a = 8u * ((a.x + 1u) & 3u);
    let shift_b = 8u * ((b.x + 1u) & 3u);
    let va = cell(a.z, a.y, a.x);
    let vb = cell(b.z, b.y, b.x);
    let d = va ^ vb;
    atomicXor(&cells[word_a], d << shift_a);
    atomicXor(&cells[word_b], d << shift_b);
    if (G.aux_at != 0u) {
        let e = ((atomicLoad(&cells[G.aux_at + word_a]) >> shift_a)
                 ^ (atomicLoad(&cells[G.aux_at + word_b]) >> shift_b)) & 0xFFu;
        atomicXor(&cells[G.aux_at + word_a], e << shift_a);
        atomicXor(&cells[G.aux_at + word_b], e << shift_b);
    }
    return vec2<u32>(va, vb);
}

// A pass's move changed cell c, which now holds `value`: its brick is marked, changed for
// every material and may hold the value's material.
fn mark(c: At, value: u32) {
    let bits = MARKED | (0xFFu << CHANGED_SHIFT) | (1u << (HOLDS_SHIFT + (value & 7u)));
    atomicOr(&bricks[brick_of(c.z, c.y, c.x)], bits);
    atomicStore(&scratch[CTRL_MOVED], 1u);
}

// The e-th entry of a list dispatched one workgroup per entry, 65535 to a row.
fn entry(wid: vec3<u32>) -> u32 {
    return wid.y * 65535u + wid.x;
}

// The first cell of brick b (divisions are slow on some devices: once per workgroup).
fn brick_origin(b: u32) -> vec3<u32> {
    let bx = b % G.nbrx;
    let by = (b / G.nbrx) % G.nbry;
    let bz = b / (G.nbrx * G.nbry);
    return vec3<u32>(8u * bz, 8u * by, 8u * bx);
}

// The cell that invocation `lid` of a brick's workgroup handles in round k (8 cells each).
fn brick_cell(origin: vec3<u32>, lid: u32, k: u32) -> At {
    let c = lid + 64u * k;
    return at(origin.x + (c >> 6u), origin.y + ((c >> 3u) & 7u), origin.z + (c & 7u));
}

// The listed brick of workgroup `wid`, or NONE past the list's end.
fn listed_brick(wid: vec3<u32>) -> u32 {
    let e = entry(wid);
    if (e >= atomicLoad(&scratch[CTRL_LIST])) {
        return NONE;
    }
    return atomicLoad(&scratch[G.list_at + e]);
}

fn is_listed(z: u32, y: u32, x: u32) -> bool {
    return (atomicLoad(&bricks[brick_of(z, y, x)]) & LISTED) != 0u;
}

// The pass's keys, which the host wrote for it.
fn level_key() -> u32 {
    return atomicLoad(&scratch[CTRL_LEVEL_KEY]);
}

fn slide_key() -> u32 {
    return atomicLoad(&scratch[CTRL_SLIDE_KEY]);
}

fn indirect_args(at: u32, count: u32) {
    args[at] = min(count, 65535u);
    args[at + 1u] = (count + 65534u) / 65535u;
    args[at + 2u] = 1u;
}

// --- the work set of a material -----------------------------------------------------------

@compute @workgroup_size(1)
fn pass_start() {
    atomicStore(&scratch[CTRL_MOVED], 0u);
}

// Per material, before its list: the list empties; a fluid needs its pass when it found a
// move at its last pass, whatever changed.
@compute @workgroup_size(1)
fn begin() {
    atomicStore(&scratch[CTRL_LIST], 0u);
    atomicStore(&scratch[CTRL_SOURCES], 0u);
    atomicStore(&scratch[CTRL_EXITS], 0u);
    atomicStore(&scratch[CTRL_LIVE], 0u);
    atomicStore(&scratch[CTRL_NEEDED], atomicLoad(&scratch[CTRL_LIVE_OF + P.material]) | P.every_brick);
}

fn holds(bz: u32, by: u32, bx: u32) -> bool {
    let state = atomicLoad(&bricks[(bz * G.nbry + by) * G.nbrx + bx]);
    return (state & (1u << (HOLDS_SHIFT + P.material))) != 0u;
}

// Whether the brick, or one beside it in its layer of bricks, may hold a material the grains
// enter: a grain slides only past an open neighbour in its own layer.
fn open_beside(bz: u32, by: u32, bx: u32) -> bool {
    load_flags();
    for (var y = max(by, 1u) - 1u; y <= min(by + 1u, G.nbry - 1u); y++) {
        for (var x = max(bx, 1u) - 1u; x <= min(bx + 1u, G.nbrx - 1u); x++) {
            let held = atomicLoad(&bricks[(bz * G.nbry + y) * G.nbrx + x]) >> HOLDS_SHIFT;
            if ((held & flags) != 0u) {
                return true;
            }
        }
    }
    return false;
}

fn lately_changed(bz: u32, by: u32, bx: u32) -> bool {
    return (atomicLoad(&bricks[(bz * G.nbry + by) * G.nbrx + bx]) & (AWAKE | MARKED)) != 0u;
}

// Per brick: is it in the work set? A fluid's set: within one brick of a brick that may hold
// the fluid (its cells, their exits and the cells under those), and the pass is needed when
// one of them changed since the fluid's last pass. A granular material's: bricks that may hold
// it and, beside them in their layer, a material it enters, with a brick awake lately level
// with them or up to `below` bricks under, and one brick beside (what its grains read, and the
// grains whose moves make them wait, lie there).
@compute @workgroup_size(64)
fn list(@builtin(global_invocation_id) gid: vec3<u32>) {
    let b = gid.x;
    if (b >= brick_count()) {
        return;
    }
    let bx = b % G.nbrx;
    let by = (b / G.nbrx) % G.nbry;
    let bz = b / (G.nbrx * G.nbry);
    let changed = 1u << (CHANGED_SHIFT + P.material);
    let state = atomicAnd(&bricks[b], ~(LISTED | select(0u, changed, P.always == 0u)));
    var member = P.every_brick == 1u;
    if (!member && P.always == 0u) {  // a fluid
        for (var z = max(bz, 1u) - 1u; z <= min(bz + 1u, G.nbrz - 1u) && !member; z++) {
            for (var y = max(by, 1u) - 1u; y <= min(by + 1u, G.nbry - 1u) && !member; y++) {
                for (var x = max(bx, 1u) - 1u; x <= min(bx + 1u, G.nbrx - 1u) && !member; x++) {
                    member = holds(z, y, x);
                }
            }
        }
        if (member && (state & changed) != 0u) {
            atomicStore(&scratch[CTRL_NEEDED], 1u);
        }
    } else if (!member && holds(bz, by, bx) && open_beside(bz, by, bx)) {  // a granular one
        for (var z = max(bz, P.below) - P.below; z <= bz && !member; z++) {
            for (var y = max(by, 1u) - 1u; y <= min(by + 1u, G.nbry - 1u) && !member; y++) {
                for (var x = max(bx, 1u) - 1u; x <= min(bx + 1u, G.nbrx - 1u) && !member; x++) {
                    member = lately_changed(z, y, x);
                }
            }
        }
    }
    if (member) {
        atomicOr(&bricks[b], LISTED);
        let e = atomicAdd(&scratch[CTRL_LIST], 1u);
        atomicStore(&scratch[G.list_at + e], b);
    }
}

@compute @workgroup_size(1)
fn list_args() {
    var count = atomicLoad(&scratch[CTRL_LIST]);
    if (P.always == 0u && atomicLoad(&scratch[CTRL_NEEDED]) == 0u) {
        count = 0u;  // the fluid is settled and nothing beside it changed
        atomicStore(&scratch[CTRL_LIST], 0u);
    }
    indirect_args(ARGS_BRICKS, count);
}

// --- levelling: bodies ----------------------------------------------------------------------

// The fluid's frame: its layer z of the grid's layer, and back (the same map).
fn frame_z(z: u32) -> u32 {
    return select(z, G.nz - 1u - z, P.rises == 1u);
}

// The cell whose frame index is i.
fn frame_cell(i: u32) -> At {
    let layer = G.ny * G.nx;
    return at(frame_z(i / layer), (i / G.nx) % G.ny, i % G.nx);
}

fn frame_index(c: At) -> u32 {
    return (frame_z(c.z) * G.ny + c.y) * G.nx + c.x;
}

// The cell `dz` layers up from c in the fluid's frame (its `inside` false past the grid).
fn frame_up(c: At, up: bool) -> At {
    let zf = frame_z(c.z);
    if (up) {
        return at(select(frame_z(zf + 1u), G.nz, zf + 1u >= G.nz), c.y, c.x);
    }
    return at(select(frame_z(zf - 1u), G.nz, zf == 0u), c.y, c.x);
}

fn is_fluid(c: At) -> bool {
    return c.inside && material(c.z, c.y, c.x) == P.material;
}

// The fluid's (or granular material's) flags from its record: bit m, material m is displaced
// (entered). Every kernel that asks sets them first (load_flags).
var<private> flags: u32;

fn load_flags() {
    flags = 0u;
    for (var m = 0u; m < 8u; m++) {
        flags |= select(0u, 1u << m, tables[P.table + m] != 0u);
    }
}

fn displaces(m: u32) -> bool {
    return ((flags >> m) & 1u) == 1u;
}

// The root of frame cell i's tree; a root's word is its own index, or ROOT with its fields.
fn find(i0: u32) -> u32 {
    var i = i0;
    var p = atomicLoad(&labels[i]);
    while (p != i && (p & ROOT) == 0u) {
        i = p;
        p = atomicLoad(&labels[i]);
    }
    return i;
}

fn join(a0: u32, b0: u32) {
    var a = find(a0);
    var b = find(b0);
    loop {
        if (a == b) {
            return;
        }
        if (a < b) {
            let t = a;
            a = b;
            b = t;
        }
        // hang the larger root under the smaller; where it was hung elsewhere meanwhile,
        // that tree joins b too
        let old = atomicMin(&labels[a], b);
        if (old == a) {
            return;
        }
        a = find(old);
        b = find(b);
    }
}

@compute @workgroup_size(64)
fn lv_init(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (c.inside) {
            let i = frame_index(c);
            atomicStore(&labels[i], select(NONE, i, is_fluid(c)));
        }
    }
}

@compute @workgroup_size(64)
fn lv_union(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!is_fluid(c)) {
            continue;
        }
        let i = frame_index(c);
        if (c.x > 0u && is_fluid(at(c.z, c.y, c.x - 1u))) {
            join(i, i - 1u);
        }
        if (c.y > 0u && is_fluid(at(c.z, c.y - 1u, c.x))) {
            join(i, i - G.nx);
        }
        if (is_fluid(frame_up(c, false))) {
            join(i, i - G.nx * G.ny);
        }
    }
}

@compute @workgroup_size(64)
fn lv_compress(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!is_fluid(c)) {
            continue;
        }
        let i = frame_index(c);
        let root = find(i);
        if (root == i) {
            atomicStore(&labels[i], ROOT | FIELD);  // no source yet, no exit yet
        } else {
            atomicStore(&labels[i], root);
        }
    }
}

// The root of a cell of the fluid, after lv_compress.
fn root_of(i: u32) -> u32 {
    let p = atomicLoad(&labels[i]);
    return select(p, i, (p & ROOT) != 0u);
}

// Whether cell c displaces the fluid (false past the grid).
fn displaced(c: At) -> bool {
    return c.inside && displaces(material(c.z, c.y, c.x));
}

@compute @workgroup_size(64)
fn lv_rest(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    load_flags();
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!is_fluid(c)) {
            continue;
        }
        let under = frame_up(c, false);  // the floor, or neither the fluid nor displaced
        if (!under.inside || !(is_fluid(under) || displaced(under))) {
            atomicOr(&labels[root_of(frame_index(c))], REST);
        }
    }
}

// A resting body's highest source (a cell under a displaced one), as height + 1 in the
// root's word: only that field changes while this runs, so a max over whole words is a max
// over it.
@compute @workgroup_size(64)
fn lv_top(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    load_flags();
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!is_fluid(c) || !displaced(frame_up(c, true))) {
            continue;
        }
        let root = root_of(frame_index(c));
        let word = atomicLoad(&labels[root]);
        if ((word & REST) != 0u) {
            let top = (frame_z(c.z) + 1u) << TOP_SHIFT;
            atomicMax(&labels[root], (word & ~(FIELD << TOP_SHIFT)) | top);
        }
    }
}

// The body a displaced cell is an exit of: the lowest-numbered body beside it (NONE: none).
fn owner_of(c: At) -> u32 {
    var owner = NONE;
    let beside = array<At, 6>(
        at(c.z, c.y, c.x - 1u), at(c.z, c.y, c.x + 1u), at(c.z, c.y - 1u, c.x),
        at(c.z, c.y + 1u, c.x), frame_up(c, false), frame_up(c, true),
    );  // (u32 wraps past 0: outside)
    for (var n = 0u; n < 6u; n++) {
        if (is_fluid(beside[n])) {
            owner = min(owner, root_of(frame_index(beside[n])));
        }
    }
    return owner;
}

// The exits that can take a source: those of a resting body below its highest source. The
// exit's label names its owner; the owner's word keeps its lowest exit (only that field
// changes while this runs).
@compute @workgroup_size(64)
fn lv_exits(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    load_flags();
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!displaced(c)) {
            continue;
        }
        let owner = owner_of(c);
        if (owner == NONE) {
            continue;
        }
        let word = atomicLoad(&labels[owner]);
        let zf = frame_z(c.z);
        if ((word & REST) != 0u && zf + 1u < ((word >> TOP_SHIFT) & FIELD)) {
            atomicStore(&labels[frame_index(c)], owner);
            atomicMin(&labels[owner], (word & ~FIELD) | zf);
        }
    }
}

// --- levelling: the candidates in C order ------------------------------------------------

// What cell c of a listed brick is: 1 a source that can move (of a resting body, under a
// displaced cell, above the body's lowest exit), 2 an exit that can, 0 neither.
fn candidate(c: At) -> u32 {
    let i = frame_index(c);
    if (!is_fluid(c)) {
        return select(0u, 2u, displaced(c) && atomicLoad(&labels[i]) != NONE);
    }
    if (!displaced(frame_up(c, true))) {
        return 0u;
    }
    let word = atomicLoad(&labels[root_of(i)]);
    let lowest = word & FIELD;
    return select(0u, 1u, (word & REST) != 0u && lowest != FIELD && frame_z(c.z) > lowest);
}

// Per row of the grid: count (lv_count) or write (lv_fill) its candidates in the listed
// bricks along it, in C order: sources in the list's first part, exits after them.
fn row_candidates(r: u32, fill: bool) {
    let z = r / G.ny;
    let y = r % G.ny;
    var sources = 0u;
    var exits = 0u;
    var at_source = 0u;
    var at_exit = 0u;
    if (fill) {
        at_source = atomicLoad(&scratch[ROWS_AT + r]);
        at_exit = atomicLoad(&scratch[CTRL_SOURCES]) + atomicLoad(&scratch[ROWS_AT + rows_count() + r]);
    }
    for (var bx = 0u; bx < G.nbrx; bx++) {
        if (!is_listed(z, y, 8u * bx)) {
            continue;
        }
        for (var x = 8u * bx; x < min(8u * bx + 8u, G.nx); x++) {
            let c = at(z, y, x);
            let kind = candidate(c);
            if (kind == 1u) {
                if (fill) {
                    lists[at_source + sources] = frame_index(c);
                }
                sources++;
            } else if (kind == 2u) {
                if (fill) {
                    lists[at_exit + exits] = frame_index(c) | EXIT;
                }
                exits++;
            }
        }
    }
    if (!fill) {
        atomicStore(&scratch[ROWS_AT + r], sources);
        atomicStore(&scratch[ROWS_AT + rows_count() + r], exits);
    }
}

@compute @workgroup_size(64)
fn lv_count(@builtin(global_invocation_id) gid: vec3<u32>) {
    load_flags();
    if (gid.x >= rows_count()) {
        return;
    }
    if (atomicLoad(&scratch[CTRL_NEEDED]) != 0u) {
        row_candidates(gid.x, false);
    } else {  // lv_scan sums these
        atomicStore(&scratch[ROWS_AT + gid.x], 0u);
        atomicStore(&scratch[ROWS_AT + rows_count() + gid.x], 0u);
    }
}

@compute @workgroup_size(64)
fn lv_fill(@builtin(global_invocation_id) gid: vec3<u32>) {
    load_flags();
    if (gid.x < rows_count() && atomicLoad(&scratch[CTRL_NEEDED]) != 0u) {
        row_candidates(gid.x, true);
    }
}

var<workgroup> sums: array<u32, 256>;

// An exclusive scan of `count` words of `scratch` from `at`, by one workgroup of 256; returns
// their total to every invocation.
fn scan_words(at: u32, count: u32, lid: u32) -> u32 {
    let per = (count + 255u) / 256u;
    let lo = min(count, lid * per);
    let hi = min(count, lo + per);
    var total = 0u;
    for (var i = lo; i < hi; i++) {
        total += atomicLoad(&scratch[at + i]);
    }
    sums[lid] = total;
    workgroupBarrier();
    for (var step = 1u; step < 256u; step <<= 1u) {  // Hillis-Steele, inclusive
        var add = 0u;
        if (lid >= step) {
            add = sums[lid - step];
        }
        workgroupBarrier();
        sums[lid] += add;
        workgroupBarrier();
    }
    var running = sums[lid] - total;
    for (var i = lo; i < hi; i++) {
        let value = atomicLoad(&scratch[at + i]);
        atomicStore(&scratch[at + i], running);
        running += value;
    }
    let all = sums[255];
    workgroupBarrier();
    return all;
}

// The rows' offsets, the totals, and the sizes of the dispatches over the candidates.
@compute @workgroup_size(256)
fn lv_scan(@builtin(local_invocation_index) lid: u32) {
    let sources = scan_words(ROWS_AT, rows_count(), lid);
    let exits = scan_words(ROWS_AT + rows_count(), rows_count(), lid);
    if (lid == 0u) {
        atomicStore(&scratch[CTRL_SOURCES], sources);
        atomicStore(&scratch[CTRL_EXITS], exits);
        indirect_args(ARGS_TILES, (sources + exits + RADIX_TILE - 1u) / RADIX_TILE);
        indirect_args(ARGS_ENTRIES, (sources + exits + 63u) / 64u);
        indirect_args(ARGS_SOURCES, (sources + 63u) / 64u);
    }
}

// --- levelling: the radix sort ---------------------------------------------------------------

fn candidates() -> u32 {
    return atomicLoad(&scratch[CTRL_SOURCES]) + atomicLoad(&scratch[CTRL_EXITS]);
}

// Bits first .. first + 7 of value.
fn bits8(value: u32, first: u32) -> u32 {
    return select((value >> min(first, 31u)) & 0xFFu, 0u, first >= 32u);
}

// The body of list entry e: a source's root, an exit's owner.
fn body_of(e: u32) -> u32 {
    let i = e & INDEX;
    if ((e & EXIT) != 0u) {
        return atomicLoad(&labels[i]);
    }
    return root_of(i);
}

// The place of a height in its body's order: highest first for sources, lowest for exits.
fn height_key(e: u32) -> u32 {
    let zf = (e & INDEX) / (G.ny * G.nx);
    return select(G.nz - 1u - zf, zf, (e & EXIT) != 0u);
}

// Key bits first .. first + 7 of entry e; its key is its height key, then its body from bit
// P.bits_z, then EXIT from bit P.bits_z + P.bits_body.
fn digit(e: u32, first: u32) -> u32 {
    let body_at = P.bits_z;
    let exit_at = P.bits_z + P.bits_body;
    var d = bits8(height_key(e), first);
    if (first >= body_at) {
        d |= bits8(body_of(e), first - body_at);
    } else if (first + 8u > body_at) {
        d |= body_of(e) << (body_at - first);
    }
    if (first <= exit_at && exit_at < first + 8u) {
        d |= select(0u, 1u, (e & EXIT) != 0u) << (exit_at - first);
    }
    return d & 0xFFu;
}

var<workgroup> counts: array<atomic<u32>, 256>;
var<workgroup> lanes: array<u32, 64>;
var<workgroup> shared_count: u32;

// The candidates' count, read so that the whole workgroup sees one value (barriers may then
// follow a branch on it).
fn uniform_candidates(lid: u32) -> u32 {
    if (lid == 0u) {
        shared_count = candidates();
    }
    return workgroupUniformLoad(&shared_count);
}

// Per tile of RADIX_TILE entries, how many have each digit: at G.hist_at + digit * tiles + t.
@compute @workgroup_size(64)
fn rx_hist(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = entry(wid);
    let n = uniform_candidates(lid);
    let tiles = (n + RADIX_TILE - 1u) / RADIX_TILE;
    if (t >= tiles) {
        return;
    }
    for (var d = lid; d < 256u; d += 64u) {
        atomicStore(&counts[d], 0u);
    }
    workgroupBarrier();
    for (var k = lid; k < RADIX_TILE; k += 64u) {
        let at = t * RADIX_TILE + k;
        if (at < n) {
            atomicAdd(&counts[digit(lists[P.src + at], P.shift)], 1u);
        }
    }
    workgroupBarrier();
    for (var d = lid; d < 256u; d += 64u) {
        atomicStore(&scratch[G.hist_at + d * tiles + t], atomicLoad(&counts[d]));
    }
}

@compute @workgroup_size(256)
fn rx_scan(@builtin(local_invocation_index) lid: u32) {
    let tiles = (uniform_candidates(lid) + RADIX_TILE - 1u) / RADIX_TILE;
    scan_words(G.hist_at, 256u * tiles, lid);
}

// Each entry to its place: the digit's start in this tile, then its rank among the entries of
// the same digit before it in the tile (64 at a time, in order: a stable sort).
@compute @workgroup_size(64)
fn rx_scatter(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let t = entry(wid);
    let n = uniform_candidates(lid);
    let tiles = (n + RADIX_TILE - 1u) / RADIX_TILE;
    if (t >= tiles) {
        return;
    }
    for (var d = lid; d < 256u; d += 64u) {
        atomicStore(&counts[d], atomicLoad(&scratch[G.hist_at + d * tiles + t]));
    }
    workgroupBarrier();
    for (var round = 0u; round < RADIX_TILE / 64u; round++) {
        let at = t * RADIX_TILE + round * 64u + lid;
        var e = 0u;
        var d = NONE;
        if (at < n) {
            e = lists[P.src + at];
            d = digit(e, P.shift);
        }
        lanes[lid] = d;
        workgroupBarrier();
        if (at < n) {
            var rank = 0u;
            for (var j = 0u; j < lid; j++) {
                rank += select(0u, 1u, lanes[j] == d);
            }
            lists[P.dst + atomicLoad(&counts[d]) + rank] = e;
        }
        workgroupBarrier();
        if (at < n) {
            atomicAdd(&counts[d], 1u);
        }
        workgroupBarrier();
    }
}

// --- levelling: the order within a body, and the moves ----------------------------------------

// The first entry of the sorted list (at P.src) whose key is not below (part, body, height
// key): part 0 the sources, EXIT the exits.
fn lower_bound(part: u32, body: u32, height: u32) -> u32 {
    var lo = 0u;
    var hi = candidates();
    while (lo < hi) {
        let mid = (lo + hi) / 2u;
        let m = lists[P.src + mid];
        var below = (m & EXIT) < part;
        if ((m & EXIT) == part) {
            let mb = body_of(m);
            below = mb < body || (mb == body && height_key(m) < height);
        }
        if (below) {
            lo = mid + 1u;
        } else {
            hi = mid;
        }
    }
    return lo;
}

fn permute_rounds(x0: u32, mask: u32, shift: u32, key: u32) -> u32 {
    var x = ((x0 ^ key) * PERMUTE_ODD_0) & mask;
    x ^= x >> shift;
    x = ((x ^ (key >> 16u)) * PERMUTE_ODD_1) & mask;
    x ^= x >> shift;
    return x;
}

// grainfall.core.permute
fn permute(r: u32, n: u32, key: u32) -> u32 {
    var m = 0u;
    while (m < 32u && (1u << m) < n) {
        m++;
    }
    var mask = NONE;
    if (m < 32u) {
        mask = (1u << m) - 1u;
    }
    let shift = (m + 1u) / 2u;
    var p = permute_rounds(r, mask, shift, key);
    while (p >= n) {
        p = permute_rounds(p, mask, shift, key);
    }
    return p;
}

// grainfall.core.class_key
fn class_key(key: u32, z: u32, exits: u32) -> u32 {
    return mix32(key ^ mix32((z << 1u) | exits));
}

// Sorted entry j (at P.src) goes to its place in its body's order (at P.dst): the body's
// classes in height order, and within one its entries, numbered in C order, shuffled.
@compute @workgroup_size(64)
fn lv_place(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= candidates()) {
        return;
    }
    let e = lists[P.src + j];
    let part = e & EXIT;
    let body = body_of(e);
    let height = height_key(e);
    let first = lower_bound(part, body, height);
    let end = lower_bound(part, body, height + 1u);
    let k = class_key(level_key(), (e & INDEX) / (G.ny * G.nx), select(0u, 1u, part != 0u));
    lists[P.dst + first + permute(j - first, end - first, k)] = e;
}

// The exit paired with the source at place j (at P.dst), or NONE: the k-th exit of the body
// of its k-th source.
fn partner(j: u32) -> u32 {
    let body = body_of(lists[P.dst + j]);
    let k = j - lower_bound(0u, body, 0u);
    let lo = lower_bound(EXIT, body, 0u);
    if (k >= lower_bound(EXIT, body + 1u, 0u) - lo) {
        return NONE;
    }
    return lists[P.dst + lo + k];
}

// Per source place: does its pair move? (decided on the grid as the pass found it)
@compute @workgroup_size(64)
fn lv_decide(@builtin(global_invocation_id) gid: vec3<u32>) {
    load_flags();
    let j = gid.x;
    if (j >= atomicLoad(&scratch[CTRL_SOURCES])) {
        return;
    }
    let s = lists[P.dst + j];
    let e = partner(j);
    if (e == NONE) {
        return;
    }
    let layer = G.ny * G.nx;
    let zs = (s & INDEX) / layer;
    let ze = (e & INDEX) / layer;
    if (zs <= ze) {
        return;
    }
    atomicStore(&scratch[CTRL_LIVE], 1u);
    let exit = frame_cell(e & INDEX);
    if (displaced(frame_up(exit, false))) {  // an open exit: a jet, when its hash passes
        let jet = mix32(cell_hash(ze, exit.y, exit.x, level_key())) & 0xFFFFu;
        if (jet >= tables[P.table + 8u + min(zs - ze, JET_HEAD)]) {
            return;
        }
    }
    lists[P.dst + j] = s | MOVE;
}

@compute @workgroup_size(64)
fn lv_swap(@builtin(global_invocation_id) gid: vec3<u32>) {
    let j = gid.x;
    if (j >= atomicLoad(&scratch[CTRL_SOURCES])) {
        return;
    }
    let s = lists[P.dst + j];
    if ((s & MOVE) == 0u) {
        return;
    }
    let a = frame_cell(s & INDEX);
    let b = frame_cell(partner(j) & INDEX);
    let values = swap_cells(a, b);
    mark(a, values.y);
    mark(b, values.x);
}

@compute @workgroup_size(1)
fn lv_end() {
    atomicStore(&scratch[CTRL_LIVE_OF + P.material], atomicLoad(&scratch[CTRL_LIVE]));
}

// --- sliding ----------------------------------------------------------------------------------

fn enters(m: u32) -> bool {
    return ((flags >> m) & 1u) == 1u;
}

fn limit(d: u32, j: u32) -> u32 {
    return tables[P.table + 8u + 8u * d + j];
}

// The distance - 1 toward direction d that is the j-th steepest of its reach.
fn steepest(d: u32, j: u32) -> u32 {
    return tables[P.table + 72u + 8u * d + j];
}

// The rank of (limit + 1) / (distance |d|) toward d at distance j + 1 among every such ratio
// (equal ratios, equal ranks): the pass compares slopes by these.
fn steepness(d: u32, j: u32) -> i32 {
    return i32(tables[P.table + 136u + 8u * d + j]);
}

// The cell k columns from (z, y, x) toward direction d (`inside` false past the grid).
fn toward(z: u32, y: u32, x: u32, d: u32, k: i32) -> At {
    return at(z, u32(i32(y) + k * SLIDE_DY[d]), u32(i32(x) + k * SLIDE_DX[d]));
}

fn open(c: At) -> bool {
    return c.inside && enters(material(c.z, c.y, c.x));
}

// Whether column (c.y, c.x) is open from layer c.z down through more than `lim` cells.
fn deeper(c: At, lim: u32) -> bool {
    for (var i = 0u; i <= lim; i++) {
        if (i > c.z || !enters(material(c.z - i, c.y, c.x))) {
            return false;
        }
    }
    return true;
}

// grainfall.backends.sliding._move_of for the resting grain c: its move, coded
// 1 + d * SLIDE_REACH + landing - 1, or 0 where it does not move.
fn move_of(c: At) -> u32 {
    var steep: array<i32, 8>;
    var landing: array<i32, 8>;
    var best = -1;
    for (var d = 0u; d < 8u; d++) {
        steep[d] = -1;
        landing[d] = -1;
        if (steepness(d, steepest(d, 0u)) < best) {
            continue;  // not even its steepest distance ties the best direction so far
        }
        for (var k = 1; k <= i32(SLIDE_REACH); k++) {  // where it would land, first
            let beside = toward(c.z, c.y, c.x, d, k);
            if (!open(beside)) {
                break;
            }
            if (enters(material(c.z - 1u, beside.y, beside.x))) {
                landing[d] = k;
                break;
            }
        }
        if (landing[d] < 0) {
            continue;
        }
        for (var j = 0u; j < SLIDE_REACH; j++) {  // the steepest unstable distance
            let k = steepest(d, j);
            let ratio = steepness(d, k);
            if (ratio < best) {
                break;
            }
            let column = toward(c.z, c.y, c.x, d, i32(k) + 1);
            if (column.inside && deeper(column, limit(d, k))) {
                steep[d] = ratio;
                break;
            }
        }
        best = max(best, steep[d]);
    }
    if (best < 0) {
        return 0u;
    }
    var tied = 0u;
    for (var d = 0u; d < 8u; d++) {
        tied += select(0u, 1u, steep[d] == best);
    }
    var pick = cell_hash(c.z, c.y, c.x, slide_key()) % tied;
    for (var d = 0u; d < 8u; d++) {
        if (steep[d] == best) {
            if (pick == 0u) {
                return 1u + d * SLIDE_REACH + u32(landing[d]) - 1u;
            }
            pick--;
        }
    }
    return 0u;
}

fn is_grain(c: At) -> bool {
    return c.inside && material(c.z, c.y, c.x) == P.material;
}

// Per grain of a listed brick: its move (a resting grain with an open neighbour), else 0 (only
// grains' labels are read); the grains with a move are listed.
@compute @workgroup_size(64)
fn sl_moves(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    load_flags();
    let b = listed_brick(wid);
    if (b == NONE) {
        return;
    }
    let origin = brick_origin(b);
    for (var k = 0u; k < 8u; k++) {
        let c = brick_cell(origin, lid, k);
        if (!is_grain(c)) {
            continue;
        }
        var code = 0u;
        if (c.z > 0u && !enters(material(c.z - 1u, c.y, c.x))) {  // resting
            var beside = false;  // a grain slides only past an open neighbour
            for (var d = 0u; d < 8u && !beside; d++) {
                beside = open(toward(c.z, c.y, c.x, d, 1));
            }
            if (beside) {
                code = move_of(c);
            }
        }
        atomicStore(&labels[flat(c)], code);
        if (code != 0u) {
            lists[atomicAdd(&scratch[CTRL_SOURCES], 1u)] = flat(c);
        }
    }
}

@compute @workgroup_size(1)
fn sl_args() {
    indirect_args(ARGS_SOURCES, (atomicLoad(&scratch[CTRL_SOURCES]) + 63u) / 64u);
}

// The listed grain of invocation gid (its `inside` false past the list).
fn listed_grain(gid: vec3<u32>) -> At {
    if (gid.x >= atomicLoad(&scratch[CTRL_SOURCES])) {
        return at(G.nz, 0u, 0u);
    }
    let i = lists[gid.x];
    return at(i / (G.ny * G.nx), (i / G.nx) % G.ny, i % G.nx);
}

// The move of cell c (0: none); only grains of listed bricks have one.
fn move_at(c: At) -> u32 {
    if (!is_grain(c) || !is_listed(c.z, c.y, c.x)) {
        return 0u;
    }
    return atomicLoad(&labels[flat(c)]) & ~WIN;
}

fn target_of(c: At, code: u32) -> At {
    return toward(c.z - 1u, c.y, c.x, (code - 1u) / SLIDE_REACH, i32((code - 1u) % SLIDE_REACH) + 1);
}

// A move waits when its grain, or its target, rests on a grain that would move too.
fn waits(c: At, aim: At) -> bool {
    return move_at(at(c.z - 1u, c.y, c.x)) != 0u || move_at(at(aim.z - 1u, aim.y, aim.x)) != 0u;
}

// Per listed grain whose move does not wait: whether it wins its target against the grains
// of its layer that would move there (the lowest hash, then the first in C order, wins).
@compute @workgroup_size(64)
fn sl_resolve(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = listed_grain(gid);
    if (!c.inside) {
        return;
    }
    let aim = target_of(c, move_at(c));
    if (waits(c, aim)) {
        return;
    }
    let mine = cell_hash(c.z, c.y, c.x, slide_key());
    for (var d = 0u; d < 8u; d++) {
        for (var reach = 1; reach <= i32(SLIDE_REACH); reach++) {
            let other = toward(c.z, aim.y, aim.x, d, -reach);
            let aims = 1u + d * SLIDE_REACH + u32(reach) - 1u;
            if ((other.y == c.y && other.x == c.x) || move_at(other) != aims || waits(other, aim)) {
                continue;
            }
            let theirs = cell_hash(other.z, other.y, other.x, slide_key());
            if (theirs < mine || (theirs == mine && flat(other) < flat(c))) {
                return;
            }
        }
    }
    atomicOr(&labels[flat(c)], WIN);
}

@compute @workgroup_size(64)
fn sl_swap(@builtin(global_invocation_id) gid: vec3<u32>) {
    let c = listed_grain(gid);
    if (!c.inside) {
        return;
    }
    let word = atomicLoad(&labels[flat(c)]);
    if ((word & WIN) != 0u) {
        let aim = target_of(c, word & ~WIN);
        let values = swap_cells(c, aim);
        mark(c, values.y);
        mark(aim, values.x);
    } else {
        keep_awake(c);
    }
}

// A grain that would slide but waits keeps its brick awake, its calm steps reset (not marked
// changed: none of its cells did), so that the next pass looks at it again: only the lowest
// grain of a sliding stack moves, and the stack above it may rest unchanged for longer than
// a brick stays awake (grainfall.backends.sliding.fast_slide).
fn keep_awake(c: At) {
    let b = brick_of(c.z, c.y, c.x);
    atomicAnd(&bricks[b], ~(CALM_MASK << CALM_SHIFT));
    atomicOr(&bricks[b], AWAKE);
}
