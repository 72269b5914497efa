"""The brush a stroke of the viewer applies."""

import numpy as np

from grainfall.viewer.brush import brush_region, paint


def test_the_brush_pours_into_void_only_and_erases_everything():
    block = np.zeros((5, 5, 5), np.uint8)
    block[:2] = 1  # a solid floor
    region, mask = brush_region(block.shape, (2, 2, 2), 2)  # centre (x, y, z), radius 2
    assert mask.sum() == 33  # the cells within 2 of the centre: 1 + 6 + 12 + 8 + 6
    void_in_brush = np.count_nonzero(mask & (block[region] == 0))
    part = block[region]  # a view: paint writes into block
    assert paint(part, mask, "pour", 4) == void_in_brush
    assert ((block[region] == 4) == (mask & (block[region] != 1))).all()  # the floor stays
    assert paint(part, mask, "erase", 0) == np.count_nonzero(mask)
    assert not block[region][mask].any()
