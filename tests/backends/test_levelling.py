"""The levelling pass's host stages (``backends/levelling.py``) beyond what the backend suite's
bit equality shows."""

import numpy as np
import pytest

from grainfall import rules, scenes
from grainfall.backends import levelling


@pytest.mark.parametrize("room", [1, 7, 300])
def test_exits_and_sources_found_a_stretch_of_rows_at_a_time_are_those_found_at_once(room):
    """With little room (a row at a time, or rows beyond their room one by one), the one pass
    that finds exits and sources gives the same entries in the same order."""
    table = scenes.Scene((24, 20, 18)).materials
    cells = scenes.random_fill((18, 20, 24), table, seed=5)
    compiled = rules.compile(table)
    nz, ny, _ = cells.shape
    for fluid in compiled.levelling:
        view = np.ascontiguousarray(cells[::-1] if fluid.rises else cells)
        first, x0, x1 = levelling.runs(view, np.int64(fluid.material), fluid.displaces)
        parent, top = levelling._bodies(ny, first, x0, x1)
        at_once = levelling.exits(first, x0, x1, parent, top[parent], view.shape, 0, nz)
        stretched = levelling.exits(first, x0, x1, parent, top[parent], view.shape, 0, nz, room)
        assert at_once[0].size > 0
        assert all(np.array_equal(a, b) for a, b in zip(at_once, stretched, strict=True))
        lowest = np.full(parent.size, nz, dtype=np.int64)
        np.minimum.at(lowest, at_once[1], at_once[0] // (view.shape[1] * view.shape[2]))
        got = [levelling.sources(first, x0, x1, parent, lowest[parent], view.shape, 0, nz, r)
               for r in (levelling.ROOM, room)]  # fmt: skip
        assert got[0][0].size > 0
        assert all(np.array_equal(a, b) for a, b in zip(*got, strict=True))
