"""Torricelli's jet: where water from a hole in a tank's side lands (validate.jet)."""

import json

import numpy as np

from grainfall import cli
from grainfall.materials import default
from grainfall.validate import jet

WATER = default().id("water")


def test_the_jet_tank_has_one_hole_a_full_head_and_a_clear_floor():
    cells, wall, (emit, drain) = jet.tank(height=10, head=6, reach=30)
    holes = np.argwhere(cells[:, :, wall] == 0)
    assert len(holes) == jet.HOLE**2 and set(holes[:, 0]) == {9, 10}
    water = (cells[:, :, :wall] == WATER).any(axis=(1, 2))
    assert water[7:16].all() and not water[16:].any()  # up to 6 over the hole's middle
    assert emit.action == "emit" and emit.region[0] == slice(16, 17)
    assert drain.action == "drain" and not cells[0, :, wall + 1 :].any()


def test_water_from_a_hole_lands_nearer_than_torricellis_jet_and_momentum_carries_it_out(tmp_path):
    lands, seen = jet.landing(12, 12, 400, backend="cpu")
    still, _ = jet.landing(12, 12, 400, backend="cpu", materials=default())
    assert seen.sum() > 0 and still < lands < 2 * np.sqrt(12 * 12)
    assert (
        cli.main(["validate", "--quick", "--out", str(tmp_path), "--only", "torricelli-jet"]) == 0
    )
    (result,) = json.loads((tmp_path / "results.json").read_text())
    assert result["name"] == "torricelli-jet" and not result["passed"]  # no sideways momentum yet
    assert (
        "no sideways speed" in result["note"]
        and (tmp_path / "torricelli-jet.png").stat().st_size > 1000
    )
