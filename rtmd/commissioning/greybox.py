"""Step (c): grey-box refinement of the FE-derived ROM from the mold's own data.

A 12-hour experiment cannot support a blind fit of the ROM's ~400 ARX
coefficients, but it pins down the few physical numbers in which a real mold
differs from the model it was identified on. The shipped ROM (Eq. ARX_eq,
identified on the FE plant) is the prior; the refinement fits

- a gain factor gamma_j per heater (the heater's real power and thermal
  coupling against its rating): every input coefficient of heater j is scaled,
  b_i[:, j] <- gamma_j b_i[:, j] (i = 0..s);
- a loss coefficient lambda_g per group of channels (``rtmd commission``: one
  per block, upper and lower, whose faces lose heat by different convection
  laws), scaling the ambient coupling (the free response): with
  L = I - sum_i a_i the "leak" of Eq. ARX_eq (its static gain is
  L^-1 sum_i b_i), row i of a_0 loses lambda_g(i) times row i of L, so row i
  of the leak becomes (1 + lambda_g(i)) times the prior's: those channels'
  losses scale, the conduction stays;
by least squares (``scipy.optimize.least_squares``, trust-region reflective,
bounded) on the multi-step prediction error of every fitted channel: from
every sample, the model runs ``horizon`` steps (default the paper's MPC
horizon, 6 x 200 s) from the measured ARX state on the measured duties, as the
MPC's prediction does (Eq. MPC_eq). Gaussian priors on the gains (centred on 1,
or on the heater's electrical power ratio when the current check measured it)
and on lambda (centred on 0) enter as extra residuals. A free-run (output
error) fit was tried first and rejected: over hours the FE model's constant
h = 15 W/(m2 K) against the mold's temperature-dependent convection is a
drift a constant factor cannot follow, and a free-run fit bends the gains to
follow it; the observer's perturbation states absorb that drift in operation,
so the fit judges what the MPC uses, the next 20 minutes.

Ambient and offsets
-------------------
A linear model in rises sees only the level c_i = ambient + offset_i of each
channel (T_meas,i = c_i + y_i). At rest (heaters off long enough, the mold at
ambient throughout) the rise is zero, so each reading is its level:
:func:`levels_at_rest` measures them before the first pulse; they are fixed in
the fit. The ambient is either given (operator / config) or taken as the
median of the levels (most thermocouples of a mold are calibrated: the median
is untouched by a few biased ones); each channel's offset is c_i - ambient.

Uncertainty
-----------
Standard errors from the Gauss-Newton covariance s^2 (J^T J)^-1 at the
solution (priors included as information), with s^2 the data residuals'
variance inflated by horizon x (1 + rho)/(1 - rho): the windows overlap (each
reading is the target of up to ``horizon`` of them) and rho is the lag-1
autocorrelation of the one-step errors; the plain formula would be optimistic. The ambient's error is the median's,
1.2533 x 1.4826 MAD / sqrt(n).

Units: temperatures C, rises K, duties 0..1, times s.
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import least_squares

from rtmd.commissioning.data import Segment
from rtmd.model.arx import ArxModel, check_physical
from rtmd.model.rom import ReducedOrderModel, build_statespace

__all__ = [
    "GreyBoxParameters",
    "GreyBoxFit",
    "apply_parameters",
    "fit_greybox",
    "commissioned_rom",
    "simulate_segment",
    "arx_states",
    "multistep_errors",
    "levels_at_rest",
    "fill_unmeasured",
    "DEFAULT_HORIZON",
    "GAIN_PRIOR_SIGMA",
    "COUPLING_PRIOR_SIGMA",
    "LOSS_PRIOR_SIGMA",
    "GAIN_BOUNDS",
    "LOSS_BOUNDS",
    "MEDIAN_EFFICIENCY",
    "MAD_TO_SIGMA",
]

#: Prior standard deviation of a heater gain factor (a heater within +-10 % of its rating is usual).
GAIN_PRIOR_SIGMA = 0.1
#: The same when the heater's electrical power was measured apart (its current) and the inputs are
#: rated-power-equivalent duties: the gain is then its thermal coupling to the steel alone (the FE
#: model has the geometry; a cartridge's contact in its bore varies by a few percent).
COUPLING_PRIOR_SIGMA = 0.03
#: Prior standard deviation of the loss coefficient lambda (losses within +-50 % of the FE model's).
LOSS_PRIOR_SIGMA = 0.5
#: Bounds of a gain factor (outside: a wiring fault, caught by the check of step a).
GAIN_BOUNDS = (0.3, 1.7)
#: Bounds of lambda.
LOSS_BOUNDS = (-0.6, 2.0)
#: Standard error of a median relative to a mean for normal data: sqrt(pi / 2).
MEDIAN_EFFICIENCY = math.sqrt(math.pi / 2.0)
#: MAD to standard deviation for normal data.
MAD_TO_SIGMA = 1.4826
#: Noise floor of a residual standard deviation, K (the station reports 0.1 C steps).
RESIDUAL_FLOOR_K = 0.05
#: Largest lag-1 autocorrelation used in the variance inflation (keeps the factor finite).
MAX_RHO = 0.95
#: Prediction horizon of the fit, steps of Ts (the paper's MPC horizon N_p = 6, i.e. 1200 s).
DEFAULT_HORIZON = 6
#: Largest number of residual evaluations of the solver.
MAX_NFEV = 100


@dataclass(frozen=True)
class GreyBoxParameters:
    """The refined physical numbers: heater gains, loss coefficient, channel levels.

    Attributes
    ----------
    gains : (n_u,) gain factor per heater (1 = as the prior ROM).
    loss : (n_groups,) lambda per loss group, the losses of its channels scale by 1 + lambda.
    levels_c : (n_y,) reading at zero rise per channel (ambient + offset), C; NaN where not fitted.
    loss_groups : (n_y,) loss group of each channel. loss_labels : name of each group.
    """

    gains: NDArray[np.float64]
    loss: NDArray[np.float64]
    levels_c: NDArray[np.float64]
    loss_groups: NDArray[np.int_]
    loss_labels: tuple[str, ...] = ("all channels",)

    def model(self, prior: ArxModel) -> ArxModel:
        """The prior's ARX model with these parameters (:func:`apply_parameters`)."""
        return apply_parameters(prior, self.gains, self.loss, self.loss_groups)


