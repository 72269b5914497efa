// One step of the block automaton for the wgpu backend and the page; the same algorithm as
// grainfall/backends/reference.py, bit for bit (after the generated constants and
// common.wgsl: grainfall/backends/shaders.py assembles it).
//
// One invocation handles the (one or two) blocks whose first cell lies in word w of one
// block row. With odd block origins a block straddles two words, so such a step runs as two
// dispatches, even words then odd words: invocations running together never share a word.
// With even origins no block straddles, and one dispatch covers every word.
// A grid larger than one storage binding is cut into slabs of whole layers; a slab also
// holds a copy of the next slab's first layer, which the host refreshes around each step.
//
// Sparse stepping (one slab only) tracks the grid in bricks of 8^3 cells, as the cpu backend
// does (grainfall/backends/cpu.py, _run_sparse): an invocation whose cells lie only in
// sleeping bricks returns at once, and one that changes a block marks the bricks of its
// cells. After each step, `settle` wakes the marked bricks, lets an awake brick that stayed
// unmarked for CALM_STEPS steps fall asleep when every block of every offset that meets it
// is quiet; `plan` lists, per row of bricks, the span of bricks the next step must step, and
// `finish` sizes the next step's dispatches (a workgroup per entry), so a settled grid
// dispatches nothing.
//
// With aux bytes (momentum or heat: G.aux_at > 0) each cell's aux byte lies in the same
// buffer from word G.aux_at, laid out as the cells, and a block step moves the bytes with
// their cells (the pipeline sets WITH_AUX). With momentum (WITH_FALLS) a block step falls
// first (`age_falls`, the reference's _fall), and a brick whose movers keep a fall stays
// awake; without it the compiler drops the fall's code (a grid without momentum steps as fast
// as before there was any). With heat (WITH_HEAT; consts from CONSTS_HEAT) a block step ends
// with `conduct`, the reference's _conduct, and a brick near a flow of heat stays awake.
// With reactions (consts from CONSTS_REACTIONS) the pipeline sets WITH_REACTIONS: after its
// move a block looks at one pair of its touching cells, which may turn into a reaction's
// products (the reference's _react).

@group(0) @binding(BINDING_P) var<uniform> P: Params;
@group(0) @binding(BINDING_CELLS) var<storage, read_write> cells: array<u32>;
@group(0) @binding(BINDING_TABLE) var<storage, read> table: array<u32>;
// shaders.step_consts: the symmetries, the base-radix weights, momentum's movers and sinks
@group(0) @binding(BINDING_CONSTS) var<storage, read> consts: array<u32>;

// [0, nb): per brick, its state word (grainfall/backends/bricks.py: AWAKE, MARKED, the calm
// steps, what changed and what it may hold); nb: the length of the list being made;
// nb + 1 .. nb + 6: the first brick (z, y, x) and the brick counts of a box for `wake`;
// nb + 7 ..: the list, 2 words an entry.
@group(0) @binding(BINDING_BRICKS) var<storage, read_write> bricks: array<atomic<u32>>;
// [0, 3): workgroup counts of the next step's dispatches; 3: the length of its list.
@group(0) @binding(BINDING_CONTROL) var<storage, read> control: array<u32>;
@group(0) @binding(BINDING_QUIET) var<storage, read> quiet: array<u32>;  // bit i: Rules.quiet[i]
@group(0) @binding(BINDING_CONTROL_OUT) var<storage, read_write> control_out: array<u32>;
@group(0) @binding(BINDING_G) var<uniform> G: Grid;

override WITH_AUX: bool = false;
override WITH_FALLS: bool = false;
override WITH_REACTIONS: bool = false;
override WITH_HEAT: bool = false;

const NONE: u32 = 0xFFFFFFFFu;
const REPEAT: u32 = 0x01010101u;
const KEPT: u32 = ~((1u << CHANGED_SHIFT) - 1u);  // what changed, what it may hold
const CHANGED_ALL: u32 = 0xFFu << CHANGED_SHIFT;

// the bricks of interior cells lo .. lo + 1 along an axis of n cells
fn brick_span(lo: i32, n: u32) -> vec2<u32> {
    let a = min(u32(max(lo, 0)), n - 1u);
    let b = min(u32(lo + 1), n - 1u);
    return vec2<u32>(a >> BRICK_SHIFT, b >> BRICK_SHIFT);
}

@compute @workgroup_size(64)
fn step(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x < P.words_per_pass) {
        step_word(P.stride * gid.x + P.parity, gid.y, gid.z);
    }
}

