"""The dam break's surge front against Martin and Moyce (validate.surge)."""

import json

import numpy as np

from grainfall import cli
from grainfall.materials import default
from grainfall.validate import surge

WATER = default().id("water")


def test_the_front_is_the_median_row_reach_along_the_floor():
    cells = np.zeros((3, 3, 10), np.uint8)
    cells[0, :, :4] = WATER
    cells[0, 1, 7] = WATER  # one row's droplet ahead of the rest
    cells[1, :, 9] = WATER  # water in the air is no front
    assert surge.front(cells) == 4.0


def test_martin_and_moyces_own_curve_departs_by_nothing():
    t, z = surge.MARTIN_MOYCE.T
    assert surge.departure(t, z) == 0.0
    assert np.isclose(surge.departure(t, 1.1 * z), 0.1)


def test_a_collapsing_column_runs_three_widths_along_the_floor_and_the_report_says_how_slow(
    tmp_path,
):
    times, fronts = surge.surge(8, backend="cpu")
    assert fronts[0] == 1 and fronts[-1] >= 4 and times[-1] < 12  # three widths, not the cap
    assert np.all(np.diff(fronts) >= -0.25)
    assert cli.main(["validate", "--quick", "--out", str(tmp_path), "--only", "dam-break"]) == 0
    (result,) = json.loads((tmp_path / "results.json").read_text())
    assert result["name"] == "dam-break" and not result["passed"]  # no sideways momentum yet
    assert "levelling pass" in result["note"] and (tmp_path / "dam-break.png").stat().st_size > 1000
