import numpy as np
import pytest

from grainfall import materials, scenes
from grainfall.materials import Reaction
from grainfall.scenes import Box, Flow, Mix, Scene, SceneError, Sphere

BUILTIN = list(scenes.BUILTIN)


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_scenes_take_a_size_and_round_trip_through_a_file(tmp_path, name):
    scene = scenes.builtin(name, 24)
    assert max(scene.size) == 24
    path = tmp_path / f"{name}.toml"
    scene.save(path)
    loaded = Scene.load(path)
    assert loaded.size == scene.size and loaded.materials == scene.materials
    assert np.array_equal(loaded.cells(), scene.cells())
    assert len(loaded.sources()) == len(scene.sources())


@pytest.mark.parametrize("name", BUILTIN)
def test_builtin_scenes_build_at_every_small_size_or_say_which_they_need(name):
    for size in range(8, 40):
        try:
            cells = scenes.builtin(name, size).cells()
        except SceneError as exc:
            assert str(exc).startswith(f"{name}: size must be at least")  # not a shape's error
            continue
        assert size - 1 <= max(cells.shape) <= size  # a silo is two radii across


@pytest.mark.parametrize("name", BUILTIN)
def test_example_files_are_the_builtin_scenes(name, examples):
    """The committed examples are what ``grainfall scenes --write`` writes now."""
    scene = scenes.builtin(name)
    loaded = Scene.load(examples / f"{name}.toml")
    assert np.array_equal(loaded.cells(), scene.cells())
    assert (examples / f"{name}.toml").read_text().split("[grid]")[1] == scene.to_toml().split(
        "[grid]"
    )[1]


def test_python_api_builds_the_same_grid_as_the_file(tmp_path):
    scene = Scene(
        (12, 10, 8),
        shapes=[
            Box("solid", lo=(0, 0, 0), hi=(12, 10, 1)),
            Sphere("sand", center=(6, 5, 4), radius=3),
            Box("water", lo=(0, 0, 0), hi=(12, 10, 8), only="void"),
        ],
        emitters=[Flow(Box("gas", lo=(0, 0, 0), hi=(2, 2, 2)), "gas", every=3)],
    )
    path = tmp_path / "s.toml"
    path.write_text(scene.to_toml())
    cells = Scene.load(path).cells()
    assert np.array_equal(cells, scene.cells())
    assert cells.shape == (8, 10, 12)
    assert (cells[0] == 1).all() and (cells[4, 5, 6] == 4) and (cells[7, 0, 0] == 2)


def test_array_shapes_load_npy_files_relative_to_the_scene(tmp_path):
    block = np.zeros((2, 3, 4), np.uint8)
    block[0] = 4
    block[1, 1, 1] = 1
    np.save(tmp_path / "block.npy", block)
    path = tmp_path / "s.toml"
    path.write_text(
        '[grid]\nsize = [8, 8, 8]\n[[shapes]]\ntype = "array"\npath = "block.npy"\n'
        "origin = [1, 2, 3]\n"
    )
    cells = Scene.load(path).cells()
    assert np.array_equal(cells[3:5, 2:5, 1:5], block)
    assert cells.sum() == block.sum()


def test_custom_material_table_in_a_file(tmp_path):
    table = materials.default().with_material(materials.GRAVEL)
    scene = Scene((6, 6, 6), materials=table, shapes=[Box("gravel", lo=(0, 0, 0), hi=(6, 6, 2))])
    path = tmp_path / "g.toml"
    scene.save(path)
    loaded = Scene.load(path)
    assert loaded.materials == table and (loaded.cells()[:2] == table.id("gravel")).all()


GOOD = """[grid]
size = [8, 8, 8]
[[shapes]]
type = "box"
material = "sand"
lo = [0, 0, 0]
hi = [8, 8, 2]
"""


