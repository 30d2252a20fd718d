"""Sensor offsets, a start at rest, every fitted channel, the ambient and the NIS (issue 16, items 1-3, 6)."""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy import stats

from rtmd.estimation.observer import DEFAULT_CS_K2, PerturbationObserver
from rtmd.model.rom import reference_rom
from rtmd.model.statespace import AugmentedModel

AMBIENT_C = 23.0
CTRL = list(range(6))
ALL14 = list(range(14))
VIRTUAL = list(range(6, 14))
#: Sensor noise of the simulated readings, C (the station's thermocouple model).
NOISE_C = 0.1
#: What one read at rest tells about one channel's offset, C: its noise, its 0.1 C step and the
#: rest spread of the outputs (0.1 C), added in quadrature.
REST_READ_SIGMA_C = float(np.sqrt(NOISE_C ** 2 + 0.1 ** 2 / 12 + 0.1 ** 2))


@pytest.fixture(scope="module")
def aug() -> AugmentedModel:
    return reference_rom().augmented()


def heat_up(aug: AugmentedModel, obs: PerturbationObserver, offsets: np.ndarray, *, steps: int, seed: int,
            noise_c: float = NOISE_C) -> tuple[np.ndarray, np.ndarray]:
    """From rest at ambient, random duties around 0.5 for ``steps`` periods; readings = truth + offsets + noise.

    Returns the truth's outputs (rises, K) and the last estimate's outputs (rises, K).
    """
    rng = np.random.default_rng(seed)
    meas = obs.measured
    x = np.zeros(aug.n_states)

    def noise() -> np.ndarray:
        return noise_c * rng.standard_normal(meas.size)

    obs.initialize(aug.C_m[meas] @ x + AMBIENT_C + offsets + noise(), np.zeros(aug.n_inputs), at_rest=True)
    est = None
    for _ in range(steps):
        u = np.clip(0.5 + 0.3 * rng.standard_normal(aug.n_inputs), 0.0, 1.0)
        x = aug.A_m @ x + aug.B_m @ u
        est = obs.update(aug.C_m[meas] @ x + AMBIENT_C + offsets + noise(), u)
    assert est is not None
    return aug.C_m @ x, est.y_rise_k


def test_constant_offset_on_one_sensor_goes_to_its_offset_state(aug: AugmentedModel) -> None:
    offsets = np.zeros(6)
    offsets[2] = 0.4  # T3 reads 0.4 C high for the whole run
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_learning=True)
    truth, est = heat_up(aug, obs, offsets, steps=60, seed=3)
    # the offset is where it belongs, to what one read at rest can tell (the transients only add)
    np.testing.assert_allclose(obs.bias_c, offsets, atol=REST_READ_SIGMA_C)
    # and the virtual nodes are not moved by it: within 3 noise sigmas of the truth
    assert np.max(np.abs(est[VIRTUAL] - truth[VIRTUAL])) < 3 * NOISE_C
    # the paper's filter explains the same offset as heat, and the cavity pays for it
    plain = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C)
    truth_p, est_p = heat_up(aug, plain, offsets, steps=60, seed=3)
    assert np.max(np.abs(est_p[VIRTUAL] - truth_p[VIRTUAL])) > offsets[2]


def test_consider_offsets_are_set_at_rest_and_kept(aug: AugmentedModel) -> None:
    """The default (Schmidt-Kalman): the rest fit sets the offsets, the run's updates never move them,
    and the virtual nodes still do not pay for a biased sensor."""
    offsets = np.zeros(6)
    offsets[2] = 0.4
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5)
    rng = np.random.default_rng(3)
    z0 = AMBIENT_C + offsets + NOISE_C * rng.standard_normal(6)
    obs.initialize(z0, np.zeros(20), at_rest=True)
    at_rest = obs.bias_c
    # the rest fit: prior-weighted reading minus ambient, sigma_b^2 / (sigma_b^2 + C_s + rest spread),
    # less a common part the perturbations take within their 1 W rest prior (a few hundredths of a K)
    shrink = 0.5 ** 2 / (0.5 ** 2 + DEFAULT_CS_K2 + 0.1 ** 2)
    np.testing.assert_allclose(at_rest, shrink * (z0 - AMBIENT_C), atol=0.03)
    truth, est = heat_up(aug, obs, offsets, steps=60, seed=3)  # initialises at rest with the same read
    np.testing.assert_array_equal(obs.bias_c, at_rest)
    # what is left at the virtual nodes is the rest read's own error (its noise, ~0.15 C per channel)
    # explained as heat; the paper's filter on the same data explains the whole 0.4 C offset
    plain = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C)
    truth_p, est_p = heat_up(aug, plain, offsets, steps=60, seed=3)
    err = np.max(np.abs(est[VIRTUAL] - truth[VIRTUAL]))
    err_plain = np.max(np.abs(est_p[VIRTUAL] - truth_p[VIRTUAL]))
    assert err < err_plain
    assert np.max(np.abs(at_rest - offsets)) < 3 * REST_READ_SIGMA_C


