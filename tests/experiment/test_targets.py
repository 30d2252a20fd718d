"""The issue's targets, robustness verdicts and reproducibility spread on runs with known figures."""
from __future__ import annotations

import pytest

from rtmd.experiment.overrides import parse_plant_overrides
from rtmd.experiment.reproducibility import reproducibility_spread
from rtmd.experiment.robustness import ROBUSTNESS_CASES, robustness_verdicts
from rtmd.experiment.targets import check_targets
from tests.experiment.conftest import fake_run


def _main(sym1=(0.5, 0.6, 1.0, 2.0), ext1=(1.0, 1.0, 1.5, 3.0), std1=(1.5, 1.5, 2.0, 4.0), pid1=(2.0, 2.0, 3.0, 5.0),
          sym2=(0.2, 0.3, 1.0, 3.0), hold2=1.5, cure=0.95):
    return [fake_run("S1", "symmetric", sym1), fake_run("S1", "extended", ext1), fake_run("S1", "standard", std1),
            fake_run("S1", "pid", pid1), fake_run("S2", "symmetric", sym2, hold_dev_c=hold2, cure=cure)]


def test_all_targets_met_on_runs_that_meet_them() -> None:
    checks = check_targets(_main())
    met = {c.name: c.passed for c in checks}
    assert all(v for k, v in met.items() if not k.startswith(("robustness", "reproducibility")))
    assert met["robustness"] is None and met["reproducibility across solver settings"] is None
    first = checks[0]
    assert "avg,stat 0.50 vs 0.69 (-0.19)" in first.detail


@pytest.mark.parametrize("kwargs, missed", [
    ({"sym1": (0.7, 0.6, 1.0, 2.0)}, "at or below the paper's symmetric"),           # 0.70 > 0.69
    ({"pid1": (2.0, 2.0, 3.0, 1.9)}, "below the PID on every indicator"),            # PID ref,global lower
    ({"ext1": (1.0, 1.0, 2.1, 3.0)}, "symmetric <= extended <= standard"),           # ext avg,global > std
    ({"sym2": (0.2, 0.36, 1.0, 3.0)}, "molding figures"),                           # 0.36 > 0.35
    ({"hold2": 2.04}, "within 2 C"),
    ({"cure": 0.89}, "degree of cure"),
])
def test_each_miss_is_reported(kwargs, missed: str) -> None:
    checks = check_targets(_main(**kwargs))
    failed = [c.name for c in checks if c.passed is False]
    assert len(failed) == 1 and missed in failed[0]


def test_missing_runs_are_not_evaluated_rather_than_passed() -> None:
    checks = check_targets([fake_run("S1", "symmetric", (0.1, 0.1, 0.1, 0.1))])
    assert [c.passed for c in checks][:3] == [True, None, None]


def test_robustness_verdicts_band_and_pid() -> None:
    k33 = parse_plant_overrides(["k=33"])
    pairs = [("nominal", fake_run("S1", "symmetric", (0.2, 0.2, 0.5, 0.5), hold_dev_c=2.9)),
             ("nominal", fake_run("S1", "pid", (1, 1, 1, 1))),
             ("k33", fake_run("S1", "symmetric", (0.2, 0.2, 1.2, 0.5), hold_dev_c=3.1, overrides=k33)),
             ("k33", fake_run("S1", "pid", (1, 1, 1, 1), overrides=k33))]
    v = {x.case: x for x in robustness_verdicts(pairs)}
    assert v["nominal"].within_band and v["nominal"].below_pid
    assert not v["k33"].within_band and v["k33"].below_pid is False
    checks = {c.name: c for c in check_targets([], robustness=list(v.values()))}
    band = next(c for n, c in checks.items() if "within 3 C" in n)
    assert band.passed is False and "worst 3.10 C (k33, S1; 1.55 C once Np Ts" in band.detail
    assert "outside: k33 S1 3.10 C (1.55 settled)" in band.detail


def test_reproducibility_spread_is_the_largest_difference_from_the_first_run() -> None:
    runs = [fake_run("S1", "standard", (1.0, 1.0, 2.0, 3.0)), fake_run("S1", "standard", (1.01, 1.0, 2.0, 3.0)),
            fake_run("S1", "standard", (0.97, 1.0, 2.0, 3.06))]
    s = reproducibility_spread(runs)
    assert s.per_indicator_c["rmse_avg_stat_c"] == pytest.approx(0.03)
    assert s.per_indicator_c["rmse_ref_global_c"] == pytest.approx(0.06)
    assert s.worst_c == pytest.approx(0.12)  # max deviation = 2 x ref,global in the fakes
    assert not s.within_tolerance


def test_the_robustness_set_is_the_issues() -> None:
    labels = [c.overrides.label() for c in ROBUSTNESS_CASES]
    assert labels == ["nominal", "k=33", "k=35.5", "ambient=15", "ambient=30",
                      "offsets=+0.3,-0.2,+0.4,-0.3,+0.2,-0.4", "power=-10%", "failed=U3"]


def test_ramp_power_budget_follows_the_heater_power_and_the_loss() -> None:
    """Nominal: the mold's 10.6 kW suffice for 2 C/min to 180 C; at -10 % (9.54 kW) they do not.

    Independent check of the needed power: total heat capacity (steel block mass x c, from the
    plant's capacities) x 2 C/min plus a loss that must lie between the 1D estimate's order of
    1 kW and 2 kW at 180 C (docs/benchmarks.md: 1,682 W).
    """
    from rtmd.experiment.robustness import ramp_power_budget

    nominal = ramp_power_budget("S1", parse_plant_overrides([]))
    weak = ramp_power_budget("S1", parse_plant_overrides(["power=-10%"]))
    failed = ramp_power_budget("S1", parse_plant_overrides(["failed=U3"]))
    assert nominal.available_w == pytest.approx(10_600.0)
    assert weak.available_w == pytest.approx(0.9 * 10_600.0)
    assert failed.available_w == pytest.approx(10_600.0 - 500.0)
    assert nominal.rate_c_per_min == 2.0 and nominal.hold_c == 180.0
    assert 8_900.0 < nominal.needed_w < 10_300.0
    assert nominal.feasible and not weak.feasible
    assert weak.needed_w == pytest.approx(nominal.needed_w)  # power does not change the need


def test_an_infeasible_ramp_is_named_in_the_band_verdict() -> None:
    weak = parse_plant_overrides(["power=-10%"])
    pairs = [("weak", fake_run("S1", "symmetric", (0.2, 0.2, 0.5, 0.5), hold_dev_c=5.0, overrides=weak))]
    checks = check_targets([], robustness=robustness_verdicts(pairs))
    band = next(c for c in checks if "within 3 C" in c.name)
    assert band.passed is False
    assert "ramp infeasible: 2 C/min to 180 C needs" in band.detail and "the heaters give 9.54 kW" in band.detail
