"""`rtmd recipe check FILE [--config FILE]`: timeline, power per ramp, limits; exit 0 valid, 2 invalid."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, main
from rtmd.safety.runaway import mold_thermal_dynamics

BAD = """name = "bad"
[[segments]]
kind = "ramp"
name = "fast"
target_c = 100.0
duration_s = 600.0
[[segments]]
kind = "ramp"
name = "too hot"
target_c = 300.0
rate_c_per_min = 2.0
[[segments]]
kind = "end"
"""


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


def _row(out: str, name: str) -> list[str]:
    """The columns after the segment's name: kind, start s, end s, from C, to C, rate, power ..."""
    m = next(m for line in out.splitlines() if (m := re.match(rf"\s+\d+\s+{re.escape(name)}\s+(.*)$", line)))
    return m.group(1).split()


def test_s1_is_valid_with_its_timeline_and_the_power_each_ramp_needs(mold, capsys) -> None:
    code, out, err = _run(["recipe", "check", "S1"], capsys)
    assert code == 0 and err == "" and out.rstrip().endswith("valid: within the limits")
    # ramp 1: 23 -> 120 C at 2 C/min = 2910 s; ramp 2: 120 -> 180 C from 10000 s, 1800 s
    assert _row(out, "ramp to 120")[:6] == ["ramp", "0", "2910", "23.0", "120.0", "+2.00"]
    assert _row(out, "ramp to 180")[:6] == ["ramp", "10000", "11800", "120.0", "180.0", "+2.00"]
    assert _row(out, "hold 180") == ["hold", "11800", "20000", "180.0", "180.0"]
    # the power of the ramp to 180 C against the lumped energy balance C r + L(180 C) of docs/safety.md
    dyn = mold_thermal_dynamics(mold)
    lumped_w = dyn.heat_capacity_j_k * 2.0 / 60.0 + float(dyn.loss_w(180.0))
    needed_kw, unit, percent, sign = _row(out, "ramp to 180")[6:]
    assert unit == "kW" and sign == "%)"
    assert float(needed_kw) * 1e3 == pytest.approx(lumped_w, rel=0.02)
    assert 85 <= float(percent.strip("(")) <= 95  # the spec: the paper's ramps use 85 to 95 % of the installed power
    assert "installed 10.60 kW" in out


def test_a_recipe_breaking_the_limits_exits_2_naming_file_segment_and_field(tmp_path: Path, capsys) -> None:
    path = tmp_path / "bad.toml"
    path.write_text(BAD)
    code, out, err = _run(["recipe", "check", str(path)], capsys)
    assert code == EXIT_USER_ERROR
    lines = err.splitlines()
    assert lines == [
        f"rtmd recipe check: {path}: segments[0] (fast).duration_s: ramps at 7.7 C/min (23 -> 100 C over 600 s), "
        "faster than mold reference-rtm-400x300's limits.max_ramp_rate_c_per_min 2.5 C/min",
        f"rtmd recipe check: {path}: segments[1] (too hot).target_c: 300 C is above 210 C, "
        "safety.overtemp_limit_c 220 C minus safety.recipe_margin_c 10 C"]
    # the timeline is still printed: 77 C in 600 s needs far more than the 10.6 kW
    assert " ".join(_row(out, "fast")).endswith(": more than installed, the mold will lag this ramp")
    assert out.rstrip().endswith("invalid: 2 limit(s) broken")


def test_an_infinite_ramp_rate_is_refused_at_load_with_the_key(tmp_path: Path, capsys) -> None:
    path = tmp_path / "inf.toml"
    path.write_text(BAD.replace("rate_c_per_min = 2.0", "rate_c_per_min = inf"))
    code, out, err = _run(["recipe", "check", str(path)], capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert f"invalid recipe {path}:" in err
    assert "segments[1] (ramp).rate_c_per_min: Input should be a finite number" in err


def test_the_limits_of_a_config_apply(tmp_path: Path, capsys) -> None:
    # S2 cures at 185 C: a config with the over-temperature limit at 190 C leaves 180 C for recipes
    cfg = tmp_path / "rtmd.toml"
    cfg.write_text("[safety]\novertemp_limit_c = 190.0\n")
    code, _, err = _run(["recipe", "check", "S2", "--config", str(cfg)], capsys)
    assert code == EXIT_USER_ERROR
    assert "segments[3] (ramp to 185).target_c: 185 C is above 180 C, safety.overtemp_limit_c 190 C" in err
    cfg.write_text("[safety]\novertemp_limit_c = 300.0\n")
    code, _, err = _run(["recipe", "check", "S2", "--config", str(cfg)], capsys)
    assert code == EXIT_USER_ERROR and "safety.overtemp_limit_c: 300 C is above the maximum temperature" in err
