"""The mold definition loads, validates, and names the field of every inconsistency."""
from __future__ import annotations

from importlib import resources
from pathlib import Path

import pytest

from rtmd.mold import MoldDefinitionError, load_mold

REFERENCE_TEXT = resources.files("rtmd.data").joinpath("reference_mold.toml").read_text()


def _write(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "mold.toml"
    p.write_text(text)
    return p


def _replace_once(text: str, old: str, new: str) -> str:
    assert text.count(old) >= 1, old
    return text.replace(old, new, 1)


def test_reference_mold_matches_the_spec(mold):
    assert len(mold.heaters) == 20
    assert sum(mold.rated_power_w) == pytest.approx(10600.0)
    kinds = [h.kind for h in mold.heaters]
    assert kinds.count("cartridge") == 16 and kinds.count("belt") == 4
    assert len(mold.thermocouples.channels) == 14
    assert mold.control_indices == [0, 1, 2, 3, 4, 5]
    # mirror pairs of the paper's Eq. Sym_numeration, 0-based
    assert mold.mirror_pairs == [(0, 7), (1, 6), (2, 5), (3, 4), (8, 15), (9, 14), (10, 13), (11, 12),
                                 (16, 17), (18, 19)]
    # steel mass about 475 kg (two blocks + spacer ring around the cavity)
    st = mold.steel
    vol_mm3 = (st.x_mm[1] - st.x_mm[0]) * (st.y_mm[1] - st.y_mm[0]) * (st.z_mm[1] - st.z_mm[0])
    cav = mold.cavity
    vol_mm3 -= (cav.x_mm[1] - cav.x_mm[0]) * (cav.y_mm[1] - cav.y_mm[0]) * (cav.z_mm[1] - cav.z_mm[0])
    assert vol_mm3 * 1e-9 * st.density_kg_m3 == pytest.approx(475, rel=0.01)


def test_fingerprint_changes_with_content(mold):
    other = mold.with_overrides(**{"steel.conductivity_w_mk": 33.0})
    assert other.fingerprint() != mold.fingerprint()
    assert mold.with_overrides().fingerprint() == mold.fingerprint()


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [
        # a cartridge moved outside the steel
        ('x_mm = -262.5\nz_mm = 26.5', 'x_mm = -320.0\nz_mm = 26.5', "heaters.0"),
        # a negative power
        ("rated_w = 750.0", "rated_w = -750.0", "heaters.16.rated_w"),
        # a mirror pair that is not mirrored (U2 at a position U7 does not mirror)
        ('x_mm = -187.5\nz_mm = 26.5', 'x_mm = -180.0\nz_mm = 26.5', "heaters.1"),
        # a partner that does not name it back
        ('mirror = "U8"', 'mirror = "U7"', "heaters"),
        # a belt on a face that does not exist
        ('face = "x-"', 'face = "z-"', "heaters.18"),
        # a thermocouple outside the cavity face
        ("x_mm = -120.0\ny_mm = 60.0", "x_mm = -220.0\ny_mm = 60.0", "thermocouples"),
        # an unknown key
        ("ambient_c = 23.0", "ambient_c = 23.0\nambiant = 3", "ambiant"),
        # conductivity outside its stated range
        ("conductivity_w_mk = 34.0", "conductivity_w_mk = 40.0", "steel"),
    ],
)
def test_inconsistent_definition_names_the_field(tmp_path, old, new, field):
    p = _write(tmp_path, _replace_once(REFERENCE_TEXT, old, new))
    with pytest.raises(MoldDefinitionError) as err:
        load_mold(p)
    msg = str(err.value)
    assert field in msg, msg
    assert str(p) in msg


def test_not_toml_and_missing_file(tmp_path):
    with pytest.raises(MoldDefinitionError, match="not valid TOML"):
        load_mold(_write(tmp_path, "name = [unclosed"))
    with pytest.raises(MoldDefinitionError, match="cannot read"):
        load_mold(tmp_path / "nope.toml")


def test_missing_section_is_named(tmp_path):
    text = REFERENCE_TEXT.split("[resin]")[0]
    with pytest.raises(MoldDefinitionError, match="resin"):
        load_mold(_write(tmp_path, text))


# ---------------------------------------------------------------- issue 14 item 6: the mold's limits
def test_reference_mold_limits_and_the_installed_power_they_come_from(mold):
    assert mold.limits.max_temperature_c == 230.0
    assert mold.limits.max_ramp_rate_c_per_min == 2.5
    # the ramp limit sits below the loss-free full-power rate P / C of the steel (spec: 10.6 kW, ~247 kJ/K)
    st = mold.steel
    capacity_j_k = 475.0 * st.specific_heat_j_kgk  # the spec's "about 475 kg" of steel
    assert mold.limits.max_ramp_rate_c_per_min < sum(mold.rated_power_w) / capacity_j_k * 60.0


def test_limits_are_not_part_of_the_fingerprint(mold):
    # a ROM identified on the mold stays valid when a limit changes; a physical change still shows
    looser = mold.with_overrides(**{"limits.max_temperature_c": 250.0, "limits.max_ramp_rate_c_per_min": 3.0})
    assert looser.limits.max_temperature_c == 250.0
    assert looser.fingerprint() == mold.fingerprint()


@pytest.mark.parametrize(("old", "new", "field"), [
    ("max_temperature_c = 230.0", "max_temperature_c = inf", "limits.max_temperature_c: Input should be a finite"),
    ("max_ramp_rate_c_per_min = 2.5", "max_ramp_rate_c_per_min = 0.0", "limits.max_ramp_rate_c_per_min"),
    ("max_temperature_c = 230.0", "max_temperature_c = 20.0", "limits.max_temperature_c 20 C must be above"),
    ("max_temperature_c = 230.0", "max_temperatur_c = 230.0", "limits.max_temperatur_c"),
])
def test_bad_limits_are_named(tmp_path, old, new, field):
    p = _write(tmp_path, _replace_once(REFERENCE_TEXT, old, new))
    with pytest.raises(MoldDefinitionError) as err:
        load_mold(p)
    assert field in str(err.value) and str(p) in str(err.value)


def test_a_mold_without_limits_is_refused(tmp_path):
    start, end = REFERENCE_TEXT.index("[limits]"), REFERENCE_TEXT.index("[steel]")
    with pytest.raises(MoldDefinitionError, match=r"  limits: Field required"):
        load_mold(_write(tmp_path, REFERENCE_TEXT[:start] + REFERENCE_TEXT[end:]))
