"""Physics of the high-fidelity plant: energy, symmetry, steady state, heating rate, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import brentq

from rtmd.core.convection import convection_h
from rtmd.plant.thermal import PlantSettings, ThermalPlant


def _plant(**kw) -> ThermalPlant:
    kw.setdefault("resolution", "coarse")
    return ThermalPlant(settings=PlantSettings(**kw))


@pytest.mark.parametrize("integrator", ["tr-bdf2", "backward-euler"])
@pytest.mark.parametrize("convection", ["variable", "nominal", "linearised"])
def test_energy_balance_over_a_heat_up(convection, integrator):
    p = _plant(convection=convection, resolution="test", integrator=integrator)
    e0 = p.stored_energy_j()
    rng = np.random.default_rng(3)
    for _ in range(30):  # 30 cycles of 200 s with changing duties
        p.step(rng.uniform(0.3, 1.0, 20), 200.0)
    L = p.ledger
    stored = p.stored_energy_j() - e0
    assert L.electrical_j > 0 and L.lost_j > 0
    assert abs(L.electrical_j - stored - L.lost_j) <= 0.005 * L.electrical_j
    # the ledger is consistent to round-off, far inside the 0.5 % of the issue
    assert abs(L.electrical_j - stored - L.lost_j) <= 1e-9 * L.electrical_j


@pytest.mark.parametrize("integrator", ["tr-bdf2", "backward-euler"])
def test_energy_balance_with_injection_and_exotherm(integrator):
    p = _plant(cavity="dry_preform", initial_temperature_c=170.0, resolution="coarse", integrator=integrator)
    p.schedule_injection(100.0)
    e0 = p.stored_energy_j()
    for _ in range(20):
        p.step(np.full(20, 0.5), 200.0)
    L = p.ledger
    assert p.cavity_fill_fraction() == 1.0
    assert L.exotherm_j > 0 and L.injected_j > 0
    inflow = L.electrical_j + L.exotherm_j + L.injected_j
    assert abs(inflow - (p.stored_energy_j() - e0) - L.lost_j) <= 1e-9 * inflow
    # exotherm is the heat of reaction of the cured fraction: 575 kg/m3 x 450 kJ/kg x alpha x panel volume
    panel_volume = 0.4 * 0.3 * 0.003
    assert L.exotherm_j == pytest.approx(1150 * 0.5 * 450e3 * panel_volume * p.degree_of_cure(), rel=1e-6)


def _run_random_duties(integrator: str, substep_s: float, periods: int = 12) -> np.ndarray:
    p = _plant(convection="nominal", integrator=integrator, max_substep_s=substep_s)
    rng = np.random.default_rng(11)
    out = []
    for _ in range(periods):
        p.step(rng.uniform(0.2, 1.0, 20), 200.0)
        out.append(p.true_sensor_temperatures())
    return np.array(out)


@pytest.mark.parametrize(("integrator", "order"), [("tr-bdf2", 2.0), ("backward-euler", 1.0)])
def test_time_stepping_converges_at_its_order(integrator, order):
    """Halving the step divides the error by 2**order (error against a much finer step of the same
    scheme, on the linear nominal plant where the order is not blurred by the lagged convection)."""
    fine = _run_random_duties(integrator, 200.0 / 64)
    e_h = np.max(np.abs(_run_random_duties(integrator, 200.0 / 4) - fine))
    e_h2 = np.max(np.abs(_run_random_duties(integrator, 200.0 / 8) - fine))
    assert e_h > 1e-6
    assert 2.0 ** (order - 0.4) <= e_h / e_h2 <= 2.0 ** (order + 0.4)


def test_tr_bdf2_is_more_accurate_than_backward_euler_at_the_same_step():
    fine = _run_random_duties("tr-bdf2", 200.0 / 64)
    e_tr = np.max(np.abs(_run_random_duties("tr-bdf2", 50.0) - fine))
    e_be = np.max(np.abs(_run_random_duties("backward-euler", 50.0) - fine))
    assert e_tr < 0.5 * e_be


def _mirror_points(points, axis):
    q = np.array(points, dtype=float)
    q[:, axis] = -q[:, axis]
    return q


@pytest.mark.parametrize("axis", [0, 1])
def test_mirror_symmetric_duties_give_mirror_symmetric_temperatures(mold, axis):
    p = _plant(resolution="test", seed=1)
    rng = np.random.default_rng(7)
    pts = np.array([[-170.0, -120.0, 2.5], [35.0, 80.0, -2.5], [-250.0, 200.0, 60.0], [120.0, -30.0, -80.0]])
    for _ in range(10):
        u = rng.uniform(0, 1, 20)
        # the mirror of a heater through this axis: pairs of the mold mirrored through that plane
        for i, j in mold.mirror_pairs:
            hi = mold.heaters[i]
            through_x = hi.kind == "cartridge" or hi.face in ("x-", "x+")
            if (axis == 0) == through_x:
                u[j] = u[i]
        if axis == 1:  # cartridges run along y and are their own mirror through y=0
            pass
        p.step(u, 200.0)
    a = p.temperature_at(pts)
    b = p.temperature_at(_mirror_points(pts, axis))
    np.testing.assert_allclose(a, b, atol=1e-8)
    assert np.ptp(a) > 1.0  # the points really differ in temperature: the test is not vacuous


def _steady_1d_estimate(mold, power_w: float, ambient_c: float) -> float:
    """Isothermal-block steady state: P = sum_f A_f (T - Ta) / (t/k + 1/h_f(T - Ta)); solve for T."""
    st = mold.steel
    lx = (st.x_mm[1] - st.x_mm[0]) * 1e-3
    ly = (st.y_mm[1] - st.y_mm[0]) * 1e-3
    lz = (st.z_mm[1] - st.z_mm[0]) * 1e-3
    conv = mold.convection
    r_tb = mold.insulation["top_bottom"].resistance_m2k_w
    r_lat = mold.insulation["lateral"].resistance_m2k_w
    faces = [(lx * ly, r_tb, conv.upper), (lx * ly, r_tb, conv.lower), (2 * (lx + ly) * lz, r_lat, conv.lateral)]

    def residual(dT: float) -> float:
        loss = 0.0
        for area, r, law in faces:
            h = float(convection_h(law, dT, conv.dT_range_k))  # steel surface ~ block temperature
            loss += area * dT / (r + 1.0 / h)
        return loss - power_w

    return ambient_c + brentq(residual, 1e-3, 1000.0)


@pytest.mark.parametrize("duty", [0.06, 0.15])
def test_steady_state_agrees_with_1d_loss_path(mold, duty):
    p = _plant(resolution="test", max_substep_s=1.0e6)
    u = np.full(20, duty)
    for _ in range(60):  # an L-stable scheme with huge steps converges to the steady state
        p.step(u, 1.0e6)
    est = _steady_1d_estimate(mold, duty * 10600.0, mold.ambient_c)
    rise_model = p.mean_steel_temperature_c() - mold.ambient_c
    rise_est = est - mold.ambient_c
    assert abs(rise_model - rise_est) <= 0.10 * rise_est
    # and at steady state, power in equals the loss
    assert p.heat_loss_w() == pytest.approx(duty * 10600.0, rel=1e-3)


def test_full_power_heats_at_least_2c_per_min_around_100c():
    p = _plant(resolution="test")
    full = np.ones(20)
    while p.mean_steel_temperature_c() < 95.0:
        p.step(full, 200.0)
    t0, T0 = p.time_s, p.mean_steel_temperature_c()
    p.step(full, 600.0)
    rate = (p.mean_steel_temperature_c() - T0) / (p.time_s - t0) * 60.0
    assert rate >= 2.0
    # the energy argument: (P - loss) / C
    assert rate == pytest.approx((10600.0 - p.heat_loss_w()) / p.total_capacity_j_k * 60.0, rel=0.05)


def test_nominal_mode_is_linear_in_the_rise():
    a, b = _plant(convection="nominal"), _plant(convection="nominal")
    ua = np.linspace(0.1, 0.9, 20)
    for _ in range(10):
        a.step(ua, 200.0)
        b.step(2 * ua / 2.0 * 0.5, 200.0)  # half the power
    rise_a = a.true_sensor_temperatures() - a.ambient_c
    rise_b = b.true_sensor_temperatures() - b.ambient_c
    np.testing.assert_allclose(rise_b, 0.5 * rise_a, rtol=1e-9)


def test_failed_heater_and_power_scale():
    p = _plant(failed_heaters=("U4",), heater_power_scale=0.9)
    pw = p.heater_power_w(np.ones(20))
    assert pw[3] == 0.0
    assert pw[0] == pytest.approx(450.0)
    p.set_heater_fault("U4", "stuck_on")
    assert p.heater_power_w(np.zeros(20))[3] == pytest.approx(450.0)


@pytest.mark.parametrize(
    ("duties", "dt", "match"),
    [
        (np.full(20, np.nan), 200.0, "not finite"),
        (np.full(20, -0.1), 200.0, "outside 0..1"),
        (np.full(20, 1.5), 200.0, "outside 0..1"),
        (np.ones(19), 200.0, "length 20"),
        (np.ones(20), 0.0, "positive"),
        (np.ones(20), -5.0, "positive"),
        (np.ones(20), float("nan"), "positive"),
    ],
)
def test_bad_input_raises_and_leaves_state_unchanged(duties, dt, match):
    p = _plant()
    p.step(np.full(20, 0.5), 200.0)
    before = p.get_state()
    with pytest.raises(ValueError, match=match):
        p.step(duties, dt)
    after = p.get_state()
    np.testing.assert_array_equal(before["T"], after["T"])
    assert before["time_s"] == after["time_s"]
    assert before["ledger"] == after["ledger"]


def test_readings_are_lagged_noisy_and_quantised():
    p = _plant(seed=5)
    p.step(np.ones(20), 400.0)
    r = np.array([p.readings() for _ in range(200)])
    true = p.true_sensor_temperatures()
    np.testing.assert_allclose(np.round(r * 10), r * 10, atol=1e-9)  # 0.1 C steps
    assert np.std(r[:, 0]) == pytest.approx(0.1, rel=0.3)
    assert np.all(np.abs(r.mean(axis=0) - true) < 0.3)  # lag of 5 s on a ~2.4 C/min rise ~ 0.2 C


def test_state_round_trip_reproduces_the_run():
    a = _plant(seed=2)
    a.step(np.full(20, 0.7), 400.0)
    s = a.get_state()
    a.step(np.full(20, 0.3), 400.0)
    b = _plant(seed=9)
    b.set_state(s)
    b.step(np.full(20, 0.3), 400.0)
    np.testing.assert_allclose(a.T, b.T, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(a.readings(), b.readings())


@pytest.mark.slow
def test_grid_convergence_test_vs_paper_resolution():
    """Over a one-hour heat-up with changing duties, the test grid's sensor temperatures stay
    within 1 C of the paper-scale grid (>= 50,000 cells)."""
    rng = np.random.default_rng(0)
    duties = [rng.uniform(0.5, 1.0, 20) for _ in range(18)]
    traces = {}
    for res in ("test", "paper"):
        p = _plant(resolution=res)
        out = []
        for u in duties:
            p.step(u, 200.0)
            out.append(p.true_sensor_temperatures())
        traces[res] = np.asarray(out)
        if res == "paper":
            assert p.grid.n_cells >= 50_000
    rise = traces["paper"][-1] - 23.0
    assert rise.min() > 80.0  # a real heat-up, not a trivial one
    assert np.abs(traces["test"] - traces["paper"]).max() < 1.0


@pytest.mark.parametrize("convection", ["variable", "nominal"])
def test_convection_scale_multiplies_h_and_the_insulation_keeps_the_loss_below_it(convection):
    """h x 1.2 on every face (the variable laws at the surface temperature they then see); the loss through
    insulation in series, A dT / (R + 1/h), rises by less than 20 %."""
    base, more = _plant(convection=convection), _plant(convection=convection, convection_scale=1.2)
    for p in (base, more):
        p.T[:] = p.ambient_c + 100.0
    if convection == "nominal":
        np.testing.assert_allclose(more.boundary_h(), 1.2 * base.boundary_h(), rtol=1e-12)
    else:  # a higher h cools the surface a little: the law is read at a lower dT
        assert np.all(more.boundary_h() > base.boundary_h()) and np.all(more.boundary_h() <= 1.2 * base.boundary_h())
    ratio = more.heat_loss_w() / base.heat_loss_w()
    assert 1.0 < ratio < 1.2
    with pytest.raises(ValueError, match="convection_scale must be > 0"):
        _plant(convection_scale=0.0)


def test_linearised_convection_is_linear_and_loses_heat_as_the_mold_does_near_its_operating_range():
    """The plant of the linearised identification: superposition holds exactly (rises above ambient
    add), which the variable convection breaks; and its steady state near 150 C is far closer to
    the variable plant's than the paper's constant h = 15 W/(m2 K) is."""
    rng = np.random.default_rng(5)
    u1, u2 = rng.uniform(0.0, 0.4, 20), rng.uniform(0.0, 0.4, 20)

    def rise(conv: str, u: np.ndarray) -> np.ndarray:
        p = _plant(convection=conv)
        for _ in range(5):
            p.step(u, 200.0)
        return p.T - p.ambient_c

    for conv, linear in (("linearised", True), ("variable", False)):
        gap = np.max(np.abs(rise(conv, u1 + u2) - rise(conv, u1) - rise(conv, u2)))
        assert (gap < 1e-8) if linear else (gap > 1e-4), (conv, gap)
    u = np.full(20, 0.13)
    var, lin, nom = (float(np.mean(_plant(convection=c).steady_state(u)))
                     for c in ("variable", "linearised", "nominal"))
    assert 120.0 < var < 200.0
    assert abs(lin - var) < 0.25 * abs(nom - var)
    with pytest.raises(ValueError, match="linearised"):
        _plant(convection="laminar")
