"""The ROM's surface field map (issue 17): steady states of the plant, files, provenance."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from rtmd.model.field import FieldMap, load_field_map, reference_field_map, rom_digest
from rtmd.model.rom import RomError, reference_rom
from rtmd.plant.surface import cavity_surface
from rtmd.plant.thermal import PlantSettings, ThermalPlant

#: Largest RMS error (C) of the field map at a steady state of the nominal plant (the map's data).
STEADY_FIELD_RMS_C = 0.1


@pytest.fixture(scope="module")
def fmap() -> FieldMap:
    fm = reference_field_map(reference_rom())
    assert fm is not None, "the shipped field map must belong to the shipped ROM"
    return fm


def test_shipped_map_covers_both_faces_with_the_plant_nodes(fmap: FieldMap) -> None:
    p = ThermalPlant(settings=PlantSettings(resolution="test"))
    s = cavity_surface(p.grid, p.mold)
    np.testing.assert_allclose(fmap.points_mm, s.points_mm)
    np.testing.assert_allclose(fmap.area_m2, s.area_m2)
    assert fmap.shape[0] >= 9 and fmap.shape[1] >= 7
    assert fmap.n_states == reference_rom().statespace.n_states


def test_field_map_reproduces_steady_states_of_the_nominal_plant(fmap: FieldMap) -> None:
    # independent of the fit: at a steady state the ROM state is [y; y; y; u; u; u] (every lag
    # equal), the plant's own steady solve gives the sensors and the whole surface
    rom = reference_rom()
    p = ThermalPlant(settings=PlantSettings(resolution="test", convection="nominal"))
    at_tips = p.interpolation_matrix(p.sensor_points_mm)
    at_nodes = p.interpolation_matrix(fmap.points_mm)
    rng = np.random.default_rng(4)
    for _ in range(3):
        u = rng.uniform(0.02, 0.3, p.n_heaters)
        T = p.steady_state(u)
        y = at_tips @ T - p.ambient_c
        x = np.concatenate([y] * rom.r + [u] * rom.s)
        err = fmap.rises_k(x) + p.ambient_c - at_nodes @ T
        spread = float(np.std(at_nodes @ T))
        assert spread > 0.5  # a non-trivial field: the map has something to get right
        assert float(np.sqrt(np.mean(err ** 2))) < STEADY_FIELD_RMS_C


def test_field_map_round_trip_and_refuses_another_rom(fmap: FieldMap, tmp_path: Path) -> None:
    rom = reference_rom()
    fmap.save(tmp_path / "f")
    back = load_field_map(tmp_path / "f", rom)
    np.testing.assert_array_equal(back.C, fmap.C)
    assert back.shape == fmap.shape and back.rom_sha256 == rom_digest(rom)
    other = FieldMap(C=fmap.C, points_mm=fmap.points_mm, area_m2=fmap.area_m2, face=fmap.face,
                     shape=fmap.shape, rom_sha256="0" * 64)
    other.save(tmp_path / "g")
    with pytest.raises(RomError, match="another ROM"):
        load_field_map(tmp_path / "g", rom)
    with pytest.raises(RomError, match="cannot read"):
        load_field_map(tmp_path / "missing", rom)


def test_augmented_map_ignores_the_perturbations(fmap: FieldMap) -> None:
    rom = reference_rom()
    n_aug = rom.statespace.n_states + rom.n_p
    Cm = fmap.augmented(n_aug)
    x = np.random.default_rng(1).normal(0, 10, n_aug)
    np.testing.assert_allclose(Cm @ x, fmap.rises_k(x))
    assert np.all(Cm[:, rom.statespace.n_states:] == 0)


def _refined(rom, gain: float = 0.95):
    """A ROM refined from ``rom`` as commissioning does: the prior's structure, its input coefficients scaled."""
    import dataclasses

    from rtmd.model.arx import ArxModel
    from rtmd.model.rom import build_statespace

    arx = ArxModel(a=rom.arx.a.copy(), b=gain * rom.arx.b)
    ss = build_statespace(arx, rom.pattern, Ts_s=rom.Ts_s, output_ids=rom.statespace.output_ids,
                          input_ids=rom.statespace.input_ids)
    return dataclasses.replace(rom, statespace=ss, arx=arx)


