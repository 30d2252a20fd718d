"""The MPC's corner cost (rtmd/control/corner_cost.py): corners found where the reference leaves the
chord between two instants, the QP's blocks against the direct cost, and the plan it changes."""
from __future__ import annotations

import numpy as np
import pytest

from rtmd.control.base import ControlInputError, ControlInputs, ControllerSettings, build_controller
from rtmd.control.corner_cost import CORNER_SUBSTEPS, find_corners
from rtmd.control.mpc import MPCController
from rtmd.model.rom import reference_rom
from rtmd.mold import reference_mold
from tests.control.conftest import synthetic_estimate

TS_S = 200.0
RATE_C_PER_S = 2.0 / 60.0


def _fine(t0_s: float, ramp_end_s: float, horizon: int, n: int = CORNER_SUBSTEPS, r0_c: float = 120.0,
          t_ramp_s: float = 0.0) -> np.ndarray:
    """A 2 C/min ramp from ``r0_c`` at ``t_ramp_s`` ending at ``ramp_end_s``, at t0 + m Ts / n."""
    t = t0_s + np.arange(horizon * n + 1) * TS_S / n
    return r0_c + RATE_C_PER_S * (np.clip(t, t_ramp_s, ramp_end_s) - t_ramp_s)


def test_corners_are_the_fine_samples_off_the_chord_of_their_interval() -> None:
    # the ramp ends 150 s into the first period: its three inner samples leave the chord
    corners = find_corners(_fine(8400.0, 8550.0, 6), 6)
    assert [(c.j, c.a) for c in corners] == [(0, 0.25), (0, 0.5), (0, 0.75)]
    end = 120.0 + RATE_C_PER_S * 8550.0
    assert corners[-1].rise_k == pytest.approx(end)   # at 8550 s the reference is the hold's already
    # a straight ramp, a hold, and a corner on an instant have none
    assert find_corners(_fine(8000.0, 1e9, 6), 6) == ()
    assert find_corners(np.full(6 * 4 + 1, 185.0), 6) == ()
    assert find_corners(_fine(8400.0, 8600.0, 6), 6) == ()
    # a ramp ending 50 s into the third period
    assert {c.j for c in find_corners(_fine(8000.0, 8450.0, 6), 6)} == {2}
    with pytest.raises(ValueError, match="horizon x n"):
        find_corners(np.zeros(6 * 4), 6)
    with pytest.raises(ValueError, match="not finite"):
        find_corners(np.full(6 * 4 + 1, np.nan), 6)


@pytest.fixture(scope="module")
def model():
    return reference_rom().augmented()


def _now_c(model) -> float:
    """The mean of the synthetic state's outputs now, C (the ramps below start there)."""
    return float(np.mean(_inputs(model, None).readings_c))


def _inputs(model, fine: np.ndarray | None, horizon: int = 6, ref: np.ndarray | None = None) -> ControlInputs:
    est, readings = synthetic_estimate(model, mean_k=150.0, std_k=0.5, seed=3)
    if ref is None:
        ref = fine[CORNER_SUBSTEPS::CORNER_SUBSTEPS] if fine is not None else np.full(horizon, 185.0)
    return ControlInputs(estimate=est, readings_c=readings, valid=np.ones(model.n_outputs, bool),
                         reference_c=ref, u_prev=np.full(model.n_inputs, 0.6), umax=np.ones(model.n_inputs),
                         intersample_reference_c=fine)


@pytest.mark.parametrize("variant", ["standard", "symmetric"])
def test_the_qp_objective_is_the_controllers_cost_with_the_corners(model, variant: str) -> None:
    assert ControllerSettings().corner_weight == 1.0   # on by default, at the paper's Q
    ctl = build_controller(variant, reference_mold(), model, ControllerSettings(corner_weight=2.0))
    assert isinstance(ctl, MPCController)
    prob = ctl.formulate(_inputs(model, _fine(8400.0, 8550.0, 6, r0_c=180.0 - RATE_C_PER_S * 8400.0)))
    assert len(prob.corners) == 3
    z = np.random.default_rng(1).uniform(0, 1, ctl.P.shape[0])
    plan = z.reshape(ctl.nc, ctl.n_v)
    _, j1 = ctl.predict(prob, plan)
    _, j0 = ctl.predict(prob, np.zeros_like(plan))
    # J = 2 (z'Pz/2 + q'z) + c: the QP's objective difference is the cost difference, corners included
    assert j1 - j0 == pytest.approx(float(z @ ctl.P @ z + 2 * prob.q @ z), rel=1e-8, abs=1e-6)
    # the same plan without the corner cost costs less by exactly the corner terms (they are >= 0)
    off = build_controller(variant, reference_mold(), model, ControllerSettings(corner_weight=0.0))
    prob_off = off.formulate(_inputs(model, _fine(8400.0, 8550.0, 6, r0_c=180.0 - RATE_C_PER_S * 8400.0)))
    assert prob_off.corners == ()
    assert ctl.predict(prob, plan)[1] > off.predict(prob_off, plan)[1]


