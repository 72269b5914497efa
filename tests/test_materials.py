import dataclasses

import pytest

from grainfall import materials
from grainfall.materials import Kind, Material, MaterialTable, PhaseChange, Reaction


def test_default_table_follows_the_design():
    table = materials.default()
    assert table.names == ["void", "solid", "water", "gas", "sand"]
    kinds = [m.kind for m in table]
    assert kinds == [Kind.VOID, Kind.SOLID, Kind.LIQUID, Kind.GAS, Kind.GRANULAR]
    assert table["sand"].density > table["water"].density > table["void"].density
    assert table["gas"].density < table["void"].density  # gas rises through the void


def test_user_materials_are_appended_with_the_next_id():
    table = materials.default().with_material(materials.GRAVEL).with_material(materials.OIL)
    assert table.id("gravel") == 5 and table.id("oil") == 6
    assert table[6] is materials.OIL
    assert len(materials.default()) == 5  # the default table itself is unchanged


def test_round_trip_through_dict():
    table = materials.default().with_material(materials.OIL)
    assert MaterialTable.from_dict(table.to_dict()) == table


def test_a_ninth_material_is_refused_naming_the_limit():
    table = materials.default()
    for i in range(3):
        table = table.with_material(Material(f"m{i}", "granular", 3000.0 + i))
    with pytest.raises(ValueError, match=r"at most 8 materials.*got 9"):
        table.with_material(Material("one-too-many", "liquid", 900.0))


def test_duplicate_names_are_refused():
    with pytest.raises(ValueError, match="duplicate material name 'sand'"):
        materials.default().with_material(Material("sand", "granular", 1700.0))


def test_unknown_kind_is_refused():
    with pytest.raises(ValueError, match=r"unknown kind 'plasma'.*granular"):
        Material("spark", "plasma", 1.0)


@pytest.mark.parametrize(
    "fields, message",
    [
        ({"density": -1.0}, "density must be a finite number > 0"),
        ({"density": float("nan")}, "density must be a finite number > 0"),
        ({"color": (300, 0, 0)}, "color must be 3 or 4 integers"),
        ({"mobility": 0.0}, r"mobility must be in \(0, 1\]"),
        ({"name": ""}, "non-empty string"),
    ],
)
def test_bad_fields_are_refused(fields, message):
    base = {"name": "mud", "kind": "liquid", "density": 1200.0}
    with pytest.raises(ValueError, match=message):
        Material(**{**base, **fields})


def test_table_must_start_with_void_and_solid():
    with pytest.raises(ValueError, match="void \\(id 0\\) and a solid \\(id 1\\)"):
        MaterialTable((materials.SAND, materials.SOLID))


def test_equal_densities_of_mobile_materials_are_refused():
    with pytest.raises(ValueError, match="same density"):
        materials.default().with_material(Material("wet", "liquid", 1000.0))
    # solids never move, so a second solid may share any density
    materials.default().with_material(Material("rock", "solid", 2500.0))


def test_unknown_name_lookup_lists_the_table():
    with pytest.raises(KeyError, match=r"unknown material 'lava'.*void, solid"):
        materials.default().id("lava")


def test_from_dict_names_the_bad_entry():
    with pytest.raises(ValueError, match=r"materials\[1\]: missing field\(s\) density"):
        MaterialTable.from_dict(
            {"materials": [materials.VOID.to_dict(), {"name": "solid", "kind": "solid"}]}
        )


def test_an_angle_of_repose_is_for_granular_materials_within_its_range():
    clay = Material("clay", "granular", 1800.0, repose=55)
    assert clay.repose == 55 and clay.to_dict()["repose"] == 55
    assert "repose" not in Material("grit", "granular", 1700.0).to_dict()  # without one
    assert 30 <= materials.SAND.repose <= 35  # the default sand is dry sand
    table = materials.default().with_material(clay)
    assert MaterialTable.from_dict(table.to_dict())["clay"].repose == 55
    with pytest.raises(ValueError, match="repose is for granular materials, not liquid"):
        Material("syrup", "liquid", 1300.0, repose=40)
    with pytest.raises(ValueError, match=r"repose must be an angle in degrees in 20\.\.70"):
        Material("cliff", "granular", 1800.0, repose=85)
    with pytest.raises(ValueError, match="repose must be"):
        Material("cliff", "granular", 1800.0, repose="steep")