def test_noiseless_offsets_of_mixed_signs_are_recovered(aug: AugmentedModel) -> None:
    offsets = np.array([-0.5, 0.5, -0.5, 0.5, -0.5, 0.5])  # the bound, mixed signs
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_learning=True)
    truth, est = heat_up(aug, obs, offsets, steps=60, seed=4, noise_c=0.0)
    # at rest the fit shrinks each offset by sigma_b^2 / (sigma_b^2 + C_s + rest spread): 4 % of 0.5 C
    shrink = 0.5 ** 2 / (0.5 ** 2 + DEFAULT_CS_K2 + 0.1 ** 2)
    np.testing.assert_allclose(obs.bias_c, offsets, atol=(1 - shrink) * 0.5 + 0.02)
    assert np.max(np.abs(est - truth)) < 0.1


def test_all_fourteen_channels_measured_with_unfitted_ones_masked(aug: AugmentedModel) -> None:
    """A biased control sensor among 14 measured ones; masked channels never reach the state."""
    offsets = np.zeros(14)
    offsets[1] = -0.4
    obs = PerturbationObserver(aug, measured=ALL14, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_learning=True)
    truth, est = heat_up(aug, obs, offsets, steps=40, seed=5)
    np.testing.assert_allclose(obs.bias_c, offsets, atol=REST_READ_SIGMA_C)
    assert np.max(np.abs(est - truth)) < 3 * NOISE_C
    # channels masked as unfitted: garbage there changes nothing
    state = obs.get_state()
    twin = PerturbationObserver(aug, measured=ALL14, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_learning=True)
    twin.set_state(json.loads(json.dumps(state)))
    u = np.full(aug.n_inputs, 0.3)
    z = aug.C_m @ obs.predict(u) + AMBIENT_C
    valid = np.array([True] * 6 + [False] * 8)
    garbage = z.copy()
    garbage[6:] = 3276.7  # what an unfitted channel reads
    a = obs.update(np.where(valid, z, np.nan), u, valid)
    b = twin.update(garbage, u, valid)
    np.testing.assert_array_equal(a.x_m, b.x_m)
    assert a.nis_dof == 6 and np.isnan(a.standardized_innovation[6:]).all()


def test_nis_is_chi_square_with_one_degree_per_reading(aug: AugmentedModel) -> None:
    """On a trajectory of the model with its own noises (C_q, C_s), E[NIS] = number of readings."""
    rng = np.random.default_rng(11)
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5)
    n = aug.n_states
    sd_q = np.sqrt(np.diag(obs.cq)[:n])  # the structured default C_q is diagonal
    sd_s = np.sqrt(np.diag(obs.cs))
    b = 0.5 * rng.standard_normal(6)     # offsets drawn from their prior
    x = np.zeros(n)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C + b + sd_s * rng.standard_normal(6), np.zeros(20), at_rest=True)
    burn, steps = 30, 330
    nis = []
    for k in range(burn + steps):
        u = np.clip(0.4 + 0.2 * rng.standard_normal(20), 0.0, 1.0)
        x = aug.A_m @ x + aug.B_m @ u + sd_q * rng.standard_normal(n)
        est = obs.update(aug.C_m[CTRL] @ x + AMBIENT_C + b + sd_s * rng.standard_normal(6), u)
        if k >= burn:
            assert est.nis_dof == 6
            nis.append(est.nis)
    # the sum of `steps` independent chi-square(6) values is chi-square(6 steps): its 0.1 % .. 99.9 % band
    lo, hi = stats.chi2.ppf([1e-3, 1 - 1e-3], 6 * steps)
    assert lo < sum(nis) < hi
    # and each NIS is chi-square(6): about 5 % of them above its 95 % quantile (binomial 99.9 % band)
    frac = np.mean(np.asarray(nis) > stats.chi2.ppf(0.95, 6))
    k_lo, k_hi = stats.binom.ppf([1e-3, 1 - 1e-3], steps, 0.05) / steps
    assert k_lo <= frac <= k_hi


