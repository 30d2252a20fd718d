"""``rtmd identify --from-records``: recorded cycles -> segments -> steps (c)-(f)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from rtmd.cli import main
from rtmd.commissioning.greybox import apply_parameters
from rtmd.commissioning.records import segments_from_records
from rtmd.daemon.records import CycleRecord, RunRecorder
from rtmd.model.rom import load_rom, reference_rom
from rtmd.mold import reference_mold

AMBIENT_C = 19.0
OFFSETS = {0: 0.3, 2: -0.4, 4: 0.35}
TRUE_GAINS = {2: 0.9}


def _record(path, n_runs=2, n=110, gap_at=None, fitted=14):
    """Runs whose readings are the ROM with known gains and offsets under random duties, from rest."""
    rom = reference_rom()
    mold = reference_mold()
    g = np.ones(rom.arx.n_u)
    for j, v in TRUE_GAINS.items():
        g[j] = v
    m = apply_parameters(rom.arx, g, 0.0)
    lv = np.full(rom.arx.n_y, AMBIENT_C)
    for i, o in OFFSETS.items():
        lv[i] += o
    rec = RunRecorder(path)
    rng = np.random.default_rng(7)
    L = m.lag
    y_state = np.zeros((L + 1, m.n_y))
    u_hist = np.zeros((L, m.n_u))
    last_y, last_u = y_state, u_hist  # the first run starts from rest
    for run in range(n_runs):
        rec.start_run(controller="symmetric", sensor_ids=mold.sensor_ids, heater_ids=mold.heater_ids,
                      rated_w=mold.rated_power_w, Ts_s=rom.Ts_s, mold_fingerprint=mold.fingerprint())
        base = np.repeat(rng.uniform(0.1, 0.6, n // 8 + 1), 8)[:n]
        u = np.clip(base[:, None] + rng.choice([-0.3, 0.0, 0.3], size=(n, m.n_u)), 0, 1)
        y = m.simulate(last_y, np.vstack([last_u, u]))[L:]  # a later run continues the one before (same mold)
        last_y, last_u = y[-L - 1:], u[-L:]
        readings = y + lv + rng.normal(0, 0.05, y.shape)
        readings[:, fitted:] = np.nan  # molding: the auxiliary thermocouples are not fitted
        t0 = run * (n + 1) * rom.Ts_s
        for k in range(n):
            t = t0 + k * rom.Ts_s + (rom.Ts_s if gap_at is not None and k >= gap_at else 0.0)
            rec.record_cycle(CycleRecord(cycle=k, t_s=t, mode="auto", segment_index=0, segment_name="hold",
                                         reference_c=None, readings_c=readings[k].tolist(), status=[0] * 14,
                                         estimates_c=None, duties=u[k].tolist(), solver_status="solved",
                                         solve_time_s=0.01, cycle_time_s=0.02))
        rec.finish_run("completed")
    rec.close()


def test_segments_from_records_split_at_gaps(tmp_path):
    db = tmp_path / "r.sqlite"
    _record(db, n_runs=1, n=60, gap_at=30)
    ds = segments_from_records(db, [1], reference_mold(), Ts_s=200.0)
    assert [s.n_samples for s in ds.segments] == [29, 29]
    assert ds.segments[0].at_rest and not ds.segments[1].at_rest
    assert ds.levels_c[0] == pytest.approx(AMBIENT_C + 0.3, abs=0.2)
    with pytest.raises(ValueError, match="no run 5"):
        segments_from_records(db, [5], reference_mold(), Ts_s=200.0)


def test_identify_from_records_recovers_offsets_and_gain(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    _record(db)
    out = tmp_path / "out"
    assert main(["identify", "--from-records", "1", "2", "--records", str(db), "--out", str(out)]) == 0
    rom = load_rom(out / "commissioned_rom", mold=reference_mold(), Ts_s=200.0)
    offs = rom.extra["sensor_offsets_c"]
    # levels from one reading at rest (noise 0.05 C): offsets within 0.15 C, ambient the median
    for i, o in OFFSETS.items():
        assert offs[f"T{i + 1}"] == pytest.approx(o, abs=0.15)
    assert rom.extra["ambient_c"] == pytest.approx(AMBIENT_C, abs=0.1)
    gains = rom.metrics["commissioning"]["fit"]["gains"]
    assert gains["U3"] == pytest.approx(0.9, abs=0.03)
    assert rom.extra["commissioning"]["n_segments"] == 2
    tun = json.loads((out / "pid_tunings.json").read_text())
    assert len(tun["pid_gains"]) == 20 and all(g[0] > 0 and g[1] > 0 for g in tun["pid_gains"])
    assert "commissioned" in capsys.readouterr().out
    # the cavity surface map lies beside the ROM and is the one the daemon loads for it (issue 17)
    from rtmd.model.field import field_map_for, reference_field_map
    from rtmd.model.rom import reference_rom

    fmap = field_map_for(rom, out / "commissioned_rom")
    assert fmap is not None and (out / "commissioned_rom_field.npz").is_file()
    # the prior's map, row by row scaled by the calibration from the runs' thermocouples (or as it
    # was, when the held-out run did not agree better with the calibrated one)
    ref = reference_field_map(reference_rom()).C
    cal = fmap.metrics["calibration"]
    scale = np.linalg.norm(fmap.C, axis=1) / np.linalg.norm(ref, axis=1)
    np.testing.assert_allclose(fmap.C, scale[:, None] * ref, rtol=1e-9, atol=1e-12)
    if cal["applied"]:
        assert cal["heldout_rms_k"]["after"] < cal["heldout_rms_k"]["before"]
        assert np.all(np.abs(scale - 1.0) <= 0.2) and np.abs(scale - 1.0).max() > 0
    else:
        np.testing.assert_array_equal(fmap.C, ref)
    assert fmap.extra["derived_from"]["rom_sha256"] == reference_rom().metadata()["arrays_sha256"]


def test_identify_from_records_bad_run_is_a_user_error(tmp_path, capsys):
    db = tmp_path / "r.sqlite"
    _record(db, n_runs=1, n=20)
    assert main(["identify", "--from-records", "9", "--records", str(db), "--out", str(tmp_path / "o")]) == 2
    assert "no run 9" in capsys.readouterr().err


def test_identify_from_records_with_only_the_control_sensors(tmp_path):
    db = tmp_path / "r.sqlite"
    _record(db, n_runs=1, n=140, fitted=6)
    out = tmp_path / "out"
    assert main(["identify", "--from-records", "-1", "--records", str(db), "--out", str(out)]) == 0
    rom = load_rom(out / "commissioned_rom", mold=reference_mold(), Ts_s=200.0)
    assert sorted(rom.extra["sensor_offsets_c"]) == sorted(f"T{i}" for i in range(1, 7))
    assert rom.extra["sensor_offsets_c"]["T3"] == pytest.approx(-0.4, abs=0.15)
    val = rom.metrics["commissioning"]["validation"]
    assert val["channels"] == [f"T{i}" for i in range(1, 7)]
    # the unread channels enter the ARX state as their neighbours' mean rise: the fit still beats the prior
    assert val["one_step_overall_k"][-1] < val["one_step_overall_k"][0]


def test_a_prior_with_its_own_surface_map_hands_that_map_on(tmp_path):
    """Commissioning from the linearised shipped ROM: the commissioned ROM's surface map is the one
    beside that prior, re-tied, not the paper ROM's map (which would be refused as another ROM's)."""
    from rtmd.model.field import field_map_for, rom_digest
    from rtmd.model.rom import builtin_rom_path

    db = tmp_path / "r.sqlite"
    _record(db)
    out = tmp_path / "out"
    prior_path = builtin_rom_path("linearised")
    assert main(["identify", "--from-records", "1", "2", "--records", str(db), "--out", str(out),
                 "--rom", str(prior_path)]) == 0
    rom = load_rom(out / "commissioned_rom", mold=reference_mold(), Ts_s=200.0)
    fmap = field_map_for(rom, out / "commissioned_rom")
    assert fmap is not None
    assert fmap.extra["derived_from"]["rom_sha256"] == rom_digest(load_rom(prior_path))