def test_the_example_scene_pours_two_angles_side_by_side():
    from pathlib import Path

    from grainfall.scenes import Scene

    scene = Scene.load(Path(__file__).parents[1] / "examples" / "scenes" / "repose.toml")
    assert scene.materials["dry sand"].repose == 30 and scene.materials["clay"].repose == 55
    sim = scene.simulation(backend="cpu")
    sim.step(120)
    counts = sim.counts()
    assert counts["dry sand"] == sim.source_totals["dry sand"] > 0
    assert counts["clay"] == sim.source_totals["clay"] > 0


def test_reactions_round_trip_through_dict_and_name_what_is_wrong():
    table = materials.default().with_material(materials.LAVA).with_material(materials.STONE)
    table = table.with_reactions(Reaction(("lava", "water"), ("stone", "gas"), probability=0.5))
    assert MaterialTable.from_dict(table.to_dict()) == table
    assert table.without_reactions().reactions == ()
    bad = [
        (Reaction(("lava", "solid"), ("stone", "solid")), r"'solid' \(id 1\) is also the box's"),
        (Reaction(("lava", "mud"), ("stone", "gas")), r"unknown material 'mud' \(this table has"),
        (Reaction(("water", "lava"), ("gas", "gas")), r"lava \+ water -> stone \+ gas and water"),
    ]
    for reaction, message in bad:
        with pytest.raises(ValueError, match=message):
            table.with_reactions(reaction)
    with pytest.raises(ValueError, match=r"the reactants must be two different materials"):
        Reaction(("lava", "lava"), ("stone", "stone"))
    with pytest.raises(ValueError, match=r"reactions\[0\]: unknown field\(s\) rate"):
        MaterialTable.from_dict({**table.to_dict(), "reactions": [{"rate": 1}]})


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"cohesion": 4}, r"'mud': cohesion is for granular materials with an angle of repose"),
        ({"repose": 40.0, "cohesion": 17}, r"'mud': cohesion must be a height in cells in 0..16"),
        (
            {"repose": 40.0, "cohesion": 2.5},
            r"cohesion must be a height in cells in 0..16, got 2.5",
        ),
    ],
)
def test_cohesion_is_a_height_for_grains_with_an_angle_of_repose(fields, message):
    with pytest.raises(ValueError, match=message):
        Material("mud", "granular", 1800.0, **fields)


def test_cohesion_round_trips_and_goes_with_the_angle_of_repose():
    table = materials.default().with_material(materials.WET_SAND)
    assert MaterialTable.from_dict(table.to_dict())["wet sand"].cohesion == 12
    assert table.without_repose()["wet sand"].cohesion == 0


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"conductivity": 1.5}, r"'mud': conductivity must be in \[0, 1\], got 1.5"),
        ({"conductivity": 0.5, "heat_capacity": 5}, r"heat_capacity must be an integer in 1..4"),
        ({"fixed_temperature": True}, r"a fixed temperature needs a conductivity above 0"),
        (
            {"conductivity": 0.5, "heat_capacity": 4, "temperature": 200.0},
            r"temperature must be in -100..152 degrees Celsius for a heat capacity of 4",
        ),
    ],
)
def test_bad_heat_fields_are_refused(fields, message):
    with pytest.raises(ValueError, match=message):
        Material("mud", "liquid", 1200.0, **fields)


def kettle_table() -> MaterialTable:
    return MaterialTable(
        (materials.VOID, materials.SOLID, materials.THERMAL_WATER, materials.THERMAL_STEAM,
         materials.ICE),
        phase_changes=(materials.MELTING, materials.BOILING),
    )  # fmt: skip