@compute @workgroup_size(64)
fn step_sparse(
    @builtin(workgroup_id) wid: vec3<u32>,
    @builtin(local_invocation_index) lid: u32,
) {
    // one workgroup per entry of the list that `plan` made: a row of bricks (bz, by) and the
    // bricks bx0 ..= bx1 in it whose blocks need stepping; a brick's blocks are those whose
    // upper corner cell lies in it (the last brick along an axis also takes the rest)
    let nb = brick_count();
    let e = wid.y * 65535u + wid.x;
    if (e >= control[3]) {
        return;
    }
    let row = atomicLoad(&bricks[nb + 7u + 2u * e]);
    let span = atomicLoad(&bricks[nb + 8u + 2u * e]);
    let bz = row / G.nbry;
    let by = row % G.nbry;
    let bx0 = span & 0xFFFFu;
    let bx1 = span >> 16u;
    var jz_end = 4u * bz + 4u;
    if (bz == G.nbrz - 1u) {
        jz_end = P.nbz;
    }
    var jy_end = 4u * by + 4u;
    if (by == G.nbry - 1u) {
        jy_end = P.nby;
    }
    var w_end = 2u * bx1 + 2u;
    if (bx1 == G.nbrx - 1u) {
        w_end = P.words_per_row;
    }
    let w_first = 2u * bx0 + P.parity;  // stride 2: every other word, from the parity
    let n_w = (w_end - w_first + P.stride - 1u) / P.stride;
    let n_y = jy_end - 4u * by;
    let count = (jz_end - 4u * bz) * n_y * n_w;
    for (var k = lid; k < count; k += 64u) {
        let w = w_first + P.stride * (k % n_w);
        step_word(w, 4u * by + (k / n_w) % n_y, 4u * bz + k / (n_w * n_y));
    }
}

