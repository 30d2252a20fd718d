"""Step (a): heater and thermocouple check from a pulse test, judged against the FE-derived ROM.

The test (run by :mod:`rtmd.commissioning.runner`) is, from a mold at rest:

1. rest: heaters off; every channel's status and its level (reading at zero rise);
2. currents: each heater alone at :data:`CURRENT_CHECK_DUTY` for a few PWM cycles;
   its load current against the rated one (I = duty x P_rated / V, io-map.md);
3. pulses: each heater alone at full duty for one control period, one after the
   other, then a tail with the heaters off.

:func:`check_heater_currents` judges (2): a current near zero is an open heater
(or its output not wired), a ratio far from 1 a heater of another rating. The
ratio is the heater's electrical power against its rating (P = V I at the
supply voltage): it becomes the prior of the heater's gain factor in step (c).

:func:`check_sensors` judges (3) channel by channel. The ROM predicts each
channel's rise p_j(k) for the pulse sequence actually applied; every channel's
measured rise m_i(k) is fitted as m_i = g p_j for every j (least squares
through the origin, RMS residual e_ij). Each heater's pulse starts one period
after the previous one, so the predicted responses differ by channel in shape,
not only in size. The assignment of measured to predicted channels with the
smallest total residual (``scipy.optimize.linear_sum_assignment``) names
swapped channels: i is taken for j when the assignment says so and e_ij is
below :data:`SWAP_RESIDUAL_RATIO` x e_ii. A channel whose predicted rise is
clear (above :data:`MIN_PREDICTED_RISE_K`) but whose gain is below
:data:`MIN_RESPONSE_GAIN` does not answer (not in its bore, broken lead
reading a constant). The delay is the time from the start of the pulse of the
channel's dominant heater (largest predicted rise) until its reading has risen
by :data:`DELAY_RISE_K`, from the readings of every supervision tick.

Heater outputs wired to another heater are not told apart by the currents (the
current is measured at the output); :func:`check_heater_outputs` names them from
the pulse test: for each output, the ROM's prediction with that output's pulse
given to each heater in turn, against the measured rises, and the best
assignment of outputs to heaters. Heaters that no thermocouple sees apart (the
mirror images of each other through the sensors' positions) may not be told
apart; the residual ratio must be clear.

Units: C, K, A, W, s, duty 0..1.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import linear_sum_assignment

from rtmd.model.arx import ArxModel

__all__ = [
    "HeaterCheck",
    "SensorCheck",
    "CheckReport",
    "check_heater_currents",
    "check_sensors",
    "check_heater_outputs",
    "predicted_pulse_rises",
    "CURRENT_CHECK_DUTY",
    "CURRENT_OPEN_FRACTION",
    "CURRENT_RATIO_TOLERANCE",
    "SWAP_RESIDUAL_RATIO",
    "MIN_PREDICTED_RISE_K",
    "MIN_RESPONSE_GAIN",
    "DELAY_RISE_K",
]

#: Duty of each heater during its current check (0..1): above the contract's 20 % open-circuit threshold.
CURRENT_CHECK_DUTY = 0.5
#: A current below this fraction of the expected one is an open heater (the safety layer's near-zero fraction).
CURRENT_OPEN_FRACTION = 0.1
#: A current ratio further than this from 1 is a heater of another rating than the mold definition says.
CURRENT_RATIO_TOLERANCE = 0.2
#: A channel is taken for another when its residual against that channel's prediction is below this
#: fraction of the residual against its own.
SWAP_RESIDUAL_RATIO = 0.5
#: A channel must answer when the ROM predicts a peak rise above this in the pulse test, K.
MIN_PREDICTED_RISE_K = 1.0
#: An output's pulse is judged over the samples from its end to this many periods later.
HEATER_WINDOW_PERIODS = 2
#: Below this gain (measured over predicted rise) a channel does not answer.
MIN_RESPONSE_GAIN = 0.3
#: The delay is measured to this rise above the reading at the start of the dominant pulse, K
#: (three times the contract's 0.1 C noise).
DELAY_RISE_K = 0.3


@dataclass(frozen=True)
class HeaterCheck:
    """One heater's current check: expected and measured mean current, their ratio and a verdict."""

    heater: str
    duty: float
    expected_a: float
    measured_a: float
    ratio: float
    status: str  # "ok", "open", "off rating", "swapped"
    drives: str = ""  # the heater this output heats, by the pulse test ("" = not judged)

    @property
    def fault(self) -> bool:
        """Whether this is a wiring fault that stops commissioning."""
        return self.status in ("open", "swapped")