def test_phase_changes_round_trip_through_dict_and_name_what_is_wrong():
    table = kettle_table()
    assert table.has_heat and table.has_aux
    assert MaterialTable.from_dict(table.to_dict()) == table
    assert not table.without_heat().has_aux and table.without_heat().phase_changes == ()
    bad = [
        (PhaseChange("ice", "mud", 0.0, 10), r"ice <-> mud: unknown material 'mud'"),
        (PhaseChange("ice", "steam", 50.0, 10), r"'ice' is the low side of both"),
        (PhaseChange("steam", "ice", 150.0, 10), r"'steam' is the low side of both|would exist"),
    ]
    for change, message in bad:
        with pytest.raises(ValueError, match=message):
            table.with_phase_changes(change)
    with pytest.raises(ValueError, match=r"'ice' at 0 degrees with a latent heat of 250 needs"):
        dataclasses.replace(table, phase_changes=(PhaseChange("ice", "water", 0.0, 250),))
    with pytest.raises(ValueError, match=r"needs a conductivity above 0"):
        dataclasses.replace(table.with_material(materials.SAND),
                            phase_changes=(PhaseChange("sand", "water", 0.0, 5),))  # fmt: skip
    with pytest.raises(ValueError, match=r"latent must be an integer of energy units >= 1"):
        PhaseChange("ice", "water", 0.0, 0)
    with pytest.raises(ValueError, match=r"phase_changes\[0\]: missing field\(s\) latent"):
        MaterialTable.from_dict(
            {**table.to_dict(), "phase_changes": [{"low": "ice", "high": "water",
                                                   "temperature": 0.0}]}
        )  # fmt: skip


def test_a_table_has_momentum_or_heat_and_the_boundary_has_no_heat():
    with pytest.raises(ValueError, match=r"momentum or heat, not both"):
        kettle_table().with_momentum()
    warm_boundary = dataclasses.replace(materials.SOLID, conductivity=0.5)
    with pytest.raises(ValueError, match=r"'solid' \(id 1\) is also the box's boundary"):
        MaterialTable((materials.VOID, warm_boundary))
    with pytest.raises(ValueError, match=r"'water': temperature 120 lies outside the range its "
                       r"phase changes leave 'water' \(0..100 degrees\)"):  # fmt: skip
        dataclasses.replace(
            kettle_table(),
            materials=(*kettle_table().materials[:2],
                       dataclasses.replace(materials.THERMAL_WATER, temperature=120.0),
                       *kettle_table().materials[3:]),
        )  # fmt: skip


def test_the_energy_of_a_cell_at_a_temperature_is_refused_outside_its_material():
    table = kettle_table()
    assert table.energy("water", 20.0) == 2 * 30 and table.energy("ice", -100.0) == 0
    with pytest.raises(ValueError, match=r"temperature 150 lies outside the range its phase "
                       r"changes leave 'water' \(0..100 degrees\)"):  # fmt: skip
        table.energy("water", 150.0)
    with pytest.raises(ValueError, match=r"'void' has no temperature of its own"):
        table.energy("void", 20.0)


def test_a_reactions_heat_round_trips_and_is_refused_where_nothing_holds_heat():
    table = kettle_table().with_reactions(Reaction(("ice", "steam"), ("water", "water"), heat=-12))
    assert MaterialTable.from_dict(table.to_dict()) == table
    assert table.without_heat().reactions[0].heat == 0
    with pytest.raises(ValueError, match=r"heat must be an integer of energy units in -255..255"):
        Reaction(("ice", "steam"), ("water", "water"), heat=300)
    with pytest.raises(ValueError, match=r"got 2.5"):
        Reaction(("ice", "steam"), ("water", "water"), heat=2.5)
    dry = materials.default().with_material(materials.LAVA).with_material(materials.STONE)
    with pytest.raises(ValueError, match=r"lava \+ water -> stone \+ gas: heat 5 needs a table "
                       r"with heat"):  # fmt: skip
        dry.with_reactions(Reaction(("lava", "water"), ("stone", "gas"), heat=5))