// The blocks whose first cell lies in word w of block row jy of block layer gz of the slab.
fn step_word(w: u32, jy: u32, gz: u32) {
    if (jy >= P.nby || gz >= P.nbz || w >= P.words_per_row) {
        return;
    }
    let jz = P.jz_first + gz;
    // the bricks of this invocation's cells: interior z 2 jz - oz and the next, y alike, and
    // x from 4 w + (1 - ox) - 1 to 3 cells on
    var span_z = vec2<u32>(0u, 0u);
    var span_y = vec2<u32>(0u, 0u);
    var span_x = vec2<u32>(0u, 0u);
    if (P.sparse == 1u) {
        span_z = brick_span(2 * i32(jz) - i32(P.oz), G.nz);
        span_y = brick_span(2 * i32(jy) - i32(P.oy), G.ny);
        let x_lo = i32(4u * w) - i32(P.ox);
        span_x = vec2<u32>(brick_span(x_lo, G.nx).x, brick_span(x_lo + 2, G.nx).y);
        var awake = false;
        for (var bz = span_z.x; bz <= span_z.y; bz++) {
            for (var by = span_y.x; by <= span_y.y; by++) {
                for (var bx = span_x.x; bx <= span_x.y; bx++) {
                    let b = (bz * G.nbry + by) * G.nbrx + bx;
                    awake = awake || (atomicLoad(&bricks[b]) & AWAKE) != 0u;
                }
            }
        }
        if (!awake) {
            return;
        }
    }
    let y = 1u - P.oy + 2u * jy;
    let z = 1u - P.oz + 2u * jz;
    let odd = 1u - P.ox;  // parity of the blocks' first x
    let row0 = ((z - P.layer_first) * P.rows_per_layer + y) * P.words_per_row;
    let layer = P.rows_per_layer * P.words_per_row;
    var rows = array<u32, 4>(row0, row0 + P.words_per_row, row0 + layer, row0 + layer + P.words_per_row);

    // the word w of the 4 rows, and for odd origins the next word, which only the block
    // starting in byte 3 reaches (its byte 0)
    var a: array<u32, 4>;
    var b: array<u32, 4>;
    var aux_a: array<u32, 4>;  // the same words of the aux bytes (0 without momentum)
    var aux_b: array<u32, 4>;
    let with_aux = WITH_AUX;
    let straddles = odd == 1u && 4u * w + 3u <= P.x_last;
    for (var r = 0u; r < 4u; r++) {
        a[r] = cells[rows[r] + w];
        b[r] = 0u;
        if (straddles) {
            b[r] = cells[rows[r] + w + 1u];
        }
    }
    let first = a[0];
    var uniform_span = first == (first & 0xFFu) * REPEAT;
    for (var r = 1u; r < 4u; r++) {
        uniform_span = uniform_span && a[r] == first;
    }
    if (straddles) {
        for (var r = 0u; r < 4u; r++) {
            uniform_span = uniform_span && (b[r] & 0xFFu) == (first & 0xFFu);
        }
    }
    // a uniform span of a mover may end falls (its aux bytes decide), one that holds heat
    // may hold it unevenly (they decide too); of anything else, not
    let movers_span = WITH_FALLS && is_mover(first & 7u);
    let warm_span = WITH_HEAT && conducts(first & 7u);
    if (uniform_span && !movers_span && !warm_span) {
        return;
    }
    var any_aux = 0u;
    var aux_first = 0u;
    if (with_aux) {
        aux_first = cells[G.aux_at + rows[0] + w];
    }
    var even_aux = aux_first == (aux_first & 0xFFu) * REPEAT;  // one byte throughout
    for (var r = 0u; r < 4u; r++) {
        aux_a[r] = 0u;
        aux_b[r] = 0u;
        if (with_aux) {
            aux_a[r] = cells[G.aux_at + rows[r] + w];
            if (straddles) {
                aux_b[r] = cells[G.aux_at + rows[r] + w + 1u];
            }
        }
        any_aux |= aux_a[r] | (aux_b[r] & 0xFFu);
        even_aux = even_aux && aux_a[r] == aux_first;
        even_aux = even_aux && (!straddles || (aux_b[r] & 0xFFu) == (aux_first & 0xFFu));
    }
    if (uniform_span && movers_span && any_aux == 0u) {  // movers at rest stay at rest
        return;
    }
    if (uniform_span && warm_span && even_aux) {  // one temperature: no heat flows
        return;
    }

    let key_row = mix32(mix32(P.key ^ (jz + P.jz_origin)) ^ jy);
    var changed_a = false;
    var changed_b = false;
    var aux_changed_a = false;
    var aux_changed_b = false;
    var held = 0u;  // the materials of the blocks that changed (bit m: material m)
    for (var k = 0u; k < 2u; k++) {
        let x = 4u * w + odd + 2u * k;
        if (x > P.x_last) {
            break;
        }
        let jx = (x - odd) / 2u;
        let b0 = x & 3u;          // byte of the block's first cell in word a
        let spill = b0 == 3u;     // its second cell is byte 0 of word b
        let v = block_bytes(a, b, b0, spill);
        var va: array<u32, 8>;
        if (with_aux) {
            va = block_bytes(aux_a, aux_b, b0, spill);
        }
        var same = true;
        var same_aux = true;
        for (var c = 1u; c < 8u; c++) {
            same = same && v[c] == v[0];
            same_aux = same_aux && va[c] == va[0];
        }
        // movers of one kind may end falls, cells of one kind that hold heat differ in it
        let warm = WITH_HEAT && conducts(v[0] & 7u) && !same_aux;
        if (same && !(WITH_FALLS && is_mover(v[0] & 7u)) && !warm) {
            continue;
        }
        let h = mix32(key_row ^ jx);
        let s = h & 7u;
        var fa: array<i32, 8>;  // the cells' falls: ages and balances
        var fb: array<i32, 8>;
        var held_cells = 0u;
        if (WITH_FALLS) {
            held_cells = age_falls(v, va, &fa, &fb);
        }
        var index = 0u;
        for (var p = 0u; p < 8u; p++) {
            var m = v[p] & 7u;
            if (WITH_FALLS && ((held_cells >> p) & 1u) != 0u) {
                m = SOLID_ID;  // the look-up sees a held cell as a solid
            }
            index += m * consts[64u + 8u * s + p];
        }
        let entry = table[index];
        let moves = entry != IDENTITY && ((h >> 8u) & 0xFFu) >= (entry >> 24u);
        if (!moves && !with_aux && !WITH_REACTIONS) {
            continue;
        }
        var moved = v;
        var moved_aux = va;
        if (moves) {
            var moved_fa = fa;
            var moved_fb = fb;
            for (var c = 0u; c < 8u; c++) {
                // logical cell c (physical sym[c]) receives logical cell src(c)
                let src = (entry >> (3u * c)) & 7u;
                let into = consts[8u * s + c];
                let out_of = consts[8u * s + src];
                moved[into] = v[out_of];
                if (with_aux) {
                    moved_aux[into] = va[out_of];
                }
                if (WITH_FALLS) {
                    moved_fa[into] = fa[out_of];
                    moved_fb[into] = fb[out_of] - i32(c < 4u && src >= 4u);  // came down: a cell spent
                }
            }
            fa = moved_fa;
            fb = moved_fb;
        }
        if (WITH_FALLS) {
            for (var p = 0u; p < 8u; p++) {
                if (is_mover(moved[p] & 7u)) {
                    moved_aux[p] = fall_byte(fa[p], fb[p]);
                }
            }
        }
        var reacts = false;
        if (WITH_REACTIONS) {
            // the reference's _react: one pair of touching cells, drawn by a second hash
            let r = mix32(h ^ REACTION_SALT);
            let e = (r >> 8u) % REACTION_PAIRS;
            let p = u32(REACTION_P[e]);
            let q = u32(REACTION_Q[e]);
            let pair = 8u * (moved[p] & 7u) + (moved[q] & 7u);
            let product = consts[CONSTS_REACTIONS + pair];
            reacts = product != 0u && (r & 0xFFu) >= ((product >> 8u) & 0xFFu);
            if (reacts) {
                moved[p] = (moved[p] & TAG_MASK) | (product & 7u);
                moved[q] = (moved[q] & TAG_MASK) | ((product >> 3u) & 7u);
                if (WITH_HEAT) {
                    // each product's energy: its cell's plus Heat.reacted, through Heat.phase
                    let gained = consts[CONSTS_HEAT + HEAT_REACTED + pair];
                    for (var side = 0u; side < 2u; side++) {
                        let c = select(q, p, side == 0u);
                        let plus = i32(gained << (16u - 16u * side)) >> 16u;
                        let energy = u32(clamp(i32(moved_aux[c]) + plus, 0, 255));
                        let after = heat_entry(HEAT_PHASE, moved[c] & 7u, energy);
                        moved[c] = (moved[c] & TAG_MASK) | (after & 7u);
                        moved_aux[c] = after >> 8u;
                    }
                } else {
                    moved_aux[p] = 0u;  // momentum: a new material at rest
                    moved_aux[q] = 0u;
                }
            }
        }
        if (WITH_HEAT) {
            let phased = conduct(&moved, &moved_aux, h);
            reacts = reacts || phased;
        }
        if (moves || reacts) {
            let cells_put = put_block(Words(a, b), b0, spill, moved);
            a = cells_put.a;
            b = cells_put.b;
            changed_a = true;
            changed_b = changed_b || spill;
        }
        var aux_changed = false;
        if (with_aux) {
            for (var p = 0u; p < 8u; p++) {
                aux_changed = aux_changed || moved_aux[p] != va[p];
            }
        }
        if (aux_changed) {
            let aux_put = put_block(Words(aux_a, aux_b), b0, spill, moved_aux);
            aux_a = aux_put.a;
            aux_b = aux_put.b;
            aux_changed_a = true;
            aux_changed_b = aux_changed_b || spill;
        }
        if (moves || reacts || aux_changed) {  // a fall that changed keeps its bricks awake
            for (var c = 0u; c < 8u; c++) {
                held |= (1u << (v[c] & 7u)) | (1u << (moved[c] & 7u));  // and what reacted into
            }
        }
    }
    if ((changed_a || aux_changed_a) && P.sparse == 1u) {
        for (var bz = span_z.x; bz <= span_z.y; bz++) {
            for (var by = span_y.x; by <= span_y.y; by++) {
                for (var bx = span_x.x; bx <= span_x.y; bx++) {
                    atomicOr(&bricks[(bz * G.nbry + by) * G.nbrx + bx], MARKED | (held << HOLDS_SHIFT));
                }
            }
        }
    }
    if (changed_a) {
        for (var r = 0u; r < 4u; r++) {
            cells[rows[r] + w] = a[r];
        }
    }
    if (changed_b) {
        for (var r = 0u; r < 4u; r++) {
            cells[rows[r] + w + 1u] = b[r];
        }
    }
    if (aux_changed_a) {
        for (var r = 0u; r < 4u; r++) {
            cells[G.aux_at + rows[r] + w] = aux_a[r];
        }
    }
    if (aux_changed_b) {
        for (var r = 0u; r < 4u; r++) {
            cells[G.aux_at + rows[r] + w + 1u] = aux_b[r];
        }
    }
}

