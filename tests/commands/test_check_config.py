"""`rtmd check-config FILE`: what it refuses, with the key (and the file or channel) named; exit 2."""
from __future__ import annotations

from pathlib import Path

import pytest

from rtmd.cli import EXIT_USER_ERROR, main

EXAMPLE = Path(__file__).resolve().parents[2] / "rtmd" / "data" / "config" / "example.toml"


def _config(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "rtmd.toml"
    path.write_text(text)
    return path


def _check(path: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(["check-config", str(path)])
    out = capsys.readouterr()
    return code, out.out, out.err


def test_the_example_config_passes(capsys: pytest.CaptureFixture[str]) -> None:
    code, out, err = _check(EXAMPLE, capsys)
    assert code == 0 and f"{EXAMPLE}: ok" in out and err == ""


def test_an_unfitted_control_channel_is_refused_naming_the_key_and_the_channel(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _config(tmp_path, '[safety]\nunfitted_channels = ["T1", "T9"]\n')
    code, out, err = _check(path, capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert "safety.unfitted_channels: T1 is a control channel" in err


def test_more_healthy_control_sensors_than_the_mold_has_is_refused(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code, _, err = _check(_config(tmp_path, "[safety]\nmin_healthy_control = 9\n"), capsys)
    assert code == EXIT_USER_ERROR
    assert "safety.min_healthy_control: 9 exceeds the 6 control sensors" in err


def test_a_typo_in_the_backend_options_is_refused_by_check_config(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _config(tmp_path, '[station]\nbackend = "modbus"\n[station.options]\nhots = "127.0.0.1"\n')
    code, out, err = _check(path, capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert f"invalid configuration {path}:" in err
    assert "station.options.hots: unknown option for backend modbus; known: host, port, " in err


HOT_RECIPE = 'name = "hot"\n[[segments]]\nkind = "ramp"\nname = "up"\ntarget_c = 300.0\nrate_c_per_min = 2.0\n' \
             '[[segments]]\nkind = "end"\n'


def test_recipes_of_the_directory_are_checked_against_the_limits_naming_file_segment_and_field(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "hot.toml").write_text(HOT_RECIPE)
    (recipes / "inf.toml").write_text(HOT_RECIPE.replace("rate_c_per_min = 2.0", "rate_c_per_min = inf"))
    code, out, err = _check(_config(tmp_path, f'[recipes]\ndirectory = "{recipes}"\n'), capsys)
    assert code == EXIT_USER_ERROR and out == ""
    assert (f"recipes.directory: {recipes / 'hot.toml'}: recipe hot breaks the limits:\n"
            "  segments[0] (up).target_c: 300 C is above 210 C, safety.overtemp_limit_c 220 C minus "
            "safety.recipe_margin_c 10 C") in err
    assert f"recipes.directory: {recipes / 'inf.toml'}: invalid recipe {recipes / 'inf.toml'}:" in err
    assert "segments[0] (ramp).rate_c_per_min: Input should be a finite number" in err


def test_the_autostart_recipe_is_checked_and_a_valid_directory_passes(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    recipes = tmp_path / "recipes"
    recipes.mkdir()
    (recipes / "mild.toml").write_text(HOT_RECIPE.replace('"hot"', '"mild"').replace("300.0", "150.0"))
    path = _config(tmp_path, f'[recipes]\ndirectory = "{recipes}"\n[service]\nautostart_recipe = "S2"\n')
    code, out, _ = _check(path, capsys)
    assert code == 0 and out.rstrip().endswith("recipes S2, mild)")
    # the limit lowered under S2's 185 C cure: the autostart recipe is refused, by its key
    path = _config(tmp_path, '[service]\nautostart_recipe = "S2"\n[safety]\novertemp_limit_c = 190.0\n')
    code, _, err = _check(path, capsys)
    assert code == EXIT_USER_ERROR
    assert "service.autostart_recipe: recipe S2 breaks the limits:" in err
    assert "segments[3] (ramp to 185).target_c: 185 C is above 180 C" in err


def test_an_overtemp_limit_above_the_molds_maximum_is_refused(tmp_path: Path, capsys) -> None:
    code, _, err = _check(_config(tmp_path, "[safety]\novertemp_limit_c = 399.0\n"), capsys)
    assert code == EXIT_USER_ERROR
    assert "safety.overtemp_limit_c: 399 C is above the maximum temperature of mold reference-rtm-400x300 " \
           "(limits.max_temperature_c = 230 C)" in err
