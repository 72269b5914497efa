"""The validation suite as users run it: the command line, its files, its verdicts."""

import json

import pytest

from grainfall import cli, validate
from grainfall.validate import Result

#: The experiments whose references the model meets: CI runs them strictly, so that no change
#: can make them worse unnoticed. The others miss: the dam break's surge and Torricelli's jet at
#: every size (a liquid keeps no sideways speed), the silo's wide orifices (the rate grows as
#: D^1.95 and falls as a wide silo empties), the hourglass at the quick size (0.90; it meets at
#: full size); the report says why.
MET = [
    "free-fall",
    "segregation",
    "cohesion",
    "silo",
    "repose",
    "repose-angles",
    "levelling",
    "u-tube",
    "torricelli",
    "stratification",
    "gas-rise",
    "conservation",
    "heat",
]


def test_quick_strict_run_of_the_experiments_the_model_meets(tmp_path, capsys):
    assert (
        cli.main(["validate", "--quick", "--strict", "--out", str(tmp_path), "--only", *MET]) == 0
    )
    results = json.loads((tmp_path / "results.json").read_text())
    names = [r["name"] for r in results]
    expands = {
        "repose-angles": [f"repose-{a:g}-{m}{r}" for a in (25, 35, 45, 60)
                          for m in ("collapse", "pour") for r in ("", "-round")],
        "repose": [f"repose-{name}-{m}" for name in ("sand", "gravel")
                   for m in ("collapse", "pour")],
        "heat": ["energy", "conduction", "stefan"],
        "silo": ["silo-fill-height", "silo-beverloo"],
    }  # fmt: skip
    assert names == [n for e in MET for n in expands.get(e, [e])]
    for r in results:
        assert set(r) >= {"name", "value", "unit", "reference", "tolerance", "passed", "source"}
        assert r["passed"] and (tmp_path / f"{r['name']}.png").stat().st_size > 1000
    report = (tmp_path / "report.md").read_text()
    assert "grainfall validate --quick" in report
    assert report.count("| meets |") == len(names) and "![levelling](levelling.png)" in report
    assert f"{len(names)} of {len(names)} meet their reference" in capsys.readouterr().out


def test_strict_exits_1_when_a_measurement_misses_and_the_report_says_why(tmp_path):
    args = ["validate", "--quick", "--out", str(tmp_path), "--only", "hourglass"]
    assert cli.main(args) == 0  # every experiment ran
    assert cli.main([*args, "--strict"]) == 1
    report = (tmp_path / "report.md").read_text()
    assert "**misses**" in report and "grains per step" in report


def test_a_report_elsewhere_links_its_plots_relative_to_itself(tmp_path):
    out, report = tmp_path / "plots", tmp_path / "physics.md"
    assert cli.main(["validate", "--quick", "--out", str(out), "--report", str(report),
                     "--only", "conservation"]) == 0  # fmt: skip
    assert "![conservation](plots/conservation.png)" in report.read_text()


def test_an_unknown_experiment_is_one_line_naming_the_known_ones(tmp_path, capsys):
    assert cli.main(["validate", "--out", str(tmp_path), "--only", "warp-drive"]) == 2
    err = capsys.readouterr().err.strip()
    assert "warp-drive" in err and "levelling" in err and len(err.splitlines()) == 1


def test_one_sided_verdicts():
    r = Result("x", 0.5, "", 1.0, 0.2, "", side="at most")
    assert r.passed and not Result("x", 0.5, "", 1.0, 0.2, "").passed
    assert not Result("x", 1.3, "", 1.0, 0.2, "", side="at most").passed
    assert Result("x", 1.3, "", 1.0, 0.2, "", side="at least").passed
    assert not Result("x", 0.7, "", 1.0, 0.2, "", side="at least").passed
    assert Result("x", 0.7, "", 1.0, 0.2, "", side="at least").bound == ">= 0.8"
    with pytest.raises(ValueError, match="side must be"):
        Result("x", 0.7, "", 1.0, 0.2, "", side="sideways")


def test_every_experiment_is_listed_with_its_module():
    assert set(validate.EXPERIMENTS) >= {"free-fall", "repose", "silo", "levelling", "u-tube"}
    with pytest.raises(ValueError, match="unknown experiment"):
        validate.run(["nope"])
