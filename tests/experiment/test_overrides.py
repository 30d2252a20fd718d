"""``--plant`` overrides: parsing, labels, and what they change in the plant settings."""
from __future__ import annotations

import pytest

from rtmd.experiment.overrides import PlantOverrides, parse_plant_overrides
from rtmd.plant.thermal import PlantSettings


def test_every_key_reaches_its_plant_setting(mold) -> None:
    o = parse_plant_overrides(["k=33", "ambient=15", "offsets=0.3,-0.2", "power=-10%", "failed=u3,U12",
                               "convection=nominal", "seed=4"])
    s = o.apply(PlantSettings(), mold)
    assert s.steel_conductivity_w_mk == 33.0 and s.ambient_c == 15.0
    assert s.sensor_offsets_c == (0.3, -0.2) + (0.0,) * 12
    assert s.heater_power_scale == pytest.approx(0.9)
    assert s.failed_heaters == ("U3", "U12") and s.convection == "nominal" and s.seed == 4
    assert o.label() == "k=33 ambient=15 offsets=+0.3,-0.2 power=-10% failed=U3,U12 convection=nominal seed=4"


def test_power_as_a_factor_and_nominal_label(mold) -> None:
    assert parse_plant_overrides(["power=0.8"]).heater_power_scale == 0.8
    assert parse_plant_overrides([]).label() == "nominal" and parse_plant_overrides([]).nominal
    assert PlantOverrides().apply(PlantSettings(seed=7), mold) == PlantSettings(seed=7)


@pytest.mark.parametrize("item, match", [
    ("k", "expected key=value"), ("rho=3", "unknown key 'rho'"), ("k=-1", "must be > 0"),
    ("ambient=warm", "not a number"), ("power=-200%", ">= 0"), ("convection=forced", "variable or nominal"),
    ("seed=1.5", "not an integer"), ("power=:0.9", "expected HEATER:FACTOR"), ("hscale=0", "must be > 0"),
    ("hscale=-120%", "must be > 0"),
])
def test_bad_items_are_named(item: str, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        parse_plant_overrides([item])


def test_unknown_heater_and_too_many_offsets_are_refused(mold) -> None:
    with pytest.raises(ValueError, match="unknown heater"):
        parse_plant_overrides(["failed=U99"]).apply(PlantSettings(), mold)
    with pytest.raises(ValueError, match="15 values for 14"):
        parse_plant_overrides(["offsets=" + ",".join(["0.1"] * 15)]).apply(PlantSettings(), mold)


def test_per_heater_power_and_convection_scale(mold) -> None:
    o = parse_plant_overrides(["power=-5%", "power=U12:-10%,u17:0.8", "hscale=+20%"])
    s = o.apply(PlantSettings(), mold)
    scale = dict(zip(mold.heater_ids, s.heater_power_scale, strict=True))
    assert scale["U12"] == pytest.approx(0.95 * 0.9) and scale["U17"] == pytest.approx(0.95 * 0.8)
    assert all(v == pytest.approx(0.95) for h, v in scale.items() if h not in ("U12", "U17"))
    assert s.convection_scale == pytest.approx(1.2)
    assert o.label() == "power=-5% power=U12:-10%,U17:-20% hscale=+20%"
    with pytest.raises(ValueError, match="unknown heater"):
        parse_plant_overrides(["power=U99:0.9"]).apply(PlantSettings(), mold)