def apply_parameters(prior: ArxModel, gains: NDArray[np.float64], loss: float | NDArray[np.float64],
                     loss_groups: NDArray[np.int_] | None = None) -> ArxModel:
    """The prior ARX model with heater gains and loss coefficient(s) applied (module docstring).

    ``loss`` is one lambda, or one per loss group with ``loss_groups`` (n_y,) naming each channel's
    group: row i of the leak scales by 1 + lambda of its group.
    """
    a = np.array(prior.a, dtype=float, copy=True)
    b = np.asarray(prior.b, dtype=float) * np.asarray(gains, dtype=float)[None, None, :]
    leak = np.eye(prior.n_y) - a.sum(axis=0)
    lam = np.atleast_1d(np.asarray(loss, dtype=float))
    groups = np.zeros(prior.n_y, dtype=int) if loss_groups is None else np.asarray(loss_groups, dtype=int)
    a[0] = a[0] - lam[groups][:, None] * leak
    return ArxModel(a=a, b=b)


def simulate_segment(model: ArxModel, seg: Segment, levels_c: NDArray[np.float64]) -> NDArray[np.float64]:
    """Free-run readings of a segment, C.

    A segment that starts at rest starts from zero rise (its past duties zero): the model runs on the
    duties from sample 0. Any other starts from its first lag+1 measured samples. Channels not
    fitted (NaN levels or readings) are simulated from zero rise; their rows are meaningless.
    """
    lv = np.where(np.isfinite(levels_c), levels_c, 0.0)
    L = model.lag
    if seg.at_rest:
        u = np.vstack([np.zeros((L, model.n_u)), seg.duties])
        sim = model.simulate(np.zeros((L + 1, model.n_y)), u)[L:]
        return sim + lv
    y = fill_unmeasured(seg.readings_c - np.where(np.isfinite(levels_c), levels_c, np.nan))
    sim = model.simulate(y[:L + 1], seg.duties)
    return sim + lv