// The 8 bytes, in cell order, of the block whose first cell is byte b0 of the words a of its
// 4 rows (with `spill`, its second cell is byte 0 of the words b).
fn block_bytes(a: array<u32, 4>, b: array<u32, 4>, b0: u32, spill: bool) -> array<u32, 8> {
    var v: array<u32, 8>;
    for (var r = 0u; r < 4u; r++) {
        v[2u * r] = byte_of(a[r], b0);
        if (spill) {
            v[2u * r + 1u] = byte_of(b[r], 0u);
        } else {
            v[2u * r + 1u] = byte_of(a[r], b0 + 1u);
        }
    }
    return v;
}

// The words of a block row's 4 rows: a, and b, the next (which a straddling block reaches).
struct Words {
    a: array<u32, 4>,
    b: array<u32, 4>,
}

// The words with a block's 8 bytes put back where block_bytes found them.
fn put_block(words: Words, b0: u32, spill: bool, v: array<u32, 8>) -> Words {
    var out = words;
    for (var r = 0u; r < 4u; r++) {
        out.a[r] = with_byte(out.a[r], b0, v[2u * r]);
        if (spill) {
            out.b[r] = with_byte(out.b[r], 0u, v[2u * r + 1u]);
        } else {
            out.a[r] = with_byte(out.a[r], b0 + 1u, v[2u * r + 1u]);
        }
    }
    return out;
}