@dataclass(frozen=True)
class SensorCheck:
    """One thermocouple channel: status at rest, level, response gain, delay, and a verdict."""

    channel: str
    status: str  # "ok", "not fitted", "open", "short", "out of range", "no response", "swapped"
    level_c: float
    gain: float
    delay_s: float
    residual_k: float
    dominant_heater: str = ""
    swapped_with: str = ""

    @property
    def fault(self) -> bool:
        """Whether this is a wiring fault that stops commissioning."""
        return self.status in ("open", "short", "out of range", "no response", "swapped")


@dataclass(frozen=True)
class CheckReport:
    """The heater and sensor tables of step (a)."""

    heaters: tuple[HeaterCheck, ...]
    sensors: tuple[SensorCheck, ...]

    def faults(self) -> list[str]:
        """One line per wiring fault (empty: the mold may be commissioned)."""
        out = [f"heater {h.heater}: open (current {h.measured_a:.2f} A, expected {h.expected_a:.2f} A)"
               if h.status == "open" else f"heater output {h.heater}: swapped, heats {h.drives}"
               for h in self.heaters if h.fault]
        for s in self.sensors:
            if s.fault:
                extra = f" with {s.swapped_with}" if s.swapped_with else ""
                out.append(f"thermocouple {s.channel}: {s.status}{extra}")
        return out

    def markdown(self) -> str:
        """The two tables as markdown."""
        lines = ["| heater | duty | expected A | measured A | ratio | heats (pulse test) | status |",
                 "|---|---|---|---|---|---|---|"]
        for h in self.heaters:
            lines.append(f"| {h.heater} | {h.duty:.2f} | {h.expected_a:.2f} | {h.measured_a:.2f} | "
                         f"{_f(h.ratio, 3)} | {h.drives or '-'} | {h.status} |")
        lines += ["", "| channel | status | level C | gain | delay s | residual K | dominant heater |",
                  "|---|---|---|---|---|---|---|"]
        for s in self.sensors:
            st = s.status + (f" with {s.swapped_with}" if s.swapped_with else "")
            lines.append(f"| {s.channel} | {st} | {_f(s.level_c, 2)} | {_f(s.gain, 3)} | {_f(s.delay_s, 0)} | "
                         f"{_f(s.residual_k, 3)} | {s.dominant_heater} |")
        return "\n".join(lines)

    def as_dict(self) -> dict:
        """JSON-serializable tables."""
        return {"heaters": [h.__dict__ for h in self.heaters], "sensors": [s.__dict__ for s in self.sensors],
                "faults": self.faults()}


def _f(v: float, digits: int) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.{digits}f}"


def check_heater_currents(heater_ids: Sequence[str], rated_w: Sequence[float] | NDArray[np.float64], duty: float,
                          currents_a: NDArray[np.float64], *, supply_v: float) -> list[HeaterCheck]:
    """Judge each heater's mean current during its check at ``duty`` (one entry per heater).

    Parameters
    ----------
    heater_ids, rated_w : the mold's heaters and rated powers, W.
    duty : duty of the check, 0..1.
    currents_a : (n_u,) mean load current of each heater while it alone was on, A.
    supply_v : heater supply voltage, V.
    """
    out = []
    for hid, p, i_meas in zip(heater_ids, rated_w, np.asarray(currents_a, dtype=float), strict=True):
        expected = duty * float(p) / supply_v
        ratio = float(i_meas) / expected if expected > 0 else math.nan
        if not math.isfinite(ratio) or ratio < CURRENT_OPEN_FRACTION:
            status = "open"
        elif abs(ratio - 1.0) > CURRENT_RATIO_TOLERANCE:
            status = "off rating"
        else:
            status = "ok"
        out.append(HeaterCheck(heater=hid, duty=float(duty), expected_a=expected, measured_a=float(i_meas),
                               ratio=ratio, status=status))
    return out


