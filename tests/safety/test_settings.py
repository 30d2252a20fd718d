"""Safety settings: defaults valid, every bad value named."""
from __future__ import annotations

import pytest

from rtmd.safety.settings import SafetySettingsError, load_safety_settings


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