fn conducts(m: u32) -> bool {
    return ((consts[CONSTS_HEAT] >> m) & 1u) != 0u;
}

// Whether Heat.phase may change a cell of material m (Heat.changes).
fn changes_phase(m: u32) -> bool {
    return ((consts[CONSTS_HEAT] >> (8u + m)) & 1u) != 0u;
}

// Entry [m, e] of a table of heat stored as half-words from consts word `at`.
fn heat_entry(at: u32, m: u32, e: u32) -> u32 {
    return (consts[CONSTS_HEAT + at + 128u * m + (e >> 1u)] >> (16u * (e & 1u))) & 0xFFFFu;
}

// Heat flow and phase changes in one block (cells v, energies va, physical order; h its
// hash), as _conduct in cpu.py; whether a cell changed material.
fn conduct(v: ptr<function, array<u32, 8>>, va: ptr<function, array<u32, 8>>, h: u32) -> bool {
    let axis = (h >> 16u) % 3u;
    let bits = mix32(h ^ HEAT_SALT);
    var changed = false;
    for (var k = 0u; k < 4u; k++) {  // the block's 4 pairs along its axis
        let p = u32(REACTION_P[4u * axis + k]);
        let q = u32(REACTION_Q[4u * axis + k]);
        let mp = (*v)[p] & 7u;
        let mq = (*v)[q] & 7u;
        if (!(conducts(mp) && conducts(mq))) {
            continue;
        }
        let tp = heat_entry(HEAT_TEMPERATURE, mp, (*va)[p]);
        let tq = heat_entry(HEAT_TEMPERATURE, mq, (*va)[q]);
        let d = max(tp, tq) - min(tp, tq);
        if (d < HEAT_DEAD) {
            continue;
        }
        let byte = (bits >> (8u * k)) & 0xFFu;
        var f = (consts[CONSTS_HEAT + HEAT_CONDUCTANCE + 8u * mp + mq] * d + (byte << 8u)) >> 16u;
        var hot = q;
        var cold = p;
        if (tp > tq) {
            hot = p;
            cold = q;
        }
        f = min(f, min((*va)[hot], 255u - (*va)[cold]));
        if (f == 0u) {
            continue;
        }
        (*va)[hot] -= f;
        (*va)[cold] += f;
        // a cell whose energy did not change is one it keeps (Heat.phase): only these may
        for (var side = 0u; side < 2u; side++) {
            let c = select(q, p, side == 0u);
            let m = (*v)[c] & 7u;
            if (!changes_phase(m)) {
                continue;
            }
            let after = heat_entry(HEAT_PHASE, m, (*va)[c]);
            (*va)[c] = after >> 8u;
            if ((after & 7u) != m) {
                (*v)[c] = ((*v)[c] & TAG_MASK) | (after & 7u);
                changed = true;
            }
        }
    }
    return changed;
}

