// One step of the block automaton for the wgpu backend; the same algorithm as
// grainfall/backends/reference.py, bit for bit.
//
// Cells are stored padded (a layer of solid cells on every side, rows rounded up to a
// multiple of 8 cells) and packed 4 to a u32 word, cell x in byte x % 4 of word x / 4.
// One invocation handles the (one or two) blocks whose first cell lies in word w of one
// block row. With odd block origins a block straddles two words, so such a step runs as two
// dispatches, even words then odd words: invocations running together never share a word.
// With even origins no block straddles, and one dispatch covers every word.
// A grid larger than one storage binding is cut into slabs of whole layers; a slab also
// holds a copy of the next slab's first layer, which the host refreshes around each step.

struct Params {
    key: u32,          // step_key(t, seed)
    ox: u32,
    oy: u32,
    oz: u32,
    parity: u32,       // which words: w = stride * i + parity
    jz_first: u32,     // first block layer of this slab
    nbz: u32,          // block layers in this slab
    nby: u32,
    x_last: u32,       // largest first-cell x of a block (padded coordinates)
    words_per_row: u32,
    rows_per_layer: u32,
    layer_first: u32,  // padded z of the slab's first stored layer
    words_per_pass: u32,
    stride: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> P: Params;
@group(0) @binding(1) var<storage, read_write> cells: array<u32>;
@group(0) @binding(2) var<storage, read> table: array<u32>;
// [0, 64): SYMMETRIES[s][c] at 8 * s + c; [64, 128): base-radix weight of physical cell p
// under symmetry s at 64 + 8 * s + p.
@group(0) @binding(3) var<storage, read> consts: array<u32>;

const IDENTITY: u32 = 0x00FAC688u;  // 0o76543210
const REPEAT: u32 = 0x01010101u;

fn mix32(x0: u32) -> u32 {
    var x = x0;
    x ^= x >> 16u;
    x *= 0x7FEB352Du;
    x ^= x >> 15u;
    x *= 0x846CA68Bu;
    x ^= x >> 16u;
    return x;
}

fn byte_of(word: u32, b: u32) -> u32 {
    return (word >> (8u * b)) & 0xFFu;
}

fn with_byte(word: u32, b: u32, value: u32) -> u32 {
    let shift = 8u * b;
    return (word & ~(0xFFu << shift)) | (value << shift);
}

@compute @workgroup_size(64)
fn step(@builtin(global_invocation_id) gid: vec3<u32>) {
    if (gid.x >= P.words_per_pass || gid.y >= P.nby || gid.z >= P.nbz) {
        return;
    }
    let w = P.stride * gid.x + P.parity;
    if (w >= P.words_per_row) {
        return;
    }
    let jy = gid.y;
    let jz = P.jz_first + gid.z;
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
    if (uniform_span) {
        return;
    }

    let key_row = mix32(mix32(P.key ^ jz) ^ jy);
    var changed_a = false;
    var changed_b = false;
    for (var k = 0u; k < 2u; k++) {
        let x = 4u * w + odd + 2u * k;
        if (x > P.x_last) {
            break;
        }
        let jx = (x - odd) / 2u;
        let b0 = x & 3u;          // byte of the block's first cell in word a
        let spill = b0 == 3u;     // its second cell is byte 0 of word b
        var v: array<u32, 8>;
        for (var r = 0u; r < 4u; r++) {
            v[2u * r] = byte_of(a[r], b0);
            if (spill) {
                v[2u * r + 1u] = byte_of(b[r], 0u);
            } else {
                v[2u * r + 1u] = byte_of(a[r], b0 + 1u);
            }
        }
        var same = true;
        for (var c = 1u; c < 8u; c++) {
            same = same && v[c] == v[0];
        }
        if (same) {
            continue;
        }
        let h = mix32(key_row ^ jx);
        let s = h & 7u;
        var index = 0u;
        for (var p = 0u; p < 8u; p++) {
            index += (v[p] & 7u) * consts[64u + 8u * s + p];
        }
        let entry = table[index];
        if (entry == IDENTITY || ((h >> 8u) & 0xFFu) < (entry >> 24u)) {
            continue;
        }
        var moved: array<u32, 8>;
        for (var c = 0u; c < 8u; c++) {
            // logical cell c (physical sym[c]) receives logical cell src(c)
            let src = (entry >> (3u * c)) & 7u;
            moved[consts[8u * s + c]] = v[consts[8u * s + src]];
        }
        for (var r = 0u; r < 4u; r++) {
            a[r] = with_byte(a[r], b0, moved[2u * r]);
            if (spill) {
                b[r] = with_byte(b[r], 0u, moved[2u * r + 1u]);
            } else {
                a[r] = with_byte(a[r], b0 + 1u, moved[2u * r + 1u]);
            }
        }
        changed_a = true;
        changed_b = changed_b || spill;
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
}
