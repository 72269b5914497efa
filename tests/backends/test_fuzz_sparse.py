"""Sparse stepping against every block stepped, on grids and edits that hypothesis chooses:
settled heaps, fluids, solids, regions written at any moment, the whole grid replaced."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from grainfall import Simulation, backends, materials

TABLE = materials.default().with_material(materials.OIL)
SPARSE = ["cpu", "wgpu"]

shapes = st.tuples(st.integers(2, 26), st.integers(2, 26), st.integers(2, 34))
ids = st.sampled_from([0, 1, 2, 3, 4, 4, 5])
edits = st.one_of(
    st.tuples(st.just("step"), st.integers(1, 120)),
    st.tuples(st.just("region"), st.tuples(*[st.floats(0, 1)] * 3), st.integers(1, 3), ids),
    st.tuples(st.just("replace"), st.integers(0, 2**31)),
)


def grid(shape, seed):
    """A solid floor with sand scattered above it, which heaps and settles within a few dozen
    steps, so bricks sleep between the edits (fluids come with the edits)."""
    rng = np.random.default_rng(seed)
    cells = np.zeros(shape, np.uint8)
    cells[: max(1, shape[0] // 4)] = 1
    band = cells[shape[0] // 4 : shape[0] // 2]
    band[...] = rng.choice(np.array([0] * 6 + [4], np.uint8), size=band.shape)
    return cells | (rng.integers(0, 32, size=shape, dtype=np.uint8) << 3)


def box(shape, corner, size):
    """A box of up to ``size`` cells a side at ``corner`` (fractions of the grid)."""
    out = []
    for axis, n in enumerate(shape):
        a = int(corner[axis] * (n - 1))
        out.append(slice(a, min(n, a + size)))
    return tuple(out)


@pytest.mark.parametrize("backend", SPARSE)
@settings(max_examples=60, deadline=None, derandomize=True, database=None)
@given(shape=shapes, seed=st.integers(0, 2**31), script=st.lists(edits, min_size=1, max_size=8))
def test_any_edits_leave_sparse_equal_to_dense(backend, shape, seed, script):
    if backend not in backends.available():
        pytest.skip(f"{backend} is not available here")
    cells = grid(shape, seed)
    dense = Simulation(cells, TABLE, backend="cpu", seed=seed, sparse=False)
    sparse = Simulation(cells, TABLE, backend=backend, seed=seed, sparse=True)
    for kind, *args in script:
        for sim in (dense, sparse):
            if kind == "step":
                sim.step(args[0])
            elif kind == "region":  # as the brush paints: a small box, anywhere
                region = box(shape, args[0], args[1])
                size = tuple(s.stop - s.start for s in region)
                sim.set_region(region, np.full(size, args[2], np.uint8))
            else:
                sim.cells = grid(shape, args[0])
        assert np.array_equal(sparse.cells, dense.cells), (kind, args, sparse.t)
    sparse.close()