// Whether heat may flow in a block that meets brick (bz, by, bx), as _brick_warms in cpu.py:
// two touching cells that hold heat, within a cell of the brick, differ by at least
// HEAT_DEAD.
fn brick_warms(bz: u32, by: u32, bx: u32) -> bool {
    if (G.aux_at == 0u || consts[CONSTS_HEAT] == 0u) {
        return false;
    }
    let lo = vec3<u32>(max(8u * bz, 1u), max(8u * by, 1u), max(8u * bx, 1u));
    let hi = vec3<u32>(min(8u * bz + 9u, G.nz), min(8u * by + 9u, G.ny), min(8u * bx + 9u, G.nx));
    for (var z = lo.x; z <= hi.x; z++) {
        for (var y = lo.y; y <= hi.y; y++) {
            for (var x = lo.z; x <= hi.z; x++) {
                let m = cell_at(z, y, x) & 7u;
                if (!conducts(m)) {
                    continue;
                }
                let here = heat_entry(HEAT_TEMPERATURE, m, aux_at_cell(z, y, x));
                for (var k = 0u; k < 3u; k++) {
                    let n = vec3<u32>(z + u32(k == 0u), y + u32(k == 1u), x + u32(k == 2u));
                    if (any(n > hi)) {
                        continue;
                    }
                    let mn = cell_at(n.x, n.y, n.z) & 7u;
                    if (conducts(mn)) {
                        let there = heat_entry(HEAT_TEMPERATURE, mn, aux_at_cell(n.x, n.y, n.z));
                        if (max(here, there) - min(here, there) >= HEAT_DEAD) {
                            return true;
                        }
                    }
                }
            }
        }
    }
    return false;
}

fn aux_at_cell(z: u32, y: u32, x: u32) -> u32 {
    return byte_of(cells[G.aux_at + padded_word(z, y, x)], x & 3u);
}

fn is_mover(m: u32) -> bool {
    return ((consts[CONSTS_MOMENTUM] >> m) & 1u) != 0u;
}

fn rubs(m: u32) -> bool {  // friction holds it beside a cell at rest (grains)
    return ((consts[CONSTS_MOMENTUM] >> (8u + m)) & 1u) != 0u;
}

fn sinks_into(m: u32, under: u32) -> bool {
    return ((consts[CONSTS_MOMENTUM + 1u + m] >> under) & 1u) != 0u;
}

// The aux byte of a fall (grainfall.core.fall_byte): its balance clipped to -1 .. 1.
fn fall_byte(age: i32, balance: i32) -> u32 {
    let b = clamp(balance, -1, 1);
    return u32(age) + FALL_AGES * select(u32(b), 2u, b < 0);
}

// The fall of momentum in one block (cells v, aux bytes va, physical order), as _age_falls
// in cpu.py: the falls after it in fa (ages) and fb (balances); returns the held cells, a
// bit per physical cell.
fn age_falls(v: array<u32, 8>, va: array<u32, 8>, fa: ptr<function, array<i32, 8>>,
             fb: ptr<function, array<i32, 8>>) -> u32 {
    for (var p = 0u; p < 8u; p++) {
        let code = min(va[p] / FALL_AGES, 2u);
        (*fa)[p] = i32(va[p] % FALL_AGES);
        (*fb)[p] = select(i32(code), -1, code == 2u);
    }
    var still = 0u;  // the upper cells at rest, as the block came in: movers of age 0, no movers
    for (var p = 4u; p < 8u; p++) {
        if (!is_mover(v[p] & 7u) || (*fa)[p] == 0) {
            still |= 1u << p;
        }
    }
    var held = 0u;
    let top = i32(FALL_AGE_MAX);
    for (var p = 4u; p < 8u; p++) {
        let m = v[p] & 7u;
        if (!is_mover(m)) {
            continue;
        }
        let age = (*fa)[p];
        let under = v[p - 4u] & 7u;
        let owed = (*fb)[p] + FALL_GAIN[age];
        let then = FALL_GAIN[min(age + 1, top)];
        // friction: a cell beside it at rest that it cannot sink into, or a mover at rest
        let nx = v[p ^ 1u] & 7u;
        let ny = v[p ^ 2u] & 7u;
        let rubbed = rubs(m) && (
            (((still >> (p ^ 1u)) & 1u) == 1u && (is_mover(nx) || !sinks_into(m, nx)))
            || (((still >> (p ^ 2u)) & 1u) == 1u && (is_mover(ny) || !sinks_into(m, ny))));
        if (sinks_into(m, under) && (owed >= 1 || (owed == 0 && then == 1))) {
            (*fa)[p] = min(age + 1, top);  // free
            (*fb)[p] = owed;
        } else if (sinks_into(m, under)) {
            (*fa)[p] = min(age + 2, top);  // held
            (*fb)[p] = owed + then;
            held |= 1u << p;
        } else if (is_mover(under) && (*fa)[p - 4u] > 0 && !rubbed) {
            (*fa)[p - 4u] = max(age, (*fa)[p - 4u]);  // carried: the faster pushes the slower on
            (*fa)[p] = min((*fa)[p - 4u] + 2, top);
            (*fb)[p] = min(owed + then, 1);
        } else {
            (*fa)[p] = 0;  // landed (or held by friction)
            (*fb)[p] = 0;
        }
    }
    return held;
}

