"""Beverloo's law over wide orifices (validate.silo_wide)."""

import json

from grainfall import cli
from grainfall.validate import silo_wide


def test_each_orifice_gets_a_silo_wide_and_tall_enough_for_it():
    assert silo_wide.geometry(4.0, quick=False) == (14, 56)
    assert silo_wide.geometry(16.0, quick=False) == (28, 72)
    assert silo_wide.geometry(12.0, quick=True) == (21, 54)


def test_the_rate_grows_with_the_orifice_and_the_report_gives_the_fit_and_the_drift(tmp_path):
    assert cli.main(["validate", "--quick", "--out", str(tmp_path), "--only", "silo-wide"]) == 0
    beverloo, fill = json.loads((tmp_path / "results.json").read_text())
    assert beverloo["name"] == "silo-wide-beverloo" and fill["name"] == "silo-wide-fill-height"
    rates = beverloo["data"]["rates"]
    assert beverloo["data"]["diameters"] == [4.0, 8.0, 12.0]
    assert rates[0] < rates[1] < rates[2] and 1.0 < beverloo["value"] < 4.0
    assert "k = 0 the exponent" in beverloo["note"] and "from 8 to 12" in beverloo["note"]
    assert 0.3 < fill["value"] < 1.5 and "by orifice 4:" in fill["note"]
    for name in ("silo-wide-beverloo", "silo-wide-fill-height"):
        assert (tmp_path / f"{name}.png").stat().st_size > 1000
