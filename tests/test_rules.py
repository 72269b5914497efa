import numpy as np
import pytest

from grainfall import core, materials, rules
from grainfall.materials import Material

V, S, W, G, SAND = 0, 1, 2, 3, 4


def block(**cells):
    """A block of void with the named cells (c0..c7) set."""
    out = [V] * 8
    for name, m in cells.items():
        out[int(name[1:])] = m
    return out


@pytest.fixture(scope="module")
def compiled():
    return rules.compile(materials.default())


def test_compact_table_has_one_entry_per_state(compiled):
    assert compiled.radix == 5
    assert compiled.table.shape == (5**8,) and compiled.table.dtype == np.uint32


def test_uniform_blocks_do_not_change(compiled):
    for m in range(5):
        assert compiled.transition([m] * 8) == (list(range(8)), 0)


def test_gravity_sand_falls_into_void_below(compiled):
    src, threshold = compiled.transition(block(c4=SAND))
    out = [block(c4=SAND)[s] for s in src]
    assert out == block(c0=SAND) and threshold == 0


def test_gravity_sand_sinks_through_water_and_gas_rises(compiled):
    state = block(c4=SAND, c0=W, c5=V, c1=G)
    src, _ = compiled.transition(state)
    out = [state[s] for s in src]
    assert out[0] == SAND and out[4] == W  # sand below water
    assert out[5] == G and out[1] == V  # gas above void


def test_supported_sand_topples_diagonally_but_not_through_a_solid_corner():
    compiled = rules.compile(materials.default().without_repose())
    state = block(c4=SAND, c0=SAND)
    src, _ = compiled.transition(state)
    out = [state[s] for s in src]
    assert out.count(SAND) == 2 and out[4] == V and out[0] == SAND
    walled = block(c4=SAND, c0=SAND, c5=S, c6=S, c7=S)
    src, _ = compiled.transition(walled)
    assert src == list(range(8))


def test_a_fluid_on_a_level_surface_stays_where_it_is(compiled):
    # sideways moves on a level surface are the levelling pass's: a settled fluid is quiet
    for under in (S, W, SAND):
        state = block(c4=W, c0=under, c1=under, c2=under, c3=under)
        assert compiled.transition(state)[0] == list(range(8))
        assert compiled.quiet[compiled.index(state)]
    state = block(c0=G, c4=S, c5=S, c6=S, c7=S)  # gas under a ceiling
    assert compiled.transition(state)[0] == list(range(8))
    state = block(c4=W, c0=S, c1=V, c2=S, c3=S)  # but over an edge it topples
    src, _ = compiled.transition(state)
    assert [state[s] for s in src][4] == V


def test_solids_never_move_in_the_full_table():
    full = rules.compile(materials.default(), full=True)
    assert full.radix == 8 and full.table.size == 8**8
    solid = np.zeros(8**8, bool)
    idx = np.arange(8**8)
    perm = full.table & core.PERM_MASK
    for c in range(8):
        holds_solid = ((idx >> (3 * c)) & 7) == S
        stays = ((perm >> (3 * c)) & 7) == c
        solid |= holds_solid & ~stays
    assert not solid.any()


def test_full_and_compact_tables_agree_on_the_materials_in_use(compiled):
    full = rules.compile(materials.default(), full=True)
    rng = np.random.default_rng(0)
    for state in rng.integers(0, 5, size=(2000, 8)):
        assert compiled.transition(state) == full.transition(state)


def test_mobility_sets_the_rejection_threshold():
    table = materials.default().with_material(materials.GRAVEL).without_repose()  # mobility 0.5
    gravel = table.id("gravel")
    compiled = rules.compile(table)
    assert compiled.transition(block(c4=gravel, c0=gravel))[1] == 128
    assert compiled.transition(block(c4=SAND, c0=SAND))[1] == 0
    assert compiled.transition(block(c4=gravel))[1] == 0  # falling is always certain