// Whether a mover in brick (bz, by, bx) keeps a fall (aux byte not 0), as _brick_falls in
// cpu.py: a block step may still change it, though no cell moves.
fn brick_falls(bz: u32, by: u32, bx: u32) -> bool {
    if (G.aux_at == 0u) {
        return false;
    }
    for (var z = 8u * bz + 1u; z <= min(8u * bz + 8u, G.nz); z++) {
        for (var y = 8u * by + 1u; y <= min(8u * by + 8u, G.ny); y++) {
            for (var x = 8u * bx + 1u; x <= min(8u * bx + 8u, G.nx); x++) {
                let word = padded_word(z, y, x);
                let aux = byte_of(cells[G.aux_at + word], x & 3u);
                if (aux != 0u && is_mover(byte_of(cells[word], x & 3u) & 7u)) {
                    return true;
                }
            }
        }
    }
    return false;
}

fn cell_at(z: u32, y: u32, x: u32) -> u32 {
    return byte_of(cells[padded_word(z, y, x)], x & 3u);
}

// The materials of brick (bz, by, bx)'s cells: bit m, material m.
fn brick_holds(bz: u32, by: u32, bx: u32) -> u32 {
    var held = 0u;
    for (var z = 8u * bz; z < min(8u * bz + 8u, G.nz); z++) {
        for (var y = 8u * by; y < min(8u * by + 8u, G.ny); y++) {
            for (var x = 8u * bx; x < min(8u * bx + 8u, G.nx); x++) {
                held |= 1u << (cell_at(z + 1u, y + 1u, x + 1u) & 7u);
            }
        }
    }
    return held;
}

// Whether every block of every offset with a cell in brick (bz, by, bx) has its 8 cells
// equal or a quiet state (Rules.quiet), as _brick_is_quiet in cpu.py.
fn brick_is_quiet(bz: u32, by: u32, bx: u32) -> bool {
    for (var o = 0u; o < 8u; o++) {
        let oz = o >> 2u;
        let oy = (o >> 1u) & 1u;
        let ox = o & 1u;
        let jz_end = (min(8u * bz + 8u, G.nz) - 1u + oz) / 2u;
        let jy_end = (min(8u * by + 8u, G.ny) - 1u + oy) / 2u;
        let jx_end = (min(8u * bx + 8u, G.nx) - 1u + ox) / 2u;
        for (var jz = 4u * bz; jz <= jz_end; jz++) {
            let z = 2u * jz + 1u - oz;
            for (var jy = 4u * by; jy <= jy_end; jy++) {
                let y = 2u * jy + 1u - oy;
                for (var jx = 4u * bx; jx <= jx_end; jx++) {
                    let x = 2u * jx + 1u - ox;
                    let first = cell_at(z, y, x);
                    var uniform_block = true;
                    var index = 0u;
                    var place = 1u;
                    for (var p = 0u; p < 8u; p++) {
                        let cell = cell_at(z + (p >> 2u), y + ((p >> 1u) & 1u), x + (p & 1u));
                        uniform_block = uniform_block && cell == first;
                        index += (cell & 7u) * place;
                        place *= G.radix;
                    }
                    if (!uniform_block && ((quiet[index >> 5u] >> (index & 31u)) & 1u) == 0u) {
                        return false;
                    }
                }
            }
        }
    }
    return true;
}

