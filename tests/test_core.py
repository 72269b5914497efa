import numpy as np
import pytest

from grainfall import core


def test_offsets_cover_all_eight_and_alternate_vertically():
    assert sorted(core.OFFSETS) == sorted((z, y, x) for z in (0, 1) for y in (0, 1) for x in (0, 1))
    assert [core.offset(t)[0] for t in range(16)] == [t % 2 for t in range(16)]


def test_block_counts_cover_every_cell():
    for n in range(2, 9):
        for t in range(8):
            counts = core.block_counts((n, n, n), t)
            for axis, o in enumerate(core.offset(t)):
                first, last = -o, 2 * (counts[axis] - 1) - o + 1
                assert first <= 0 and last >= n - 1 and last <= n


def test_hash_int_and_array_paths_agree_and_match_vectors():
    # Test vectors for ports of the hash to other languages (WGSL, CUDA, ...).
    vectors = {(0, 0, 0, 0, 0): 0x0EAA7511, (1, 2, 3, 4, 5): 0xECDA79A1}
    for (jz, jy, jx, t, seed), expected in vectors.items():
        assert core.block_hash(jz, jy, jx, t, seed) == expected
        arr = core.block_hash(np.array([jz]), np.array([jy]), np.array([jx]), t, seed)
        assert arr.dtype == np.uint32 and int(arr[0]) == expected


def test_hash_spreads_symmetries_evenly():
    j = np.arange(4096)
    s = core.block_hash(j // 64, j % 64, np.zeros_like(j), 3, 9) & 7
    counts = np.bincount(s, minlength=8)
    assert counts.min() > 4096 / 8 * 0.8


def test_symmetries_are_the_horizontal_symmetries_of_the_square():
    rows = {tuple(r) for r in core.SYMMETRIES}
    assert len(rows) == 8
    for r in core.SYMMETRIES:
        assert sorted(r) == list(range(8))
        assert all((p >> 2) == (c >> 2) for c, p in enumerate(r))  # z is never mirrored
    for s in range(8):
        assert list(core.SYMMETRIES[s][core.INVERSE_SYMMETRIES[s]]) == list(range(8))


def test_permutation_packing_round_trips():
    assert core.pack_permutation(range(8)) == core.IDENTITY
    src = [3, 1, 4, 0, 5, 2, 7, 6]
    assert core.unpack_permutation(core.pack_permutation(src)) == src


@pytest.mark.parametrize(
    "cells, message",
    [
        ([[[0]]], "numpy array"),
        (np.zeros((4, 4, 4), np.int32), "dtype uint8"),
        (np.zeros((4, 4), np.uint8), "3 dimensions"),
        (np.zeros((4, 1, 4), np.uint8), "at least 2 cells"),
    ],
)
def test_check_grid_rejects_bad_grids(cells, message):
    with pytest.raises((TypeError, ValueError), match=message):
        core.check_grid(cells, 5)


def test_check_grid_names_a_material_beyond_the_table():
    cells = np.zeros((3, 3, 3), np.uint8)
    cells[2, 1, 0] = 6 | 0x80  # the tag bits do not hide the id
    with pytest.raises(ValueError, match=r"material id 6 at \(z, y, x\) = \(2, 1, 0\).*0\.\.4"):
        core.check_grid(cells, 5)


def test_segments_cut_steps_at_the_levelling_passes():
    assert core.LEVEL_EVERY == 4
    assert core.segments(5, 10) == [(5, 3, True), (8, 4, True), (12, 3, False)]
    assert core.segments(0, 4) == [(0, 4, True)]
    assert core.segments(3, 0) == []
    assert [t for t in range(12) if core.levels_after(t)] == [3, 7, 11]


def test_cell_hash_is_the_same_on_ints_and_arrays_and_differs_from_the_block_hash():
    key = core.level_key(7, 99)
    z, y, x = np.array([0, 3, 9]), np.array([1, 1, 2]), np.array([5, 0, 7])
    as_array = core.cell_hash(z, y, x, key)
    assert as_array.dtype == np.uint32
    expected = [core.cell_hash(*c, key) for c in zip(z, y, x, strict=True)]
    assert [int(v) for v in as_array] == expected
    assert key != core.step_key(7, 99)
    assert core.block_hash(1, 2, 3, 7, 99) == core.cell_hash(1, 2, 3, core.step_key(7, 99))


def test_jet_acceptance_grows_as_the_square_root_of_the_head():
    accept = core.JET_ACCEPT / 65536
    assert accept[0] == 0 and accept[-1] == 1.0 and len(accept) == core.JET_HEAD + 1
    assert np.allclose(accept[8], 0.5, atol=1e-4) and np.all(np.diff(accept) > 0)