def predicted_pulse_rises(model: ArxModel,
                          duties: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """ROM rises over a test from rest, K: the total (N+1, n_y) and each heater's own (n_u, N+1, n_y)."""
    L = model.lag
    u = np.vstack([np.zeros((L, model.n_u)), np.asarray(duties, dtype=float)])
    total = model.simulate(np.zeros((L + 1, model.n_y)), u)[L:]
    own = np.empty((model.n_u,) + total.shape)
    for j in range(model.n_u):
        uj = np.zeros_like(u)
        uj[:, j] = u[:, j]
        own[j] = model.simulate(np.zeros((L + 1, model.n_y)), uj)[L:]
    return total, own


def check_heater_outputs(model: ArxModel, *, heaters: Sequence[HeaterCheck], answering: NDArray[np.bool_],
                         levels_c: NDArray[np.float64], readings_c: NDArray[np.float64],
                         duties: NDArray[np.float64]) -> list[HeaterCheck]:
    """Which heater each output heats, from the pulse test (the heater checks with ``drives`` set).

    For output j, the ROM's prediction of the test with j's own contribution replaced by heater
    k's response to j's duties is compared with the measured rises of the answering channels
    over the :data:`HEATER_WINDOW_PERIODS` + 1 samples after j's full-duty pulse (RMS residual
    r_jk); the assignment of outputs to heaters with the smallest total residual
    (``linear_sum_assignment``) names outputs wired to another heater: j heats k when the
    assignment says so and r_jk < :data:`SWAP_RESIDUAL_RATIO` x r_jj. Open outputs are not judged.
    """
    u = np.asarray(duties, dtype=float)
    n_u = u.shape[1]
    L = model.lag
    total, own = predicted_pulse_rises(model, u)
    ch = np.flatnonzero(np.asarray(answering, dtype=bool))
    measured = (np.asarray(readings_c, dtype=float) - np.asarray(levels_c, dtype=float))[:, ch]
    judged = [j for j in range(n_u) if heaters[j].status != "open" and np.any(u[:, j] >= 1.0)]
    resid = np.full((n_u, n_u), 1e9)
    for j in judged:
        p0 = int(np.flatnonzero(u[:, j] >= 1.0)[0])  # the pulse (full duty) of output j
        win = slice(p0 + 1, min(p0 + 2 + HEATER_WINDOW_PERIODS, u.shape[0] + 1))
        rest = total - own[j]
        for k in judged:
            uk = np.zeros((L + u.shape[0], n_u))
            uk[L:, k] = u[:, j]
            resp = model.simulate(np.zeros((L + 1, model.n_y)), uk)[L:]
            resid[j, k] = float(np.sqrt(np.mean((measured[win] - (rest + resp)[win][:, ch]) ** 2)))
    out = list(heaters)
    if not judged or ch.size == 0:
        return out
    rows, cols = linear_sum_assignment(resid[np.ix_(judged, judged)])
    for r_, c_ in zip(rows, cols, strict=True):
        j, k = judged[r_], judged[c_]
        h = out[j]
        if k != j and resid[j, k] < SWAP_RESIDUAL_RATIO * resid[j, j]:
            out[j] = HeaterCheck(h.heater, h.duty, h.expected_a, h.measured_a, h.ratio, "swapped",
                                 drives=heaters[k].heater)
        else:
            out[j] = HeaterCheck(h.heater, h.duty, h.expected_a, h.measured_a, h.ratio, h.status, drives=h.heater)
    return out


def check_sensors(model: ArxModel, *, channel_ids: Sequence[str], heater_ids: Sequence[str],
                  rest_status: Sequence[str], levels_c: NDArray[np.float64], readings_c: NDArray[np.float64],
                  duties: NDArray[np.float64], pulse_start_s: NDArray[np.float64], fine_t_s: NDArray[np.float64],
                  fine_readings_c: NDArray[np.float64], unfitted: Sequence[str] = ()) -> list[SensorCheck]:
    """Judge every thermocouple channel from the pulse test (module docstring).

    Parameters
    ----------
    model : the prior ROM's ARX model (rises above ambient).
    channel_ids, heater_ids : ids in model order.
    rest_status : per channel the station's status at rest ("ok", "open", "short", "out of range", ...).
    levels_c : (n_y,) readings at rest, C (NaN where not answering).
    readings_c : (N+1, n_y) readings at the Ts samples of the test (sample 0 at rest), C.
    duties : (N, n_u) mean duties over each interval of the test.
    pulse_start_s : (n_u,) plant time each heater's pulse started, s (NaN: not pulsed).
    fine_t_s, fine_readings_c : every supervision read of the test, s and C.
    unfitted : channel ids the configuration declares not fitted.
    """
    ny = len(channel_ids)
    total, own = predicted_pulse_rises(model, duties)
    measured = np.asarray(readings_c, dtype=float) - np.asarray(levels_c, dtype=float)
    answering = np.array([rest_status[i] == "ok" and channel_ids[i] not in unfitted
                          and np.all(np.isfinite(measured[:, i])) for i in range(ny)])
    idx = np.flatnonzero(answering)
    gain = np.full((ny, ny), np.nan)
    resid = np.full((ny, ny), np.inf)
    for i in map(int, idx):
        for j in map(int, idx):
            p = total[:, j]
            pp = float(p @ p)
            if pp <= 0:
                continue
            g = float(measured[:, i] @ p) / pp
            gain[i, j] = g
            resid[i, j] = float(np.sqrt(np.mean((measured[:, i] - g * p) ** 2)))
    assign = {int(i): int(i) for i in idx}
    if idx.size:
        cost = resid[np.ix_(idx, idx)]
        rows, cols = linear_sum_assignment(np.where(np.isfinite(cost), cost, 1e9))
        assign = {int(idx[r]): int(idx[c]) for r, c in zip(rows, cols, strict=True)}
    peak_own = own.max(axis=1)  # (n_u, n_y)
    out = []
    fine_t = np.asarray(fine_t_s, dtype=float)
    fine_y = np.asarray(fine_readings_c, dtype=float)
    for i, ch in enumerate(channel_ids):
        level = float(levels_c[i]) if math.isfinite(float(levels_c[i])) else math.nan
        if ch in unfitted:
            out.append(SensorCheck(ch, "not fitted", level, math.nan, math.nan, math.nan))
            continue
        if rest_status[i] != "ok" or not answering[i]:
            st = rest_status[i] if rest_status[i] != "ok" else "open"
            out.append(SensorCheck(ch, st, level, math.nan, math.nan, math.nan))
            continue
        j = assign[i]
        status, other = "ok", ""
        if j != i and resid[i, j] < SWAP_RESIDUAL_RATIO * resid[i, i]:
            status, other = "swapped", channel_ids[j]
        else:
            j = i
        dom = int(np.argmax(peak_own[:, j]))
        if status == "ok" and float(total[:, i].max()) > MIN_PREDICTED_RISE_K and gain[i, i] < MIN_RESPONSE_GAIN:
            status = "no response"
        delay = _delay(fine_t, fine_y[:, i], float(pulse_start_s[dom]))
        out.append(SensorCheck(ch, status, level, float(gain[i, j]), delay, float(resid[i, j]),
                               dominant_heater=heater_ids[dom], swapped_with=other))
    return out


def _delay(t: NDArray[np.float64], y: NDArray[np.float64], t0: float) -> float:
    """Time from ``t0`` until ``y`` exceeds its value at ``t0`` by DELAY_RISE_K, s (NaN if never)."""
    if not math.isfinite(t0) or t.size == 0:
        return math.nan
    after = t >= t0
    if not np.any(after):
        return math.nan
    k0 = int(np.argmax(after))
    base = y[k0]
    hit = np.flatnonzero(after & (y >= base + DELAY_RISE_K))
    return float(t[hit[0]] - t0) if hit.size else math.nan
