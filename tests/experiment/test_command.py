"""``rtmd experiment`` and ``rtmd demo`` from the command line."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, build_parser, main


def test_parser_takes_the_documented_forms() -> None:
    p = build_parser()
    a = p.parse_args(["experiment", "S1", "--controller", "pid", "--plant", "k=33", "ambient=15",
                      "--resolution", "test", "--json", "r.json", "--report", "docs/results.md"])
    assert (a.target, a.controller, a.plant, a.resolution) == ("S1", ["pid"], ["k=33", "ambient=15"], "test")
    assert a.json == Path("r.json") and a.report == Path("docs/results.md")
    assert p.parse_args(["experiment", "robustness", "--scenario", "S1"]).scenario == ["S1"]
    assert p.parse_args(["experiment", "all"]).controller == ["all"]
    assert p.parse_args(["experiment", "robustness", "--controller", "symmetric", "pid", "--case", "offsets",
                         "--case", "combined"]).case == ["offsets", "combined"]
    with pytest.raises(SystemExit):
        p.parse_args(["experiment", "S3"])


def test_bad_plant_override_fails_before_any_run(capsys, tmp_path: Path) -> None:
    status = main(["experiment", "S1", "--plant", "rho=3", "--out", str(tmp_path / "out")])
    assert status == EXIT_USER_ERROR
    assert "unknown key 'rho'" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(("argv", "message"), [
    (["robustness", "--case", "conductivity 99"], "--case 'conductivity 99' matches no case; the cases are: nominal;"),
    (["S1", "--case", "nominal"], "--case selects robustness cases"),
])
def test_bad_case_or_controller_selection_fails_before_any_run(capsys, tmp_path: Path, argv: list[str],
                                                                message: str) -> None:
    status = main(["experiment", *argv, "--out", str(tmp_path / "out")])
    assert status == EXIT_USER_ERROR
    assert message in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


@pytest.mark.slow
def test_report_command_writes_page_figures_json_and_csv(tmp_path: Path) -> None:
    page = tmp_path / "docs" / "results.md"
    status = main(["experiment", "S1", "--controller", "symmetric", "--report", str(page),
                   "--json", str(tmp_path / "r.json"), "--out", str(tmp_path / "out")])
    assert status == 0
    text = page.read_text()
    # the default symmetric MPC weighs the cavity surface (issue 17): its runs are named "+ field"
    assert "| S1 | symmetric + field | true |" in text and "figures/S1-symmetric-field-tracking.png" in text
    for name in ("S1-symmetric-field-tracking.png", "S1-symmetric-field-final-hold.png", "S1-spread.png"):
        assert (page.parent / "figures" / name).stat().st_size > 0
    assert (tmp_path / "out" / "S1-symmetric-field.csv").stat().st_size > 0
    doc = json.loads((tmp_path / "r.json").read_text())
    run = doc["runs"][0]
    assert (run["scenario"], run["controller"], run["t_f_s"], run["field_cost"]) == ("S1", "symmetric", 20000.0, True)
    assert run["from_true_temperatures"]["rmse_avg_global_c"] < 1.48  # the paper's symmetric MPC


def test_parser_takes_the_field_forms() -> None:
    p = build_parser()
    a = p.parse_args(["experiment", "floor", "--hold", "180", "--hold", "150", "--json", "f.json"])
    assert (a.target, a.hold, a.json) == ("floor", [180.0, 150.0], Path("f.json"))
    b = p.parse_args(["experiment", "S1", "--controller", "symmetric", "--field-cost", "--field-spread-weight", "30"])
    assert b.field_cost and b.field_spread_weight == 30.0
    assert not p.parse_args(["experiment", "S2"]).field_cost


def test_robustness_runs_the_controllers_asked_for_on_the_sets_plants(monkeypatch, tmp_path: Path) -> None:
    """``--controller`` with 'robustness' picks the controllers run on the set's plants (one the set
    does not list, such as the standard MPC, included); without it, the set's own run."""
    import rtmd.experiment.robustness as robustness

    asked: list[tuple[str, ...]] = []

    def fake_run(*, controllers, **_kw):
        asked.append(tuple(controllers))
        return []

    monkeypatch.setattr(robustness, "run_robustness", fake_run)
    for argv in (["--controller", "standard", "pid"], []):
        main(["experiment", "robustness", "--case", "nominal", "--scenario", "S2", "--out", str(tmp_path / "o"),
              "--no-figures", *argv])
    assert asked == [("standard", "pid"), robustness.ROBUSTNESS_SETS["family"][1]]
