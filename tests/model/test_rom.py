"""The ROM artifact: save/load round trip, every refused file, the shipped ROM, the perturbation pattern."""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg as sla

from rtmd.estimation.identification import MAX_AUGMENTED_STATES
from rtmd.model.arx import ArxModel, arx_state_matrices
from rtmd.model.rom import (
    ReducedOrderModel,
    RomError,
    build_statespace,
    load_rom,
    perturbation_atoms,
    perturbation_gain_condition,
    perturbation_pattern,
    reference_rom,
    select_perturbation_pattern,
)
from rtmd.mold import Mold


@pytest.fixture(scope="module")
def small_rom(mold: Mold) -> ReducedOrderModel:
    """A small ROM of the reference mold's shape (14 outputs, 20 inputs) with a known ARX part."""
    rng = np.random.default_rng(11)
    a = np.stack([0.6 * np.eye(14), 0.2 * np.eye(14)])
    b = np.stack([rng.uniform(0.01, 0.1, (14, 20)), rng.uniform(0.01, 0.1, (14, 20))])
    pattern, labels = perturbation_pattern(mold)
    ss = build_statespace(ArxModel(a=a, b=b), pattern, Ts_s=200.0, output_ids=mold.sensor_ids,
                          input_ids=mold.heater_ids)
    return ReducedOrderModel(statespace=ss, arx=ArxModel(a=a, b=b), pattern=pattern,
                             perturbation_labels=tuple(labels), mold_fingerprint=mold.fingerprint(),
                             ambient_ref_c=23.0, data_seed=5, metrics={"note": [1, 2]})


def test_round_trip_preserves_arrays_and_metadata(tmp_path: Path, small_rom: ReducedOrderModel, mold: Mold) -> None:
    npz, js = small_rom.save(tmp_path / "rom.npz")  # suffix is dropped
    assert npz.name == "rom.npz" and js.name == "rom.json"
    assert not list(tmp_path.glob("*.tmp*"))
    back = load_rom(tmp_path / "rom", mold=mold, Ts_s=200.0)
    for name in ("A", "B", "C", "Bp"):
        np.testing.assert_array_equal(getattr(back.statespace, name), getattr(small_rom.statespace, name))
    np.testing.assert_array_equal(back.arx.a, small_rom.arx.a)
    assert (back.r, back.s, back.n_p, back.data_seed, back.ambient_ref_c) == (2, 1, 6, 5, 23.0)
    assert back.metrics == {"note": [1, 2]}
    assert back.statespace.output_ids == tuple(mold.sensor_ids)
    meta = json.loads(js.read_text())
    assert meta["mold_fingerprint"] == mold.fingerprint() and meta["created"]
    aug = back.augmented()
    assert aug.n_states == back.statespace.n_states + 6 and aug.meta["perturbation_units"] == "W"


def test_other_mold_refused(tmp_path: Path, small_rom: ReducedOrderModel, mold: Mold) -> None:
    small_rom.save(tmp_path / "rom")
    other = mold.with_overrides(ambient_c=30.0)
    with pytest.raises(RomError, match="identified for another mold definition"):
        load_rom(tmp_path / "rom", mold=other)


def test_other_ts_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    small_rom.save(tmp_path / "rom")
    with pytest.raises(RomError, match=r"has Ts = 200.0 s, the controller uses Ts = 100.0 s"):
        load_rom(tmp_path / "rom", Ts_s=100.0)


