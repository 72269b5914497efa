"""The numba twins of core's hashes, permutation and jet rule give what core gives."""

import numpy as np

from grainfall import core
from grainfall.backends import hashing


def test_the_numba_twins_equal_core_on_random_values():
    rng = np.random.default_rng(5)
    for _ in range(200):
        key, x, y, z = (int(v) for v in rng.integers(0, 2**32, size=4))
        t, seed = int(rng.integers(0, 2**40)), int(rng.integers(0, 2**32))
        assert hashing.mix32(x) == core.mix32(x)
        assert hashing.step_key(t, seed) == core.step_key(t, seed)
        z, y, x = z % 4096, y % 4096, x % 4096
        assert hashing.cell_hash(z, y, x, key) == core.cell_hash(z, y, x, key)
        for exits in (False, True):
            assert hashing.class_key(key, z, int(exits)) == core.class_key(key, z, exits)
        n = int(rng.integers(1, 5000))
        r = int(rng.integers(0, n))
        assert hashing.permute(r, n, key) == core.permute(r, n, key)


def test_the_jet_rule_of_the_host_passes_is_cores_at_every_drop():
    hashes = np.random.default_rng(6).integers(0, 2**32, size=300)
    for drop in range(core.JET_HEAD + 8):
        expected = core.jet_pushed(hashes.astype(np.uint32), drop)
        got = [hashing.jet_pushed(int(h), drop) for h in hashes]
        assert got == list(expected), drop
    # the rule pushes more often under a higher head, never at none
    share = [core.jet_pushed(hashes.astype(np.uint32), d).mean() for d in (0, 8, 32)]
    assert share[0] == 0 and share[0] < share[1] < share[2] == 1
