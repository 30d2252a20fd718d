"""The identification pipeline: a fast run on the coarse plant; the slow step regenerates the shipped ROM."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.estimation.identification import (
    DEFAULT_SEED,
    identify,
    identify_reference,
    s1_reference_c,
    select_orders,
)
from rtmd.model.arx import ModelRefusedError
from rtmd.model.excitation import ExcitationDesign
from rtmd.model.rom import reference_rom
from rtmd.mold import Mold

FAST_ID = ExcitationDesign(levels_c=(80.0, 140.0, 110.0), hold_s=8000.0)
FAST_HO = ExcitationDesign(levels_c=(100.0, 160.0), hold_s=6000.0)


def test_s1_reference_profile() -> None:
    t = np.array([0.0, 60.0, 2910.0, 5000.0, 10000.0, 11800.0, 15000.0])
    np.testing.assert_allclose(s1_reference_c(t, 23.0), [23.0, 25.0, 120.0, 120.0, 120.0, 180.0, 180.0])


@pytest.fixture(scope="module")
def coarse(mold: Mold):
    return identify(mold, resolution="coarse", seed=7, design=FAST_ID, heldout_design=FAST_HO, validate=True)


def test_pipeline_on_coarse_plant(coarse, mold: Mold) -> None:
    rom, report = coarse
    assert rom.mold_fingerprint == mold.fingerprint() and rom.data_seed == 7
    assert (rom.r, rom.s) == report.chosen
    assert any(not o.refused for o in report.orders)
    v = report.validation.summary()
    # the observer removes most of the open-loop error of the nominal ROM on the variable plant
    assert v["observer_worst_max_rel"] < 0.06
    assert v["observer_worst_max_rel"] < 0.5 * v["rom_worst_max_rel"]
    assert "validation_s1" in rom.metrics and "orders" in rom.metrics
    assert "chosen" in report.order_table() and "virtual" in report.validation_table()


def test_every_order_refused_is_an_error(mold: Mold) -> None:
    from rtmd.model.excitation import IdentificationData

    # heaters never on: no heater has a positive gain, and the large order exceeds the state budget
    n = 100
    data = IdentificationData(y_c=np.full((n + 1, 14), 23.0) + np.random.default_rng(0).normal(0, 0.1, (n + 1, 14)),
                              y_true_c=np.full((n + 1, 14), 23.0), u=np.zeros((n, 20)), reference_c=np.zeros(n),
                              ambient_c=23.0, Ts_s=200.0, seed=0, plant_seed=0)
    with pytest.raises(ModelRefusedError, match=r"every candidate order was refused: r=1 s=1: no positive static "
                                                r"gain.*r=9 s=9: 312 augmented states > 150"):
        select_orders([data], data, output_ids=mold.sensor_ids, input_ids=mold.heater_ids, n_p=6,
                      candidates=((1, 1), (9, 9)))


@pytest.mark.slow
def test_regenerating_the_shipped_rom_reproduces_its_figures(mold: Mold) -> None:
    shipped = reference_rom()
    rom, report = identify_reference(mold, resolution=shipped.extra["resolution"], seed=DEFAULT_SEED)
    assert (rom.r, rom.s, rom.n_p) == (shipped.r, shipped.s, shipped.n_p)
    np.testing.assert_allclose(rom.statespace.A, shipped.statespace.A, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(rom.statespace.B, shipped.statespace.B, rtol=1e-6, atol=1e-9)
    v, w = report.validation.summary(), shipped.metrics["validation_s1"]
    for key in ("rom_worst_max_rel", "observer_worst_max_rel", "virtual_rms_c"):
        assert v[key] == pytest.approx(w[key], rel=1e-3), key
    assert v["observer_worst_max_rel"] < 0.06 < v["rom_worst_max_rel"]
