import numpy as np
import pytest

from grainfall import materials, scenes


def test_bowl_matches_the_paper_at_35():
    cells = scenes.bowl(35)
    assert cells.shape == (35, 35, 35) and cells.dtype == np.uint8
    assert np.count_nonzero(cells == 1) == 863
    assert np.count_nonzero(cells == 4) == 35 * 35 * 17
    assert (cells[18:] == 4).all() and not (cells[:18] == 4).any()


def test_bowl_scales_with_n_and_holds_sand():
    small, large = scenes.bowl(35), scenes.bowl(70)
    ratio = np.count_nonzero(large == 1) / np.count_nonzero(small == 1)
    assert 7.0 < ratio < 9.0  # radius and thickness both scale with n: cells grow like n^3
    z, y, x = np.nonzero(large == 1)
    assert z.max() < 35 and abs(x.mean() - 35) < 1 and abs(y.mean() - 35) < 1


def test_bowl_uses_the_given_table_and_checks_n():
    table = materials.default().with_material(materials.OIL)
    assert scenes.bowl(10, table).max() == table.id("sand")
    with pytest.raises(ValueError, match="integer >= 4"):
        scenes.bowl(2)


def test_random_fill_holds_every_material_and_tags():
    table = materials.default().with_material(materials.OIL)
    cells = scenes.random_fill((10, 10, 10), table, seed=1)
    assert set(np.unique(cells & 7)) == set(range(len(table)))
    assert (cells >> 3).any()