@dataclass
class GreyBoxFit:
    """What :func:`fit_greybox` found, with its standard errors and fit figures.

    Attributes
    ----------
    params : the estimates.
    gains_se, loss_se, levels_se_c : standard errors (same shapes).
    ambient_c, ambient_se_c : ambient (given or the median of the levels), C.
    ambient_source : "given" or "median of the fitted levels".
    offsets_c : (n_y,) levels - ambient, C (NaN where not fitted).
    fitted : (n_y,) bool, channels used as outputs.
    gain_prior : (n_u,) prior centres of the gains.
    rms_train_k : free-run RMS over the training data, K, before (prior ROM, levels from the
        rest readings) and after the fit.
    n_residuals, n_parameters, nfev, wall_s, rho, status : solver figures.
    """

    params: GreyBoxParameters
    gains_se: NDArray[np.float64]
    loss_se: NDArray[np.float64]
    levels_se_c: NDArray[np.float64]
    ambient_c: float
    ambient_se_c: float
    ambient_source: str
    offsets_c: NDArray[np.float64]
    fitted: NDArray[np.bool_]
    gain_prior: NDArray[np.float64]
    rms_train_k: dict = field(default_factory=dict)
    n_residuals: int = 0
    n_parameters: int = 0
    nfev: int = 0
    wall_s: float = 0.0
    rho: float = 0.0
    status: str = ""

    def summary(self, output_ids: Sequence[str], input_ids: Sequence[str]) -> dict:
        """JSON-serializable figures (for the ROM metadata and the report)."""
        fit = [i for i in range(len(output_ids)) if self.fitted[i]]
        return {
            "gains": {h: float(g) for h, g in zip(input_ids, self.params.gains, strict=True)},
            "gains_se": {h: float(g) for h, g in zip(input_ids, self.gains_se, strict=True)},
            "gain_prior": {h: float(g) for h, g in zip(input_ids, self.gain_prior, strict=True)},
            "loss": {k: float(v) for k, v in zip(self.params.loss_labels, self.params.loss, strict=True)},
            "loss_se": {k: float(v) for k, v in zip(self.params.loss_labels, self.loss_se, strict=True)},
            "loss_groups": {output_ids[i]: self.params.loss_labels[g] for i, g in enumerate(self.params.loss_groups)},
            "ambient_c": float(self.ambient_c), "ambient_se_c": float(self.ambient_se_c),
            "ambient_source": self.ambient_source,
            "sensor_offsets_c": {output_ids[i]: float(self.offsets_c[i]) for i in fit},
            "levels_se_c": {output_ids[i]: float(self.levels_se_c[i]) for i in fit},
            "fitted_channels": [output_ids[i] for i in fit],
            "rms_train_k": self.rms_train_k, "n_residuals": self.n_residuals,
            "n_parameters": self.n_parameters, "nfev": self.nfev, "wall_s": self.wall_s,
            "residual_lag1_autocorrelation": self.rho, "status": self.status,
        }


def fill_unmeasured(rise_k: NDArray[np.float64]) -> NDArray[np.float64]:
    """Rises with every missing channel (NaN) replaced by the mean rise of the channels read at that sample, K.

    The ARX state holds every channel's past; a channel not fitted (molding: T7..T14) has no reading,
    and the mean of its neighbours' rises is a closer guess than zero (the cavity is near uniform).
    """
    y = np.asarray(rise_k, dtype=float)
    ok = np.isfinite(y)
    if ok.all():
        return y
    n = ok.sum(axis=1)
    mean = np.where(n > 0, np.where(ok, y, 0.0).sum(axis=1) / np.maximum(n, 1), 0.0)
    return np.where(ok, y, mean[:, None])


def _window_states(y: NDArray[np.float64], u: NDArray[np.float64], r: int, s: int, lag: int, horizon: int,
                   at_rest: bool) -> tuple[NDArray[np.float64], NDArray[np.int_], NDArray[np.float64]]:
    """ARX states (n_x, n_windows) at every window start, the starts, and the padded duties.

    X_t = [y_t; ...; y_{t-r+1}; u_{t-1}; ...; u_{t-s}] (Eq. ROM_ss_eq). A segment at rest is padded
    with ``lag`` samples of zero rise and zero duty before sample 0, so windows start from t = 0.
    """
    pad = lag if at_rest else 0
    yp = np.vstack([np.zeros((pad, y.shape[1])), y]) if pad else y
    up = np.vstack([np.zeros((pad, u.shape[1])), u]) if pad else u
    first = lag  # padded index of the first start with a full history
    last = up.shape[0] - horizon
    starts = np.arange(first, last + 1)
    rows = [yp[starts - i] for i in range(r)] + [up[starts - i] for i in range(1, s + 1)]
    return np.hstack(rows).T, starts, up


def arx_states(seg: Segment, levels_c: NDArray[np.float64], r: int, s: int) -> tuple[NDArray[np.float64],
                                                                                       NDArray[np.float64]]:
    """The ROM state X_t (k, n_x) at every sample of ``seg`` with a full history, built from the
    measured rises (readings - ``levels_c``; a channel not read takes its neighbours' mean) and
    duties, and the measured rises at the same samples (k, n_y; NaN where not read), K."""
    lag = max(r, s)
    y = seg.readings_c - levels_c
    X, starts, _ = _window_states(fill_unmeasured(y), seg.duties, r, s, lag, 0, seg.at_rest)
    yp = np.vstack([np.full((lag, y.shape[1]), 0.0), y]) if seg.at_rest else y
    return X.T, yp[starts]