@pytest.mark.parametrize(
    "text, message",
    [
        (
            GOOD.replace('"box"', '"pyramid"'),
            r"bad.toml: shapes\[0\].type: unknown shape 'pyramid'",
        ),
        (
            GOOD.replace("lo = [0, 0, 0]", "lo = [20, 20, 20]").replace(
                "[8, 8, 2]", "[30, 30, 30]"
            ),
            r"bad.toml: shapes\[0\]: the box .* lies outside the 8x8x8 grid",
        ),
        (GOOD.replace('"sand"', '"lava"'), r"bad.toml: shapes\[0\]: unknown material 'lava'"),
        (GOOD.replace("lo = [0, 0, 0]", 'lo = "origin"'), r"bad.toml: shapes\[0\].lo: expected 3"),
        (
            GOOD.replace("size = [8, 8, 8]", "size = [8, 1, 8]"),
            r"bad.toml: grid.size: expected 3 integers >= 2",
        ),
        ("[grid\n", r"bad.toml: not valid TOML"),
        ("[[shapes]]\ntype = 'box'\n", r"bad.toml: grid.size is missing"),
        (
            GOOD + "[[emitters]]\nmaterial = 'sand'\nshape = { type = 'cone' }\n",
            r"emitters\[0\].shape: a cone needs|emitters\[0\]",
        ),
        (GOOD + "[colors]\n", r"unknown section\(s\) colors"),
        (
            GOOD.replace("[grid]", "deep = " + "[" * 3000 + "]" * 3000 + "\n[grid]"),
            r"bad.toml: arrays or tables nested deeper than a scene file needs",
        ),
        (
            GOOD + "[[shapes]]\ntype = 'mix'\nmaterials = ['sand', 'void']\n"
            "weights = [1, 1]\nlo = [0, 0, 0]\nhi = [8, 8, 8]\nseed = -1\n",
            r"bad.toml: shapes\[1\].seed: expected an integer in 0..2\*\*63-1, got -1",
        ),
        (
            "[grid]\nsize = [8, 8, 8]\n[[materials]]\nname = 'void'\nkind = 'void'\n"
            "density = 1.2\n[[materials]]\nname = 'solid'\nkind = 'solid'\ndensity = 2500\n"
            "[[materials]]\nname = 'mud'\nkind = 'granular'\ndensity = 1800\ncolor = 5\n",
            r"bad.toml: material 'mud': color must be 3 or 4 integers in 0..255, got 5",
        ),
        (
            GOOD + "[[emitters]]\nmaterial = 'sand'\nevery = 9223372036854775807\n"
            "shape = { type = 'box', lo = [0, 0, 7], hi = [2, 2, 8] }\n",
            r"emitters\[0\].every: expected an integer in 1..2\*\*62",
        ),
        (
            GOOD.replace("size = [8, 8, 8]", "size = [8, 8, 8]\nsized = 3"),
            r"bad.toml: unknown field\(s\) in \[grid\]: sized",
        ),
        (
            GOOD + "[[reactions]]\nreactants = ['sand', 'lava']\nproducts = ['void', 'void']\n",
            r"bad.toml: reaction sand \+ lava -> void \+ void: unknown material 'lava' "
            r"\(this table has: void, solid, water, gas, sand\)",
        ),
        (
            GOOD + "[[reactions]]\nreactants = ['sand', 'water']\nproducts = ['gas', 'gas']\n"
            "probability = 0\n",
            r"bad.toml: reactions\[0\]: reaction sand \+ water -> gas \+ gas: probability must "
            r"be in \(0, 1\], got 0",
        ),
        (
            GOOD + "[[reactions]]\nreactants = ['sand']\nproducts = ['gas', 'gas']\n",
            r"bad.toml: reactions\[0\]: reaction reactants must be two material names",
        ),
        (
            GOOD + "[[phase_changes]]\nlow = 'sand'\nhigh = 'water'\ntemperature = 0.0\n"
            "latent = 5\n",
            r"bad.toml: phase change sand <-> water: material 'sand' needs a conductivity above 0",
        ),
        (
            GOOD + "[[phase_changes]]\nlow = 'sand'\nhigh = 'water'\ntemperature = 0.0\n",
            r"bad.toml: phase_changes\[0\]: missing field\(s\) latent",
        ),
    ],
)
def test_malformed_scene_files_get_one_clear_error(tmp_path, text, message):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(SceneError, match=message) as info:
        Scene.load(path)
    assert "\n" not in str(info.value)


def test_reactions_of_the_default_materials_round_trip_through_a_file(tmp_path):
    table = materials.default().with_reactions(
        Reaction(("sand", "water"), ("sand", "gas"), probability=0.5)
    )
    scene = Scene((8, 8, 8), materials=table, shapes=[Box("sand", lo=(0, 0, 0), hi=(8, 8, 2))])
    path = tmp_path / "wet.toml"
    scene.save(path)
    assert Scene.load(path).materials == table


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(SceneError, match=r"nope.toml: cannot read the scene file"):
        Scene.load(tmp_path / "nope.toml")


def test_unknown_builtin_lists_the_builtins():
    with pytest.raises(SceneError, match=r"unknown scene 'castle'.*hourglass"):
        scenes.builtin("castle")


