"""Tables, CSV, JSON and the results page from runs with known figures."""
from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from rtmd.core.indicators import INDICATOR_KEYS
from rtmd.experiment import report as rep
from rtmd.experiment.harness import BenchSettings
from rtmd.experiment.overrides import parse_plant_overrides
from rtmd.experiment.targets import check_targets
from tests.experiment.conftest import fake_run


def test_rows_put_the_papers_figures_beside_the_runs_it_has() -> None:
    rows = rep.table_rows([fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4)), fake_run("S1", "pid", (1, 2, 3, 4))])
    assert [(r.controller, r.source) for r in rows] == [
        ("symmetric", "true"), ("symmetric", "readings"), ("symmetric", "paper"), ("pid", "true"), ("pid", "readings")]
    assert rows[0].values == (0.1, 0.2, 0.3, 0.4) and rows[1].values == pytest.approx((0.11, 0.21, 0.31, 0.41))
    assert rows[2].values == (0.69, 0.76, 1.48, 2.95) and rows[2].energy_kwh is None
    # a run on an overridden plant is not the paper's experiment: no paper row
    k33 = fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4), overrides=parse_plant_overrides(["k=33"]))
    assert [r.source for r in rep.table_rows([k33])] == ["true", "readings"]


def test_markdown_table_shows_two_decimals_and_the_cure_in_s2_only() -> None:
    text = rep.markdown_table(rep.table_rows([fake_run("S2", "symmetric", (0.123, 0.2, 0.3, 0.4), cure=0.95)]))
    lines = text.splitlines()
    assert lines[0].startswith("| scenario | controller | source | avg,stat")
    assert "| S2 | symmetric | true | 0.12 | 0.20 | 0.30 | 0.40 | 0.80 | 1.00 | 0.20 | 0.950 |" in lines
    assert "| S2 | symmetric | paper | 0.27 | 0.35 | 1.17 | 3.34 | - | - | - | - |" in lines
    s1 = rep.markdown_table(rep.table_rows([fake_run("S1", "pid", (1, 1, 1, 1))]))
    assert s1.splitlines()[2].endswith("| - |")


def test_csv_has_one_row_per_sample_and_every_channel(tmp_path: Path) -> None:
    r = fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4))
    path = rep.write_run_csv(r, tmp_path / "run.csv")
    rows = list(csv.DictReader(path.open()))
    assert len(rows) == r.samples.t_s.size
    assert rows[1]["t_s"] == "10.0" and rows[1]["T14_true_c"] == "100.0000" and rows[1]["U20_duty"] == "0.5000"
    assert rows[2]["energy_kwh"] == "0.20000"
    assert not list(tmp_path.glob(".*tmp*"))


def test_json_is_one_object_per_run_keyed_after_the_indicators(tmp_path: Path) -> None:
    runs = [fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4)), fake_run("S2", "symmetric", (1, 2, 3, 4), cure=0.93)]
    doc = json.loads(rep.write_json(runs, tmp_path / "r.json", extra={"note": 1}).read_text())
    assert [(o["scenario"], o["controller"]) for o in doc["runs"]] == [("S1", "symmetric"), ("S2", "symmetric")]
    for o in doc["runs"]:
        assert set(INDICATOR_KEYS) <= set(o["from_readings"])
        assert set(INDICATOR_KEYS) <= set(o["from_true_temperatures"])
    assert doc["runs"][1]["degree_of_cure"] == 0.93
    assert doc["runs"][0]["from_true_temperatures"]["rmse_ref_global_c"] == 0.4
    assert doc["paper"]["S1/symmetric"]["rmse_avg_stat_c"] == 0.69 and doc["note"] == 1


def test_slug_names_the_overrides() -> None:
    r = fake_run("S1", "pid", (1, 1, 1, 1), overrides=parse_plant_overrides(["k=35.5", "failed=U3"]))
    assert rep.run_slug(r) == "S1-pid-k=35.5_failed=U3"
    assert rep.run_slug(fake_run("S2", "symmetric", (1, 1, 1, 1))) == "S2-symmetric"


def test_results_page_has_targets_tables_and_figure_links() -> None:
    runs = [fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4)), fake_run("S1", "pid", (1, 2, 3, 4))]
    page = rep.results_page(command="rtmd experiment S1", bench=BenchSettings(), results=runs,
                            figures={"S1-symmetric": ["figures/S1-symmetric-tracking.png"]},
                            comparison_figures={"S1": "figures/S1-spread.png"}, checks=check_targets(runs))
    assert page.startswith("# Results") and "`rtmd experiment S1`" in page
    assert "- met: S1, T1..T14 true: symmetric MPC below the PID on every indicator." in page
    assert "![S1-symmetric](figures/S1-symmetric-tracking.png)" in page and "figures/S1-spread.png" in page
    assert "| S1 | symmetric | paper | 0.69 |" in page
    assert "## Alarms raised by the safety layer during the runs\n\nnone" in page


def test_robustness_page_shows_the_cavity_surface_of_each_run_with_its_rom() -> None:
    import dataclasses

    from rtmd.core.indicators import SurfaceIndicators
    from rtmd.experiment.robustness import RobustnessCase

    true = SurfaceIndicators(spread_stat_c=0.19, spread_global_c=0.54, range_stat_c=0.81, range_max_c=5.2,
                             range_max_ramp_c=5.2, n_nodes=480)
    est = dataclasses.replace(true, spread_stat_c=0.17)
    r = dataclasses.replace(fake_run("S1", "symmetric", (0.1, 0.2, 0.3, 0.4)), surface_true=true, surface_est=est,
                            field_error_holds_rms_c=0.12, field_error_holds_max_c=0.5, field_error_holds_z_rms=0.9,
                            rom="rtmd/data/reference_rom_linearised", controller_settings={"field_cost": True},
                            field_cost=True)
    page = rep.robustness_page(command="rtmd experiment robustness", bench=BenchSettings(),
                               pairs=[("nominal", r)], cases=[RobustnessCase("nominal", ())])
    assert "## Cavity surface (issue 17)" in page
    assert ("| nominal | S1 | reference_rom_linearised | symmetric + field | true | 0.19 | 0.54 | 0.81 | 5.20 | 5.20"
            in page)
    assert "| estimate | 0.17 |" in page and "| 0.12 | 0.50 | 0.90 |" in page
    plain = dataclasses.replace(r, surface_true=None, surface_est=None)
    assert "Cavity surface" not in rep.robustness_page(command="x", bench=BenchSettings(), pairs=[("nominal", plain)],
                                                       cases=[RobustnessCase("nominal", ())])
