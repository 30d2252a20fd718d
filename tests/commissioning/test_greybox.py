"""Grey-box refinement: the parameter algebra and recovery of known parameters from ROM-generated data."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla

from rtmd.commissioning.data import Segment
from rtmd.commissioning.greybox import (
    apply_parameters,
    commissioned_rom,
    fill_unmeasured,
    fit_greybox,
    levels_at_rest,
    multistep_errors,
)
from rtmd.model.arx import arx_state_matrices, static_gain
from rtmd.model.rom import load_rom, reference_rom
from rtmd.mold import reference_mold


@pytest.fixture(scope="module")
def prior():
    return reference_rom()


def _static(arx):
    return static_gain(*arx_state_matrices(arx))


def test_gains_scale_columns_and_loss_scales_the_leak(prior):
    arx = prior.arx
    g = np.linspace(0.8, 1.2, arx.n_u)
    lam = 0.25
    m = apply_parameters(arx, g, lam)
    # input coefficients: column j times g_j, every lag
    np.testing.assert_allclose(m.b, arx.b * g[None, None, :])
    # leak I - sum a becomes (1 + lambda) times the prior's
    leak0 = np.eye(arx.n_y) - arx.a.sum(axis=0)
    np.testing.assert_allclose(np.eye(arx.n_y) - m.a.sum(axis=0), (1 + lam) * leak0, atol=1e-12)
    # so the static gain is (leak)^-1 sum b: the prior's, columns x g, all / (1 + lambda)
    expect = sla.solve(leak0, arx.b.sum(axis=0)) * g[None, :] / (1 + lam)
    np.testing.assert_allclose(_static(m), expect, rtol=1e-8, atol=1e-10)


def _synthetic(prior, gains, loss, levels, *, n=120, seed=0, noise=0.05):
    """Readings of the ROM with known parameters under random per-heater duties, from rest."""
    rng = np.random.default_rng(seed)
    base = np.clip(np.repeat(rng.uniform(0.1, 0.6, n // 8), 8)[:n], 0, 1)
    u = np.clip(base[:, None] + rng.choice([-0.3, -0.15, 0, 0.15, 0.3], size=(n, prior.arx.n_u)), 0, 1)
    m = apply_parameters(prior.arx, gains, loss)
    L = m.lag
    y = m.simulate(np.zeros((L + 1, m.n_y)), np.vstack([np.zeros((L, m.n_u)), u]))[L:]
    y = y + levels + rng.normal(0, noise, y.shape)
    return Segment(t_s=np.arange(n + 1) * prior.Ts_s, readings_c=y, duties=u, at_rest=True)


def test_fit_recovers_known_gains_and_loss(prior):
    n_u, n_y = prior.arx.n_u, prior.arx.n_y
    true_g = np.ones(n_u)
    true_g[2] = 0.9
    true_g[16] = 1.08
    lam = 0.12
    levels = 18.0 + np.r_[0.3, 0.0, -0.4, 0.0, 0.35, np.zeros(n_y - 5)]
    seg = _synthetic(prior, true_g, lam, levels)
    fit = fit_greybox(prior, [seg], fitted=np.ones(n_y, bool), levels_c=levels, noise_k=0.05)
    np.testing.assert_allclose(fit.params.gains, true_g, atol=0.02)
    assert abs(fit.params.loss[0] - lam) < 0.02
    assert fit.ambient_c == pytest.approx(18.0)  # median of the levels: 11 of 14 unbiased
    np.testing.assert_allclose(fit.offsets_c, levels - 18.0, atol=1e-12)
    # the standard errors cover the errors (within 4 sigma), and are not absurdly small or large
    assert np.all(np.abs(fit.params.gains - true_g) <= 4 * fit.gains_se + 1e-3)
    assert np.all(fit.gains_se < 0.05)
    assert fit.rms_train_k["commissioned"] < fit.rms_train_k["prior"]


def test_loss_per_group_scales_its_rows_of_the_leak(prior):
    arx = prior.arx
    groups = np.array([0] * 4 + [1] * 2 + [0] * 4 + [1] * 4)
    m = apply_parameters(arx, np.ones(arx.n_u), np.array([0.2, -0.1]), groups)
    leak0 = np.eye(arx.n_y) - arx.a.sum(axis=0)
    scale = np.where(groups == 0, 1.2, 0.9)
    np.testing.assert_allclose(np.eye(arx.n_y) - m.a.sum(axis=0), scale[:, None] * leak0, atol=1e-12)


def test_fit_recovers_two_loss_groups(prior):
    n_u, n_y = prior.arx.n_u, prior.arx.n_y
    groups = np.array([0] * 4 + [1] * 2 + [0] * 4 + [1] * 4)
    true_loss = np.array([-0.15, 0.1])
    m = apply_parameters(prior.arx, np.ones(n_u), true_loss, groups)
    seg = _synthetic(prior, np.ones(n_u), 0.0, np.full(n_y, 19.0))
    L = m.lag
    y = m.simulate(np.zeros((L + 1, n_y)), np.vstack([np.zeros((L, n_u)), seg.duties]))[L:] + 19.0
    seg = Segment(seg.t_s, y + np.random.default_rng(2).normal(0, 0.05, y.shape), seg.duties, at_rest=True)
    fit = fit_greybox(prior, [seg], fitted=np.ones(n_y, bool), levels_c=np.full(n_y, 19.0), loss_groups=groups,
                      loss_labels=("upper block", "lower block"), noise_k=0.05)
    np.testing.assert_allclose(fit.params.loss, true_loss, atol=0.02)
    assert fit.summary(list(prior.statespace.output_ids), list(prior.statespace.input_ids))["loss_groups"]["T5"] \
        == "lower block"


def test_prior_holds_an_unexcited_heater(prior):
    n_u, n_y = prior.arx.n_u, prior.arx.n_y
    seg = _synthetic(prior, np.ones(n_u), 0.0, np.full(n_y, 20.0))
    u = seg.duties.copy()
    u[:, 5] = 0.0  # heater U6 never on: only its prior speaks for it
    m = prior.arx
    L = m.lag
    y = m.simulate(np.zeros((L + 1, n_y)), np.vstack([np.zeros((L, n_u)), u]))[L:] + 20.0
    seg = Segment(seg.t_s, y, u, at_rest=True)
    prior_g = np.ones(n_u)
    prior_g[5] = 0.93
    fit = fit_greybox(prior, [seg], fitted=np.ones(n_y, bool), levels_c=np.full(n_y, 20.0), gain_prior=prior_g)
    assert fit.params.gains[5] == pytest.approx(0.93, abs=1e-3)
    assert fit.gains_se[5] == pytest.approx(0.1, rel=0.05)  # posterior = prior sigma without data


def test_multistep_errors_vanish_for_the_generating_model(prior):
    levels = np.full(prior.arx.n_y, 21.0)
    seg = _synthetic(prior, np.ones(prior.arx.n_u), 0.0, levels, noise=0.0)
    e = multistep_errors(prior.arx, seg, levels, 6)
    assert e.shape[1:] == (6, prior.arx.n_y)
    assert np.max(np.abs(e)) < 1e-9


def test_levels_at_rest_and_fill_unmeasured():
    r = np.array([[20.0, 21.0, np.nan], [20.2, 21.2, np.nan]])
    mean, se = levels_at_rest(r)
    np.testing.assert_allclose(mean[:2], [20.1, 21.1])
    assert np.isnan(mean[2])
    np.testing.assert_allclose(se[:2], [0.1, 0.1])  # sd 0.1414 / sqrt(2)
    f = fill_unmeasured(np.array([[1.0, 3.0, np.nan]]))
    np.testing.assert_allclose(f, [[1.0, 3.0, 2.0]])


def test_commissioned_rom_loads_with_offsets_and_ambient(prior, tmp_path):
    mold = reference_mold()
    n_u, n_y = prior.arx.n_u, prior.arx.n_y
    levels = 18.0 + np.r_[0.3, np.zeros(n_y - 1)]
    seg = _synthetic(prior, np.ones(n_u), 0.05, levels)
    fit = fit_greybox(prior, [seg], fitted=np.ones(n_y, bool), levels_c=levels)
    rom = commissioned_rom(prior, fit, mold_fingerprint=mold.fingerprint(), data_seed=3, metrics={}, extra={})
    rom.save(tmp_path / "rom")
    back = load_rom(tmp_path / "rom", mold=mold, Ts_s=prior.Ts_s)
    assert back.extra["sensor_offsets_c"]["T1"] == pytest.approx(0.3, abs=1e-9)
    assert back.extra["ambient_c"] == pytest.approx(18.0)
    assert back.ambient_ref_c == pytest.approx(18.0)
    assert back.perturbation_labels == prior.perturbation_labels
    np.testing.assert_allclose(back.arx.b, fit.params.model(prior.arx).b)


def test_effective_weighting_keeps_the_priors_against_a_model_error_no_gain_explains(prior):
    """Readings with a slow drift the ROM's structure has no parameter for: counted as independent
    readings (``noise``) thousands of residuals pull the gains off 1 to chase it; weighed by what
    they are worth (``effective``: their misfit and overlap) the priors keep the gains nearer."""
    n_u, n_y = prior.arx.n_u, prior.arx.n_y
    levels = np.full(n_y, 20.0)
    seg = _synthetic(prior, np.ones(n_u), 0.0, levels, n=240, noise=0.05)
    drift = 0.8 * np.sin(np.linspace(0.0, 3.0 * np.pi, seg.readings_c.shape[0]))[:, None] * np.linspace(0.5, 1.5, n_y)
    bent = Segment(t_s=seg.t_s, readings_c=seg.readings_c + drift, duties=seg.duties, at_rest=True)
    kw = dict(fitted=np.ones(n_y, bool), levels_c=levels, noise_k=0.05)
    noise = fit_greybox(prior, [bent], weighting="noise", **kw)
    eff = fit_greybox(prior, [bent], weighting="effective", **kw)
    dev_noise = np.abs(noise.params.gains - 1.0).max()
    dev_eff = np.abs(eff.params.gains - 1.0).max()
    assert dev_eff < dev_noise
    # on data the structure explains, both find the same parameters (the misfit is then the noise)
    g = np.ones(n_u)
    g[5] = 0.92
    clean = _synthetic(prior, g, 0.1, levels, n=240, noise=0.05)
    a = fit_greybox(prior, [clean], weighting="noise", **kw)
    b = fit_greybox(prior, [clean], weighting="effective", **kw)
    np.testing.assert_allclose(b.params.gains, a.params.gains, atol=0.01)
    assert b.params.gains[5] == pytest.approx(0.92, abs=0.02)
    with pytest.raises(ValueError, match="weighting"):
        fit_greybox(prior, [clean], weighting="robust", **kw)