// After a step: a marked brick is awake, calm for 0 steps and changed for every material;
// an awake one unmarked for CALM_STEPS steps falls asleep when it is quiet, and then knows
// exactly what it holds.
@compute @workgroup_size(64)
fn settle(@builtin(global_invocation_id) gid: vec3<u32>) {
    let b = gid.x;
    if (b >= brick_count()) {
        return;
    }
    let bx = b % G.nbrx;
    let by = (b / G.nbrx) % G.nbry;
    let bz = b / (G.nbrx * G.nbry);
    var state = atomicLoad(&bricks[b]);
    if ((state & MARKED) != 0u) {
        state = AWAKE | CHANGED_ALL | (state & KEPT);
    } else if ((state & AWAKE) != 0u) {
        var calm = ((state >> CALM_SHIFT) & CALM_MASK) + 1u;
        if (calm >= CALM_STEPS) {
            calm = 0u;
            if (brick_is_quiet(bz, by, bx) && !brick_falls(bz, by, bx) && !brick_warms(bz, by, bx)) {  // asleep
                state &= ~(AWAKE | (0xFFu << HOLDS_SHIFT));
                state |= brick_holds(bz, by, bx) << HOLDS_SHIFT;
            }
        }
        state = (state & ~(CALM_MASK << CALM_SHIFT)) | (calm << CALM_SHIFT);
    }
    atomicStore(&bricks[b], state);
}

// After a pass: its moves marked bricks, which wake as after a step (calm steps untouched
// elsewhere).
@compute @workgroup_size(64)
fn wake_marked(@builtin(global_invocation_id) gid: vec3<u32>) {
    let b = gid.x;
    if (b >= brick_count()) {
        return;
    }
    let state = atomicLoad(&bricks[b]);
    if ((state & MARKED) != 0u) {
        atomicStore(&bricks[b], AWAKE | CHANGED_ALL | (state & KEPT));
    }
}

// Wake the bricks of the box at nb + 1 .. nb + 6 (cells the host wrote there), which then
// know exactly what they hold.
@compute @workgroup_size(64)
fn wake(@builtin(global_invocation_id) gid: vec3<u32>) {
    let nb = brick_count();
    let first = vec3<u32>(atomicLoad(&bricks[nb + 1u]), atomicLoad(&bricks[nb + 2u]), atomicLoad(&bricks[nb + 3u]));
    let size = vec3<u32>(atomicLoad(&bricks[nb + 4u]), atomicLoad(&bricks[nb + 5u]), atomicLoad(&bricks[nb + 6u]));
    let i = gid.x;
    if (i >= size.x * size.y * size.z) {
        return;
    }
    let bz = first.x + i / (size.y * size.z);
    let by = first.y + (i / size.z) % size.y;
    let bx = first.z + i % size.z;
    atomicStore(&bricks[(bz * G.nbry + by) * G.nbrx + bx], AWAKE | CHANGED_ALL | (brick_holds(bz, by, bx) << HOLDS_SHIFT));
}

fn is_awake(bz: u32, by: u32, bx: u32) -> bool {
    return (atomicLoad(&bricks[(bz * G.nbry + by) * G.nbrx + bx]) & AWAKE) != 0u;
}

// The list of the next step: per row of bricks, the bricks whose blocks have a cell in an
// awake brick, that is, with an awake brick among itself and its lower neighbours.
@compute @workgroup_size(64)
fn plan(@builtin(global_invocation_id) gid: vec3<u32>) {
    let row = gid.x;
    if (row >= G.nbrz * G.nbry) {
        return;
    }
    let bz = row / G.nbry;
    let by = row % G.nbry;
    var first = NONE;
    var last = 0u;
    for (var bx = 0u; bx < G.nbrx; bx++) {
        var needed = false;
        for (var dz = 0u; dz <= min(bz, 1u); dz++) {
            for (var dy = 0u; dy <= min(by, 1u); dy++) {
                for (var dx = 0u; dx <= min(bx, 1u); dx++) {
                    needed = needed || is_awake(bz - dz, by - dy, bx - dx);
                }
            }
        }
        if (needed) {
            first = min(first, bx);
            last = bx;
        }
    }
    if (first != NONE) {
        let nb = brick_count();
        let e = atomicAdd(&bricks[nb], 1u);
        atomicStore(&bricks[nb + 7u + 2u * e], row);
        atomicStore(&bricks[nb + 8u + 2u * e], first | (last << 16u));
    }
}

// The next step's workgroup counts from the list's length (then cleared for the next plan).
@compute @workgroup_size(1)
fn finish() {
    let at = brick_count();
    let count = atomicLoad(&bricks[at]);
    atomicStore(&bricks[at], 0u);
    control_out[0] = min(count, 65535u);
    control_out[1] = (count + 65534u) / 65535u;
    control_out[2] = 1u;
    control_out[3] = count;
}