def multistep_errors(model: ArxModel, seg: Segment, levels_c: NDArray[np.float64], horizon: int
                     ) -> NDArray[np.float64]:
    """Prediction errors (n_windows, horizon, n_y) of ``model``, K: from every sample, 1..horizon steps ahead.

    Each window starts from the measured ARX state (readings minus ``levels_c``) and runs on the
    measured duties (Eq. ROM_ss_eq), as the MPC's prediction does over its horizon.
    """
    from rtmd.model.arx import arx_state_matrices

    A, B, _ = arx_state_matrices(model)
    L = model.lag
    y = seg.readings_c - levels_c
    yp_all = np.vstack([np.zeros((L, y.shape[1])), y]) if seg.at_rest else y
    X, starts, up = _window_states(fill_unmeasured(y), seg.duties, model.r, model.s, L, horizon,
                                   seg.at_rest)
    ny = model.n_y
    out = np.empty((starts.size, horizon, ny))
    for h in range(horizon):
        X = A @ X + B @ up[starts + h].T
        out[:, h] = X[:ny].T - yp_all[starts + h + 1]
    return out


def fit_greybox(prior: ReducedOrderModel, segments: Sequence[Segment], *, fitted: NDArray[np.bool_],
                levels_c: NDArray[np.float64], levels_se_c: NDArray[np.float64] | None = None,
                gain_prior: NDArray[np.float64] | None = None, ambient_c: float | None = None,
                horizon: int = DEFAULT_HORIZON, loss_groups: NDArray[np.int_] | None = None,
                loss_labels: Sequence[str] | None = None,
                gain_prior_sigma: float | NDArray[np.float64] = GAIN_PRIOR_SIGMA,
                loss_prior_sigma: float = LOSS_PRIOR_SIGMA, noise_k: float = 0.1,
                weighting: str = "effective") -> GreyBoxFit:
    """Least-squares grey-box fit of the heater gains and the loss coefficient on multi-step prediction error.

    Parameters
    ----------
    prior : the FE-derived ROM (its ARX coefficients are the structure refined).
    segments : training data.
    fitted : (n_y,) channels used as outputs (answering, not masked); the others get no residual.
    levels_c : (n_y,) each channel's reading at zero rise (ambient + offset), C, measured at rest
        (:func:`levels_at_rest`); fixed in the fit.
    levels_se_c : their standard errors, C (default 0).
    gain_prior : (n_u,) prior centre of each gain factor (default 1; e.g. the electrical power ratio).
    ambient_c : the ambient if known (operator, config); default the median of the fitted levels.
    horizon : prediction steps of every window (default: the paper's MPC horizon, 6).
    loss_groups, loss_labels : (n_y,) loss group of each channel and the groups' names (default one
        group: one lambda for the whole mold).
    gain_prior_sigma, loss_prior_sigma : prior standard deviations (the gains': one, or one per heater).
    noise_k : the readings' noise, K: the floor of the data residuals' scale.
    weighting : how the data residuals are scaled against the priors. "effective" (default): fit
        with ``noise_k``, then refit with the scale of the misfit left at that fit, inflated by
        horizon x (1 + rho) / (1 - rho) for the overlapping, autocorrelated windows (as the standard
        errors count it), so that thousands of residuals repeating one model error that no gain
        explains (the FE model's constant h against the mold's convection) do not outweigh the
        priors; "noise": ``noise_k`` alone (every residual an independent reading).

    Raises
    ------
    ValueError
        No fitted channel, no usable segment, or a result that fails the physical checks of the ROM.
    """
    t0 = time.perf_counter()
    arx0 = prior.arx
    n_y, n_u, L = arx0.n_y, arx0.n_u, arx0.lag
    fitted = np.asarray(fitted, dtype=bool) & np.isfinite(levels_c)
    if fitted.shape != (n_y,) or not fitted.any():
        raise ValueError(f"fit_greybox: need a (n_y={n_y},) mask with at least one fitted channel with a level")
    segs = [s for s in segments if s.n_samples > L + horizon]
    if not segs:
        raise ValueError(f"fit_greybox: no segment longer than {L + horizon} samples")
    g0 = np.ones(n_u) if gain_prior is None else np.asarray(gain_prior, dtype=float)
    g_sigma = np.broadcast_to(np.asarray(gain_prior_sigma, dtype=float), (n_u,))
    if not np.all(np.isfinite(g_sigma) & (g_sigma > 0)):
        raise ValueError(f"fit_greybox: gain_prior_sigma must be positive, got {gain_prior_sigma!r}")
    fit_idx = np.flatnonzero(fitted)
    levels = np.where(fitted, np.asarray(levels_c, dtype=float), np.nan)
    sigma = max(float(noise_k), RESIDUAL_FLOOR_K)
    groups = np.zeros(n_y, dtype=int) if loss_groups is None else np.asarray(loss_groups, dtype=int)
    n_g = int(groups.max()) + 1
    labels = tuple(loss_labels) if loss_labels is not None else \
        (("all channels",) if n_g == 1 else tuple(f"group {g}" for g in range(n_g)))
    if groups.shape != (n_y,) or len(labels) != n_g or set(groups.tolist()) != set(range(n_g)):
        raise ValueError(f"fit_greybox: loss_groups must map the {n_y} channels onto groups 0..n-1 "
                         f"with one label each")
    n_p = n_u + n_g

    def data_residuals(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        model = apply_parameters(arx0, theta[:n_u], theta[n_u:n_p], groups)
        out = []
        for seg in segs:
            err = multistep_errors(model, seg, levels, horizon)[:, :, fit_idx]
            out.append(np.where(np.isfinite(err), err, 0.0).ravel())
        return np.concatenate(out)

    def residuals(theta: NDArray[np.float64]) -> NDArray[np.float64]:
        prior_r = np.concatenate([(theta[:n_u] - g0) / g_sigma, theta[n_u:n_p] / loss_prior_sigma])
        return np.concatenate([data_residuals(theta) / sigma, prior_r])

    theta0 = np.concatenate([np.clip(g0, GAIN_BOUNDS[0] + 1e-6, GAIN_BOUNDS[1] - 1e-6), np.zeros(n_g)])
    lo = np.concatenate([np.full(n_u, GAIN_BOUNDS[0]), np.full(n_g, LOSS_BOUNDS[0])])
    hi = np.concatenate([np.full(n_u, GAIN_BOUNDS[1]), np.full(n_g, LOSS_BOUNDS[1])])
    if weighting not in ("effective", "noise"):
        raise ValueError(f"fit_greybox: weighting must be 'effective' or 'noise', got {weighting!r}")
    rms_before = float(np.sqrt(np.mean(data_residuals(np.concatenate([np.ones(n_u), np.zeros(n_g)])) ** 2)))
    res = least_squares(residuals, theta0, bounds=(lo, hi), x_scale="jac", method="trf", max_nfev=MAX_NFEV)
    if weighting == "effective":
        # what the residuals are worth against the priors: their misfit at the fit (model error that
        # no gain explains, besides the sensor noise) over the overlapping, autocorrelated windows,
        # as the standard errors below count it; refit from there with that scale
        r_fit = data_residuals(res.x)
        rho_fit = _lag1_autocorrelation(r_fit, horizon, fit_idx.size)
        sigma = max(sigma, float(np.sqrt(np.mean(r_fit ** 2) * horizon * (1.0 + rho_fit) / (1.0 - rho_fit))))
        res = least_squares(residuals, np.clip(res.x, lo, hi), bounds=(lo, hi), x_scale="jac", method="trf",
                            max_nfev=MAX_NFEV)
    theta = res.x
    gains, loss = theta[:n_u], theta[n_u:n_p]
    r_data = data_residuals(theta)
    # the windows overlap: each reading is the target of up to `horizon` windows (and in the states
    # of the next ones), so the residuals hold ~1/horizon as much independent information as their
    # count says; and the one-step errors may be autocorrelated themselves (lag-1 rho over windows)
    rho = _lag1_autocorrelation(r_data, horizon, fit_idx.size)
    inflate = horizon * (1.0 + rho) / (1.0 - rho)
    s2 = float(np.sum(r_data ** 2) / max(r_data.size - theta.size, 1)) * inflate
    J = res.jac
    n_prior = n_p
    Jd = J[:-n_prior] * sigma  # data rows back in K per parameter unit
    Jp = J[-n_prior:]
    info = Jd.T @ Jd / s2 + Jp.T @ Jp
    try:
        se = np.sqrt(np.clip(np.diag(np.linalg.inv(info)), 0.0, None))
    except np.linalg.LinAlgError:
        se = np.full(theta.size, np.nan)
    lse = np.zeros(n_y) if levels_se_c is None else np.asarray(levels_se_c, dtype=float)
    lse = np.where(fitted, lse, np.nan)
    if ambient_c is None:
        fl = levels[fit_idx]
        amb = float(np.median(fl))
        mad = float(np.median(np.abs(fl - amb)))
        amb_se = MEDIAN_EFFICIENCY * max(MAD_TO_SIGMA * mad, float(np.nanmedian(lse[fit_idx]))) / math.sqrt(fl.size)
        source = "median of the levels at rest"
    else:
        amb, amb_se, source = float(ambient_c), 0.0, "given"
    model = apply_parameters(arx0, gains, loss, groups)
    ss = build_statespace(model, prior.pattern, Ts_s=prior.Ts_s, output_ids=prior.statespace.output_ids,
                          input_ids=prior.statespace.input_ids)
    check_physical(ss.A, ss.B, ss.C, output_ids=list(ss.output_ids), input_ids=list(ss.input_ids))
    return GreyBoxFit(
        params=GreyBoxParameters(gains=gains, loss=loss, levels_c=levels, loss_groups=groups, loss_labels=labels),
        gains_se=se[:n_u], loss_se=se[n_u:n_p],
        levels_se_c=lse, ambient_c=amb, ambient_se_c=amb_se, ambient_source=source, offsets_c=levels - amb,
        fitted=fitted, gain_prior=g0,
        rms_train_k={"prior": rms_before, "commissioned": float(np.sqrt(np.mean(r_data ** 2))),
                     "horizon_steps": horizon},
        n_residuals=int(r_data.size), n_parameters=int(theta.size), nfev=int(res.nfev),
        wall_s=time.perf_counter() - t0, rho=float(rho), status=str(res.message))


def levels_at_rest(readings_c: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each channel's level (mean) and its standard error from readings taken at rest, C.

    Parameters
    ----------
    readings_c : (n, n_y) readings of a mold at rest (heaters off long enough), C; NaN where not answering.
    """
    r = np.asarray(readings_c, dtype=float)
    ok = np.isfinite(r)
    n = ok.sum(axis=0)
    z = np.where(ok, r, 0.0)
    mean = np.where(n > 0, z.sum(axis=0) / np.maximum(n, 1), np.nan)
    dev = np.where(ok, r - mean, 0.0)
    sd = np.where(n > 1, np.sqrt((dev ** 2).sum(axis=0) / np.maximum(n - 1, 1)), np.nan)
    return mean, sd / np.sqrt(np.maximum(n, 1))


def _lag1_autocorrelation(r: NDArray[np.float64], horizon: int, n_out: int) -> float:
    """Lag-1 autocorrelation of the one-step errors over consecutive windows, clipped to [0, MAX_RHO]."""
    block = r.reshape(-1, horizon, n_out)[:, 0, :]
    block = block - block.mean(axis=0)
    den = float(np.sum(block ** 2))
    rho = float(np.sum(block[1:] * block[:-1])) / den if den > 0 else 0.0
    return float(min(max(rho, 0.0), MAX_RHO))


def commissioned_rom(prior: ReducedOrderModel, fit: GreyBoxFit, *, mold_fingerprint: str, data_seed: int,
                     metrics: dict, extra: dict) -> ReducedOrderModel:
    """The ReducedOrderModel artifact of a fit: prior's structure, Ts and P pattern; refined coefficients.

    ``extra`` gets ``sensor_offsets_c`` ({channel: C}, fitted channels) and ``ambient_c`` (C); the
    ROM's ``ambient_ref_c`` is the fitted ambient.
    """
    ids_y, ids_u = prior.statespace.output_ids, prior.statespace.input_ids
    model = fit.params.model(prior.arx)
    ss = build_statespace(model, prior.pattern, Ts_s=prior.Ts_s, output_ids=ids_y, input_ids=ids_u)
    summary = fit.summary(ids_y, ids_u)
    ext = dict(extra)
    ext["sensor_offsets_c"] = summary["sensor_offsets_c"]
    ext["ambient_c"] = summary["ambient_c"]
    return ReducedOrderModel(statespace=ss, arx=model, pattern=prior.pattern,
                             perturbation_labels=prior.perturbation_labels, mold_fingerprint=mold_fingerprint,
                             ambient_ref_c=float(fit.ambient_c), data_seed=int(data_seed), metrics=metrics,
                             extra=ext)