def test_truncated_arrays_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    npz, _ = small_rom.save(tmp_path / "rom")
    data = npz.read_bytes()
    npz.write_bytes(data[: len(data) // 2])
    with pytest.raises(RomError, match="unreadable"):
        load_rom(tmp_path / "rom")


def test_tampered_arrays_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    npz, _ = small_rom.save(tmp_path / "rom")
    with np.load(npz) as z:
        arrays = {k: z[k].copy() for k in z.files}
    arrays["B"][0, 0] *= 1.01
    np.savez(npz, **arrays)
    with pytest.raises(RomError, match="do not match the SHA-256"):
        load_rom(tmp_path / "rom")


def test_tampered_metadata_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    _, js = small_rom.save(tmp_path / "rom")
    meta = json.loads(js.read_text())
    js.write_text(json.dumps({**meta, "r": 3}))
    with pytest.raises(RomError, match="orders r=2, s=1, n_p=6 differ from the metadata r=3"):
        load_rom(tmp_path / "rom")
    js.write_text(json.dumps({k: v for k, v in meta.items() if k != "arrays_sha256"}))
    with pytest.raises(RomError, match="lacks arrays_sha256"):
        load_rom(tmp_path / "rom")
    js.write_text(json.dumps({**meta, "format_version": 99}))
    with pytest.raises(RomError, match="format version 99"):
        load_rom(tmp_path / "rom")
    js.write_text(js.read_text()[:40])
    with pytest.raises(RomError, match="is not valid JSON"):
        load_rom(tmp_path / "rom")


def test_missing_file_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    with pytest.raises(RomError, match="does not exist"):
        load_rom(tmp_path / "nothing")
    npz, js = small_rom.save(tmp_path / "rom")
    js.unlink()
    with pytest.raises(RomError, match=r"rom.json does not exist"):
        load_rom(npz)


def test_arrays_inconsistent_with_arx_refused(tmp_path: Path, small_rom: ReducedOrderModel) -> None:
    ss = small_rom.statespace
    A = ss.A.copy()
    A[0, 0] += 0.01  # A no longer the state-space form of arx_a; re-hashed so only consistency can catch it
    bad = ReducedOrderModel(statespace=type(ss)(A=A, B=ss.B, C=ss.C, Bp=ss.Bp, Ts_s=ss.Ts_s,
                                                output_ids=ss.output_ids, input_ids=ss.input_ids),
                            arx=small_rom.arx, pattern=small_rom.pattern,
                            perturbation_labels=small_rom.perturbation_labels,
                            mold_fingerprint=small_rom.mold_fingerprint, ambient_ref_c=23.0, data_seed=5)
    bad.save(tmp_path / "rom")
    with pytest.raises(RomError, match="not the state-space form of the stored ARX"):
        load_rom(tmp_path / "rom")


def test_pattern_spreads_watts_over_heater_groups(mold: Mold) -> None:
    Pi, labels = perturbation_pattern(mold)
    assert Pi.shape == (20, 6)
    assert labels[:2] == ["upper cartridges", "lower cartridges"]
    rated = np.asarray(mold.rated_power_w)
    # each column is 1 W of heat: the duty it stands for, times the rated powers, sums to 1 W
    np.testing.assert_allclose((Pi * rated[:, None]).sum(axis=0), 1.0)
    # each heater belongs to exactly one group
    assert np.all((Pi > 0).sum(axis=1) == 1)
    upper = [i for i, h in enumerate(mold.heaters) if h.kind == "cartridge" and h.z_mm > 0]
    assert set(np.flatnonzero(Pi[:, 0])) == set(upper)


def test_pattern_merges_groups_when_sensors_are_few(mold: Mold) -> None:
    Pi4, labels4 = perturbation_pattern(mold, n_measured=4)
    assert labels4 == ["upper cartridges", "lower cartridges", "all belts"]
    Pi1, labels1 = perturbation_pattern(mold, n_measured=2)
    assert labels1 == ["all heaters"] and Pi1.shape == (20, 1)


def _gain_seen_per_atom(mold: Mold, seen: list[list[str]]) -> np.ndarray:
    """(len(seen), 20) gain in K per unit duty: sensor j rises 1 mK per W put into any atom it sees."""
    atoms = {a.label: a for a in perturbation_atoms(mold)}
    rated = np.asarray(mold.rated_power_w, dtype=float)
    G = np.zeros((len(seen), rated.size))
    for j, labels in enumerate(seen):
        for label in labels:
            idx = list(atoms[label].heaters)
            G[j, idx] = 1e-3 * rated[idx]
    return G


def test_atoms_cover_every_heater_once(mold: Mold) -> None:
    atoms = perturbation_atoms(mold)
    assert [a.label for a in atoms] == ["upper cartridges x<0", "upper cartridges x>0", "lower cartridges x<0",
                                        "lower cartridges x>0", "belt U17 (y-)", "belt U18 (y+)",
                                        "belt U19 (x-)", "belt U20 (x+)"]
    assert sorted(i for a in atoms for i in a.heaters) == list(range(20))


def test_selected_groups_are_the_ones_the_sensors_tell_apart(mold: Mold) -> None:
    # sensors 0..3 each see one cartridge atom; sensor 4 sees the belts of the (x-, y-) corner, sensor 5
    # those of the (x+, y+) corner: grouping the belts by those corners makes the P-to-sensor gain
    # 1e-3 I (condition 1); any other admissible partition leaves two sensors with one P or one P unseen
    G = _gain_seen_per_atom(mold, [["upper cartridges x<0"], ["upper cartridges x>0"], ["lower cartridges x<0"],
                                   ["lower cartridges x>0"], ["belt U17 (y-)", "belt U19 (x-)"],
                                   ["belt U18 (y+)", "belt U20 (x+)"]])
    Pi, labels, cond = select_perturbation_pattern(mold, G)
    assert labels == ["upper cartridges x<0", "upper cartridges x>0", "lower cartridges x<0",
                      "lower cartridges x>0", "belts U17+U19 (y-, x-)", "belts U18+U20 (y+, x+)"]
    np.testing.assert_allclose(G @ Pi, 1e-3 * np.eye(6), atol=1e-15)
    assert cond == pytest.approx(1.0)
    rated = np.asarray(mold.rated_power_w)
    np.testing.assert_allclose((Pi * rated[:, None]).sum(axis=0), 1.0)   # each P_j is 1 W
    assert np.all((Pi > 0).sum(axis=1) == 1)                             # each heater in one group


def test_selected_groups_on_the_shipped_rom_are_well_conditioned(mold: Mold) -> None:
    rom = reference_rom()
    A, B, C = arx_state_matrices(rom.arx)
    G = (C @ sla.solve(np.eye(A.shape[0]) - A, B))[list(mold.control_indices)]
    Pi, labels, cond = select_perturbation_pattern(mold, G)
    np.testing.assert_array_equal(Pi, rom.pattern)
    assert tuple(labels) == rom.perturbation_labels
    assert cond == pytest.approx(np.linalg.cond(G @ Pi))
    # the one-face-per-group P keeps a direction (cartridges against the y belts) the sensors barely see
    faces, _ = perturbation_pattern(mold)
    assert np.linalg.cond(G @ faces) > 10.0 * cond
    # every group is of one kind: cartridges and belts are never mixed
    kinds = np.array([h.kind for h in mold.heaters])
    assert all(len(set(kinds[Pi[:, j] > 0])) == 1 for j in range(Pi.shape[1]))


def test_selection_falls_back_to_face_groups(mold: Mold) -> None:
    rng = np.random.default_rng(0)
    Pi, labels, cond = select_perturbation_pattern(mold, rng.uniform(1.0, 2.0, (1, 20)))
    assert labels == ["all heaters"] and cond == pytest.approx(1.0)
    with pytest.raises(ValueError, match=r"gain must be a finite \(n_measured, 20\)"):
        select_perturbation_pattern(mold, np.ones((6, 19)))


def test_shipped_reference_rom_is_usable(mold: Mold) -> None:
    rom = reference_rom(Ts_s=200.0)
    ss = rom.statespace
    assert rom.mold_fingerprint == mold.fingerprint()
    assert ss.output_ids == tuple(mold.sensor_ids) and ss.input_ids == tuple(mold.heater_ids)
    assert max(abs(np.linalg.eigvals(ss.A))) < 1.0
    n_aug = rom.augmented().n_states
    assert n_aug <= MAX_AUGMENTED_STATES
    # P detectable from the 6 control sensors: the augmented (A_m, C_m[0:6]) has no unobservable mode
    # at z = 1 (the only marginal modes are the random walks of P)
    aug = rom.augmented()
    M = np.vstack([np.eye(n_aug) - aug.A_m, aug.C_m[mold.control_indices]])
    assert np.linalg.matrix_rank(M) == n_aug
    assert perturbation_gain_condition(ss, mold.control_indices) < 1e6
    np.testing.assert_allclose(ss.Bp, ss.B @ rom.pattern)
    A, B, C = arx_state_matrices(rom.arx)
    np.testing.assert_array_equal(A, ss.A)
    assert rom.metrics["validation_s1"]["observer_worst_max_rel"] < 0.06
    # static gains physical: more power never cools a sensor
    G = C @ sla.solve(np.eye(A.shape[0]) - A, B)
    assert G.min() > 0


def test_sensor_offsets_of_a_commissioned_rom(tmp_path: Path) -> None:
    """A commissioning run's offsets ({channel: C}) are read from the artifact, top level or ``extra``."""
    rom = reference_rom()
    assert rom.sensor_offsets(["T1", "T2"]) is None
    with_offsets = dataclasses.replace(rom, extra={**rom.extra, "sensor_offsets_c": {"T2": -0.3}})
    assert with_offsets.sensor_offsets(["T1", "T2", "T9"]) == [0.0, -0.3, 0.0]
    # a top-level key in the JSON lands in extra on load
    _, js = rom.save(tmp_path / "rom")
    meta = json.loads(js.read_text())
    meta["sensor_offsets_c"] = {"T5": 0.25}
    js.write_text(json.dumps(meta))
    assert load_rom(tmp_path / "rom").sensor_offsets(["T5", "T6"]) == [0.25, 0.0]
    for bad, match in (({"T99": 0.1}, "unknown channel"), ({"T1": "x"}, "finite number"),
                       ({"T1": float("nan")}, "finite number"), ([0.1], "table")):
        with pytest.raises(ValueError, match=match):
            dataclasses.replace(rom, extra={"sensor_offsets_c": bad}).sensor_offsets(["T1"])