@pytest.mark.parametrize("name", BUILTIN)
def test_any_stretch_of_layers_is_built_alone_as_the_whole_grid_has_it(name, examples):
    file = examples / f"{name}.toml"
    for scene in [scenes.builtin(name, 40)] + ([Scene.load(file)] if file.exists() else []):
        whole = scene.cells()
        nz = whole.shape[0]
        for lo, hi in ((0, nz // 3), (nz // 3, nz - 3), (nz - 5, nz), (3, 4)):
            assert np.array_equal(scene.cells((lo, hi)), whole[lo:hi]), (scene.name, lo, hi)
            assert footprint(scene.sources((lo, hi)), (hi - lo, *whole.shape[1:])) == footprint(
                scene.sources(), whole.shape, (lo, hi)
            )


def footprint(sources, shape, layers=None) -> dict:
    """The cells each (action, material, every) acts on, as bytes of a mask of ``shape``."""
    out = {}
    for source in sources:
        mask = out.setdefault((source.action, source.material, source.every), np.zeros(shape, bool))
        mask[source.region] |= source.mask
    return {k: (v if layers is None else v[slice(*layers)]).tobytes() for k, v in out.items()
            if v.any() and (layers is None or v[slice(*layers)].any())}  # fmt: skip


def test_a_mix_draws_each_cell_alone_of_other_shapes():
    mix = Mix("sand", lo=(0, 0, 0), hi=(4, 4, 4), materials=("sand", "water"), weights=(1, 3),
              seed=4)  # fmt: skip
    drawn = np.random.default_rng(4).choice(2, size=5000, p=[0.25, 0.75])
    assert np.array_equal(mix.choices(5000), drawn)
    assert np.array_equal(mix.choices(4000, skip=1000), drawn[1000:])


def test_the_example_campfire_burns_its_wood_to_ash_and_smoke(examples):
    scene = Scene.load(examples / "campfire.toml")
    sim = scene.simulation(backend="cpu")
    start = sim.counts()
    sim.step(1500)
    counts = sim.counts()
    assert counts["wood"] < start["wood"] // 2, "the fire spread through the logs"
    assert counts["ash"] == counts["smoke"] > 0, "each flame burnt out to ash and smoke"
    assert sum(counts.values()) == sum(start.values())
    smoke = (sim.cells & 7) == scene.materials.id("smoke")
    assert np.nonzero(smoke)[0].mean() > sim.shape[0] / 2, "the smoke rose"


def test_the_example_campfire_in_snow_heats_by_its_reactions_and_melts_the_snow(examples):
    scene = Scene.load(examples / "campfire-in-snow.toml")
    sim = scene.simulation(backend="cpu")
    sim.step(900)
    counts, ids = sim.counts(), sim.cells & 7
    assert counts["water"] > 1000, "the snow melted"
    water = np.nonzero(ids == scene.materials.id("water"))
    centre = np.array(sim.shape[1:]) / 2
    assert np.all(np.abs(np.array([water[1].mean(), water[2].mean()]) - centre) < 4), (
        "it melted under the fire"
    )
    fire = ids == scene.materials.id("fire")
    assert np.nanmean(sim.temperature[fire]) > 150.0, "each flame lit releases its heat"
    snow = ids == scene.materials.id("snow")
    assert np.nanmax(sim.temperature[snow]) <= 0.0, "snow is never above its melting point"


def test_the_example_lava_lake_cools_its_lava_to_stone_and_boils_water(examples):
    scene = Scene.load(examples / "lava-lake.toml")
    sim = scene.simulation(backend="cpu")
    sim.step(600)
    counts = sim.counts()
    assert counts["stone"] > 10 * counts["lava"] > 0, "the lava cooled to stone"
    assert counts["steam"] > 0, "water boiled where the lava met it"
    water = (sim.cells & 7) == scene.materials.id("water")
    assert np.nanmax(sim.temperature[water]) > 60.0, "the lake warmed"
    assert sim.source_totals["lava"] == counts["lava"] + counts["stone"]


def test_a_scene_with_heat_round_trips_through_a_file_and_refuses_momentum(tmp_path):
    scene = scenes.builtin("kettle", 16)
    path = tmp_path / "kettle.toml"
    scene.save(path)
    loaded = Scene.load(path)
    assert loaded.materials == scene.materials and loaded.materials.phase_changes
    assert np.array_equal(loaded.cells(), scene.cells())
    hot = Scene(scene.size, scene.materials, emitters=[
        Flow(Box("water", lo=(0, 0, 6), hi=(2, 2, 7)), "water", temperature=80.0)
    ])  # fmt: skip
    hot.save(tmp_path / "hot.toml")
    assert Scene.load(tmp_path / "hot.toml").emitters[0].temperature == 80.0
    assert hot.sources()[0].energy == scene.materials.energy("water", 80.0) == 90
    for flows, message in (
        ({"emitters": [Flow(Box("water", lo=(0, 0, 6), hi=(2, 2, 7)), "water",
                            temperature=150.0)]},
         r"emitters\[0\].temperature: temperature 150 lies outside the range its phase changes "
         r"leave 'water' \(0..100 degrees\)"),
        ({"drains": [Flow(Box("water", lo=(0, 0, 6), hi=(2, 2, 7)), "water", temperature=50.0)]},
         r"drains\[0\].temperature: a drain makes void"),
    ):  # fmt: skip
        with pytest.raises(SceneError, match=message):
            Scene(scene.size, scene.materials, **flows)
    path.write_text(path.read_text().replace("[grid]", "[physics]\nmomentum = true\n\n[grid]"))
    with pytest.raises(SceneError, match=r"kettle.toml: physics.momentum: a material table has "
                       r"momentum or heat, not both"):  # fmt: skip
        Scene.load(path)