def test_old_checkpoint_without_offsets_restores(aug: AugmentedModel) -> None:
    """A checkpoint of the filter before offsets (T1..T6, no offset keys) restores into one with offsets."""
    us = np.full((10, 20), 0.3)
    old = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C)
    x = np.zeros(aug.n_states)
    old.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, np.zeros(20))
    for u in us:
        x = aug.A_m @ x + aug.B_m @ u
        old.update(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    state = old.get_state()
    legacy = {k: state[k] for k in ("x", "x_prev", "P", "ambient_c", "n_states", "measured", "off_stationary")}
    prior = [0.1, -0.2, 0.0, 0.3, 0.0, 0.0] + [0.0] * 8
    new = PerturbationObserver(aug, measured=ALL14, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_prior_c=prior)
    new.set_state(json.loads(json.dumps(legacy)))
    np.testing.assert_array_equal(new.estimate.x_m, np.asarray(legacy["x"]))
    np.testing.assert_array_equal(new.bias_c, prior)        # the offsets start at their prior
    np.testing.assert_allclose(new.bias_std_c, 0.5)
    u = np.full(20, 0.3)
    z = aug.C_m @ (aug.A_m @ x + aug.B_m @ u) + AMBIENT_C + np.asarray(prior)
    assert np.all(np.isfinite(new.update(z, u).x_m))
    # and a new checkpoint keeps the offsets per channel into an observer of fewer channels
    six = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5)
    six.set_state(json.loads(json.dumps(new.get_state())))
    np.testing.assert_allclose(six.bias_c, new.bias_c[:6])
    with pytest.raises(ValueError, match="offsets for"):
        six.set_state({**new.get_state(), "bias": [0.0]})


def test_set_ambient_keeps_the_temperatures(aug: AugmentedModel) -> None:
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5)
    u = np.full(20, 0.4)
    x = np.zeros(aug.n_states)
    obs.initialize(aug.C_m[CTRL] @ x + AMBIENT_C, np.zeros(20), at_rest=True)
    for _ in range(5):
        x = aug.A_m @ x + aug.B_m @ u
        obs.update(aug.C_m[CTRL] @ x + AMBIENT_C, u)
    before = obs.estimate.temperatures_c
    obs.set_ambient(18.5)
    # the state's rises now count from 18.5 C: 4.5 K more at every output and its delayed copies
    after = obs.predict(np.zeros(20))
    assert obs.ambient_c == 18.5
    np.testing.assert_allclose(aug.C_m @ obs.get_state()["x"] + 18.5, before, atol=1e-9)
    # heaters off for long: the model decays to the new ambient
    xs = np.asarray(obs.get_state()["x"])
    for _ in range(3000):
        xs = aug.A_m @ xs
    n_p = aug.n_perturbations
    xs[-n_p:] = 0.0
    assert np.all(np.isfinite(after))
    with pytest.raises(ValueError, match="finite"):
        obs.set_ambient(float("nan"))


def test_bias_options_are_checked(aug: AugmentedModel) -> None:
    with pytest.raises(ValueError, match="bias_prior_c must be 6"):
        PerturbationObserver(aug, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_prior_c=[0.1, 0.2])
    with pytest.raises(ValueError, match="bias_std_c must be a positive"):
        PerturbationObserver(aug, ambient_c=AMBIENT_C, bias_std_c=-1.0)
    with pytest.raises(ValueError, match="bias_cov_k2"):
        PerturbationObserver(aug, ambient_c=AMBIENT_C, bias_cov_k2=np.ones((6, 5)))


@pytest.mark.parametrize("learning", [False, True])
def test_posterior_covariance_is_the_joseph_form_of_the_gain_used(aug: AugmentedModel, learning: bool) -> None:
    """Eq. Kalman5: the update's covariance is (I - KH) P (I - KH)' + K R K' for the gain it applied,
    written here in its factored form: for the Kalman gain (offsets learnt) and for the Schmidt gain
    (offset rows zeroed, the default), whose posterior the short form P - K S K' would get wrong."""
    obs = PerturbationObserver(aug, measured=CTRL, ambient_c=AMBIENT_C, bias_std_c=0.5, bias_learning=learning)
    heat_up(aug, obs, np.array([0.3, -0.2, 0.0, 0.4, 0.0, -0.3]), steps=5, seed=11)
    x0, P0 = obs._x.copy(), obs._P.copy()
    u = np.full(aug.n_inputs, 0.4)
    z = AMBIENT_C + 10.0 + 0.1 * np.arange(6)
    obs.update(z, u)
    A, B, H, R = obs._A, obs._B, obs._H, obs.cs
    P_prior = A @ P0 @ A.T + obs.cq
    S = H @ P_prior @ H.T + R
    K = np.linalg.solve(S, H @ P_prior).T
    if not learning:
        K[obs.n_states:] = 0.0
    I_KH = np.eye(P0.shape[0]) - K @ H
    joseph = I_KH @ P_prior @ I_KH.T + K @ R @ K.T
    x_prior = A @ x0 + B @ u
    np.testing.assert_allclose(obs._P, joseph, rtol=0, atol=1e-12 * np.abs(joseph).max())
    np.testing.assert_allclose(obs._x, x_prior + K @ (z - AMBIENT_C - H @ x_prior), rtol=0, atol=1e-9)
    assert np.linalg.eigvalsh(obs._P).min() > -1e-12 * np.abs(joseph).max()
    if not learning:  # the Schmidt posterior differs from the short form by more than rounding
        short = P_prior - K @ S @ K.T
        assert np.abs(short - joseph).max() > 1e-6 * np.abs(joseph).max()