def test_the_corner_cost_lifts_the_outputs_at_a_ramp_end_between_instants(model) -> None:
    """A ramp ending 150 s into the period: with the corner cost, the outputs interpolated at the
    ramp's end come closer to the reference there than the paper's cost puts them."""
    fine = _fine(8400.0, 8550.0, 6, r0_c=_now_c(model) - RATE_C_PER_S * 8400.0)   # the ramp passes y now

    def gap_at_the_end(weight: float) -> float:
        ctl = build_controller("standard", reference_mold(), model, ControllerSettings(corner_weight=weight))
        assert isinstance(ctl, MPCController)
        inputs = _inputs(model, fine)
        res = ctl.step(inputs)
        prob = ctl.formulate(inputs)
        y0 = ctl._Y0 @ prob.x_e + prob.ambient_c                       # the weighted outputs now, C
        y1 = res.predicted_c[0, ctl.output_indices]                     # at the next instant, C
        at_end = 0.25 * y0 + 0.75 * y1                                  # the chord at 8550 s
        return float(np.mean(fine[3] - at_end))

    assert gap_at_the_end(4.0) < gap_at_the_end(0.0) - 0.1


def test_a_bad_intersample_reference_is_refused_naming_it(model) -> None:
    ctl = build_controller("standard", reference_mold(), model, ControllerSettings(corner_weight=1.0))
    with pytest.raises(ControlInputError, match="intersample_reference_c"):
        ctl.step(_inputs(model, np.full(6 * 4, 185.0), ref=np.full(6, 185.0)))
    # without the corner cost the field is not read at all
    plain = build_controller("standard", reference_mold(), model, ControllerSettings(corner_weight=0.0))
    inputs = _inputs(model, None)
    plain.step(ControlInputs(**{**inputs.__dict__, "intersample_reference_c": np.full(3, np.nan)}))


@pytest.mark.parametrize("variant", ["standard", "symmetric"])
def test_prepare_builds_the_structure_the_step_then_uses(model, variant: str) -> None:
    """Controller.prepare: the QP structure of a new corner is built ahead, once; the step that
    follows builds nothing and gives the duties of a controller that built it in the step."""
    inputs = _inputs(model, _fine(8400.0, 8550.0, 6, r0_c=180.0 - RATE_C_PER_S * 8400.0))
    ahead = build_controller(variant, reference_mold(), model, ControllerSettings())
    lazy = build_controller(variant, reference_mold(), model, ControllerSettings())
    assert isinstance(ahead, MPCController) and isinstance(lazy, MPCController)
    n0 = len(ahead._structures)
    assert ahead.prepare(inputs) is True and len(ahead._structures) == n0 + 1
    assert ahead.prepare(inputs) is False              # built once
    builds: list[object] = []
    build = ahead._build_structure
    ahead._build_structure = lambda *a: builds.append(a) or build(*a)  # type: ignore[method-assign]
    got = ahead.step(inputs)
    assert builds == []
    np.testing.assert_array_equal(got.duties, lazy.step(inputs).duties)
    # the inputs a step would refuse, prepare refuses alike, naming the field
    with pytest.raises(ControlInputError, match="intersample_reference_c"):
        ahead.prepare(_inputs(model, np.full(6 * 4, 185.0), ref=np.full(6, 185.0)))
    with pytest.raises(ControlInputError, match="estimate"):
        ahead.prepare(ControlInputs(**{**inputs.__dict__, "estimate": None}))


def test_the_structure_cache_keeps_the_most_recent_and_rebuilds_an_evicted_one(model) -> None:
    """Every corner position of a ramp's end is its own QP structure: the controller keeps the most
    recent STRUCTURE_CACHE_SIZE, so many ramp ends do not grow its memory; one evicted and needed
    again is rebuilt, and the step's duties are those of a controller that never evicted it."""
    from rtmd.control.mpc import STRUCTURE_CACHE_SIZE

    ctl = build_controller("symmetric", reference_mold(), model, ControllerSettings())
    fresh = build_controller("symmetric", reference_mold(), model, ControllerSettings())
    assert isinstance(ctl, MPCController) and isinstance(fresh, MPCController)
    r0 = 180.0
    # a ramp starting mid-period i and ending mid-period j: its two corners key the structure
    spans = [(8500.0 + 200.0 * i, 8500.0 + 200.0 * j) for i in range(6) for j in range(i + 1, 6)]   # 15
    first = _inputs(model, _fine(8400.0, spans[0][1], 6, r0_c=r0, t_ramp_s=spans[0][0]))
    for start, end in spans:
        ctl.prepare(_inputs(model, _fine(8400.0, end, 6, r0_c=r0, t_ramp_s=start)))
        assert len(ctl._structures) <= STRUCTURE_CACHE_SIZE
    assert len({ctl._structure_of(_inputs(model, _fine(8400.0, e, 6, r0_c=r0, t_ramp_s=b)),
                                  np.zeros(6), np.ones(model.n_inputs), 0.0)[2] for b, e in spans}) == len(spans)
    assert len(spans) > STRUCTURE_CACHE_SIZE         # the first one's structure was evicted ...
    assert ctl.prepare(first) is True                 # ... and is built again when asked for
    np.testing.assert_array_equal(ctl.step(first).duties, fresh.step(first).duties)