def test_a_refined_rom_gets_the_priors_map_re_tied_and_finds_it_beside_itself(fmap: FieldMap,
                                                                             tmp_path: Path) -> None:
    """Issue 17: a commissioned ROM keeps the prior's state [Y lags; U lags], so the prior's map is its map."""
    from rtmd.model.field import field_map_for, field_map_path_for, model_digest, retie_field_map

    prior = reference_rom()
    rom = _refined(prior)
    assert rom_digest(rom) != rom_digest(prior)
    assert reference_field_map(rom) is None  # the shipped map refuses it: it is tied to the prior
    tied = retie_field_map(fmap, prior, rom)
    assert tied.rom_sha256 == rom_digest(rom) and tied.model_sha256 == model_digest(rom.augmented())
    np.testing.assert_array_equal(tied.C, fmap.C)
    assert tied.extra["derived_from"]["rom_sha256"] == fmap.rom_sha256
    rom_path = tmp_path / "commissioned_rom"
    tied.save(field_map_path_for(rom_path))
    assert field_map_path_for(str(rom_path) + ".npz") == tmp_path / "commissioned_rom_field"
    found = field_map_for(rom, rom_path)
    assert found is not None and found.rom_sha256 == rom_digest(rom)
    # without its own map a ROM gets the shipped one only if it is the shipped ROM
    assert field_map_for(rom, tmp_path / "elsewhere") is None
    assert field_map_for(prior, tmp_path / "elsewhere") is not None
    # the prior's map beside a ROM it does not belong to is an error to fix, not silently dropped
    fmap.save(field_map_path_for(tmp_path / "wrong"))
    with pytest.raises(RomError, match="another ROM"):
        field_map_for(rom, tmp_path / "wrong")


def test_re_tying_refuses_another_state_or_another_priors_map(fmap: FieldMap) -> None:
    import dataclasses

    from rtmd.model.field import retie_field_map

    prior = reference_rom()
    rom = _refined(prior)
    with pytest.raises(ValueError, match="not fitted for the prior"):
        retie_field_map(dataclasses.replace(fmap, rom_sha256="0" * 64), prior, rom)
    other_ids = dataclasses.replace(rom.statespace, input_ids=list(reversed(rom.statespace.input_ids)))
    with pytest.raises(ValueError, match="is not the prior's"):
        retie_field_map(fmap, prior, dataclasses.replace(rom, statespace=other_ids))


def test_calibration_corrects_a_map_wrong_near_one_thermocouple_and_leaves_the_far_field() -> None:
    """A map 10 % low around T9 (upper face centre): the readings there say so, the calibration
    raises the map around T9, keeps the other face and the far corners, and is kept because the
    held-out run agrees better; on a map the readings agree with it finds nothing to do."""
    from rtmd.model.field_identification import CALIBRATION_MAX_GAIN, calibrate_field_map, thermocouple_weights
    from rtmd.model.rom import reference_rom
    from rtmd.mold import reference_mold

    mold = reference_mold()
    true = reference_field_map(reference_rom())
    near9 = (true.face == 0) & (np.hypot(true.points_mm[:, 0], true.points_mm[:, 1]) < 60.0)
    wrong = dataclasses.replace(true, C=np.where(near9[:, None], 0.9 * true.C, true.C))
    rng = np.random.default_rng(3)

    def data(n: int):
        X = np.hstack([rng.uniform(50.0, 150.0, (n, 14 * 3)), rng.uniform(0.0, 1.0, (n, true.n_states - 42))])
        return X, X @ (thermocouple_weights(true, mold) @ true.C).T  # what the thermocouples read

    cal = calibrate_field_map(wrong, mold, data(200), data(100))
    rep = cal.metrics["calibration"]
    assert rep["applied"] and rep["heldout_rms_k"]["after"] < 0.5 * rep["heldout_rms_k"]["before"]
    assert 0.05 < rep["channels"]["T9"]["gain"] <= CALIBRATION_MAX_GAIN  # 1/0.9 - 1 = 0.11
    ratio = np.abs(cal.C).sum(axis=1) / np.abs(wrong.C).sum(axis=1)
    assert ratio[near9].mean() > 1.04  # raised where it was low
    lower = true.face == 1
    np.testing.assert_allclose(ratio[lower], 1.0, atol=0.01)  # the other face: its thermocouples agree
    same = calibrate_field_map(true, mold, data(200), data(100))
    assert max(abs(c["gain"]) for c in same.metrics["calibration"]["channels"].values()) < 1e-3
    with pytest.raises(ValueError, match="do not fit"):
        calibrate_field_map(true, mold, (np.ones((5, 3)), np.ones((5, 14))), data(10))