def test_every_entry_is_a_permutation(compiled):
    perm = compiled.table & core.PERM_MASK
    seen = np.zeros(compiled.table.size, dtype=np.int64)
    for c in range(8):
        seen |= np.int64(1) << ((perm >> (3 * c)) & 7).astype(np.int64)
    assert (seen == 0xFF).all()


def test_compiled_tables_are_cached_on_disk(tmp_path, monkeypatch):
    monkeypatch.setenv("GRAINFALL_CACHE_DIR", str(tmp_path))
    table = materials.default().with_material(Material("silt", "granular", 1300.0))
    first = rules.compile(table, cache=False)
    rules._memory_cache.clear()
    cached = rules.compile(table)
    files = list(tmp_path.glob("rules-*.npy"))
    assert len(files) == 1 and np.array_equal(np.load(files[0]), first.table)
    rules._memory_cache.clear()
    files[0].write_bytes(b"not a table")  # a corrupt cache file is rebuilt, not trusted
    assert np.array_equal(rules.compile(table).table, cached.table)
    assert np.array_equal(np.load(files[0]), first.table)


def test_names_and_colours_do_not_change_the_key():
    table = materials.default()
    renamed = table.with_material(Material("grit", "granular", 2000.0, (1, 2, 3)))
    recoloured = table.with_material(Material("dust", "granular", 2000.0, (9, 9, 9)))
    assert rules.rules_key(renamed, 6) == rules.rules_key(recoloured, 6)
    assert rules.rules_key(renamed, 6) != rules.rules_key(renamed, 8)


def test_levelling_lists_each_fluid_with_what_it_displaces(rich_table):
    by_id = {f.material: f for f in rules.levelling_of(rich_table)}
    names = rich_table.names
    water, oil, gas, steam = (rich_table.id(n) for n in ("water", "oil", "gas", "steam"))
    assert sorted(by_id) == sorted([water, oil, gas, steam])

    def displaced(fluid):
        return {names[i] for i in np.flatnonzero(by_id[fluid].displaces)}

    assert displaced(water) == {"void", "oil", "gas", "steam"} and not by_id[water].rises
    assert displaced(oil) == {"void", "gas", "steam"}
    assert displaced(gas) == {"void", "water", "oil"} and by_id[gas].rises
    assert displaced(steam) == {"void", "water", "oil", "gas"}
    assert rules.levelling_of(materials.MaterialTable((materials.VOID, materials.SOLID))) == ()


def test_reactions_are_listed_both_ways_and_blocks_that_may_react_never_sleep():
    table = materials.default().with_reactions(
        materials.Reaction(("sand", "water"), ("sand", "gas"), probability=0.5)
    )
    compiled = rules.compile(table)
    threshold = round(0.5 * 256)
    assert compiled.reactions[SAND, W] == SAND | G << 3 | threshold << 8 | core.REACTS
    assert compiled.reactions[W, SAND] == G | SAND << 3 | threshold << 8 | core.REACTS
    assert np.count_nonzero(compiled.reactions) == 2
    assert compiled.products == {SAND, G}
    plain = rules.compile(materials.default())
    # sand beside water on a solid floor, walled in: nothing moves, so only the reaction
    # keeps the block awake; sand beside sand stays quiet
    beside = block(c0=S, c1=S, c2=S, c3=S, c4=SAND, c5=W, c6=S, c7=S)
    index = compiled.index(beside)
    assert plain.quiet[index] and not compiled.quiet[index]
    assert compiled.quiet[compiled.index(block(c0=S, c1=S, c2=S, c3=S, c4=SAND, c5=SAND))]


def test_a_cohesive_materials_limits_are_its_angles_but_at_least_its_cohesion():
    def limits(cohesion: int) -> np.ndarray:
        mud = Material("mud", "granular", 1800.0, repose=45.0, cohesion=cohesion)
        return rules.compile(materials.default().with_material(mud)).sliding[-1].limits

    assert np.array_equal(limits(4), np.maximum(limits(0), 4))
    assert limits(0).min() < 4 < limits(0).max()  # the face it holds counts near, not far
