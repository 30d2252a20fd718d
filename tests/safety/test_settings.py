"""Safety settings: defaults valid, every bad value named."""
from __future__ import annotations

import pytest

from rtmd.safety.interlocks import Supervisor
from rtmd.safety.settings import SafetySettingsError, check_settings_for_mold, load_safety_settings


def test_defaults_are_the_documented_ones():
    s = load_safety_settings()
    assert s.overtemp_limit_c == 220.0 and s.min_healthy_control == 4 and s.open_min_duty == 0.2
    assert s.runaway_window_s is None  # derived from the mold's dynamics


@pytest.mark.parametrize("field, value", [
    ("overtemp_limit_c", 500.0), ("min_healthy_control", 0), ("tick_s", 0.0), ("jump_limit_c", -1.0),
    ("runaway_window_s", 10.0), ("unknown_field", 1),
])
def test_out_of_range_or_unknown_is_named(field, value):
    with pytest.raises(SafetySettingsError, match=f"safety.{field}"):
        load_safety_settings({field: value})


def test_inconsistent_combinations_are_refused():
    with pytest.raises(SafetySettingsError, match="deviation_alarm_s"):
        load_safety_settings({"deviation_warning_s": 600.0, "deviation_alarm_s": 300.0})
    with pytest.raises(SafetySettingsError, match="current_near_zero_fraction"):
        load_safety_settings({"open_min_duty": 0.1, "current_near_zero_fraction": 0.2})


def test_frozen_span_is_the_longer_of_the_plant_window_and_the_tick_count():
    # 60 s and 60 ticks agree at the 1 s tick; at 10 s the tick count wins (600 s, 61 readings);
    # an explicit longer plant window still wins over the count
    assert load_safety_settings().frozen_span_s == 60.0
    ten = {"tick_s": 10.0, "heartbeat_timeout_s": 20.0}
    assert load_safety_settings(ten).frozen_span_s == 600.0
    assert load_safety_settings({**ten, "frozen_window_s": 900.0}).frozen_span_s == 900.0
    assert load_safety_settings({**ten, "frozen_min_ticks": 30}).frozen_span_s == 300.0
    with pytest.raises(SafetySettingsError, match="safety.frozen_min_ticks"):
        load_safety_settings({"frozen_min_ticks": 1})


def test_current_window_adds_wall_time_lag_at_the_time_scale():
    # two 2 s PWM cycles, plus 0.5 s of wall time: 0.5 plant s at S = 1, 50 plant s at S = 100
    assert load_safety_settings().current_window_s == pytest.approx(4.5)
    assert load_safety_settings({"time_scale": 100.0}).current_window_s == pytest.approx(54.0)
    assert load_safety_settings({"current_lag_wall_s": 0.0, "current_lag_pwm_cycles": 3}).current_window_s == 6.0
    with pytest.raises(SafetySettingsError, match="safety.time_scale"):
        load_safety_settings({"time_scale": 0.0})


# ---------------------------------------------------------------- settings against the mold
def test_a_control_channel_listed_as_unfitted_is_refused_naming_the_key_and_the_channel(mold):
    # T1 is a control sensor of the reference mold: it feeds the observer and the controller
    with pytest.raises(SafetySettingsError) as err:
        check_settings_for_mold(load_safety_settings({"unfitted_channels": ["T7", "T1"]}), mold)
    text = str(err.value)
    assert text.startswith("safety.unfitted_channels: T1 is a control channel")
    assert "T7" not in text.split("(control:")[0]  # the auxiliary channel is not the complaint
    # the supervisor refuses it too, with the same message
    with pytest.raises(ValueError, match=r"safety\.unfitted_channels: T1 is a control channel"):
        Supervisor(load_safety_settings({"unfitted_channels": ["T1"]}), mold)


def test_auxiliary_channels_can_be_unfitted_and_unknown_ones_are_named(mold):
    aux = [mold.sensor_ids[i] for i in mold.auxiliary_indices]
    assert aux == [f"T{i}" for i in range(7, 15)]
    check_settings_for_mold(load_safety_settings({"unfitted_channels": aux}), mold)  # molding (S2)
    with pytest.raises(SafetySettingsError, match=r"safety\.unfitted_channels: unknown channel\(s\) T15"):
        check_settings_for_mold(load_safety_settings({"unfitted_channels": ["T15"]}), mold)


def test_more_healthy_control_sensors_than_the_mold_has_is_refused_with_both_numbers(mold):
    n_control = len(mold.control_indices)
    assert n_control == 6
    check_settings_for_mold(load_safety_settings({"min_healthy_control": n_control}), mold)
    with pytest.raises(SafetySettingsError,
                       match=r"safety\.min_healthy_control: 7 exceeds the 6 control sensors of mold"):
        check_settings_for_mold(load_safety_settings({"min_healthy_control": 7}), mold)


def test_an_overtemp_limit_above_the_molds_maximum_is_refused_naming_both_keys(mold):
    assert mold.limits.max_temperature_c == 230.0
    check_settings_for_mold(load_safety_settings({"overtemp_limit_c": 230.0}), mold)
    with pytest.raises(SafetySettingsError) as err:
        check_settings_for_mold(load_safety_settings({"overtemp_limit_c": 399.0}), mold)
    assert str(err.value) == ("safety.overtemp_limit_c: 399 C is above the maximum temperature of mold "
                              f"{mold.name} (limits.max_temperature_c = 230 C)")


def test_recipe_margin_is_a_setting_with_a_documented_default():
    assert load_safety_settings().recipe_margin_c == 10.0
    with pytest.raises(SafetySettingsError, match="safety.recipe_margin_c"):
        load_safety_settings({"recipe_margin_c": -1.0})
