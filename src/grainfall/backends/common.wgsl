// What step.wgsl and passes.wgsl share, after the generated constants (shaders.py): the
// sizes of the grid, the hash and the padded, packed layout of the cells.
//
// Cells are stored padded (a layer of solid cells on every side, rows rounded up to a
// multiple of 8 cells) and packed 4 to a u32 word, cell x in byte x % 4 of word x / 4.

const CALM_MASK: u32 = (1u << CALM_BITS) - 1u;  // a brick's calm steps, from CALM_SHIFT

fn mix32(x0: u32) -> u32 {
    var x = x0;
    x ^= x >> 16u;
    x *= 0x7FEB352Du;
    x ^= x >> 15u;
    x *= 0x846CA68Bu;
    x ^= x >> 16u;
    return x;
}

// grainfall.core.cell_hash
fn cell_hash(z: u32, y: u32, x: u32, key: u32) -> u32 {
    return mix32(mix32(mix32(key ^ z) ^ y) ^ x);
}

fn byte_of(word: u32, b: u32) -> u32 {
    return (word >> (8u * b)) & 0xFFu;
}

fn with_byte(word: u32, b: u32, value: u32) -> u32 {
    let shift = 8u * b;
    return (word & ~(0xFFu << shift)) | (value << shift);
}

fn brick_count() -> u32 {
    return G.nbrz * G.nbry * G.nbrx;
}

// The word holding padded cell (z, y, x) and the cell's byte in it.
fn padded_word(z: u32, y: u32, x: u32) -> u32 {
    return (z * G.rows_per_layer + y) * G.words_per_row + (x >> 2u);
}

// The brick of interior cell (z, y, x).
fn brick_of(z: u32, y: u32, x: u32) -> u32 {
    return ((z >> BRICK_SHIFT) * G.nbry + (y >> BRICK_SHIFT)) * G.nbrx + (x >> BRICK_SHIFT);
}
