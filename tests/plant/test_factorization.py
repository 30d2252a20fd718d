"""The step-matrix factorizations: CHOLMOD agrees with SuperLU, the mirror decomposition with both, bad matrices
are refused."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from rtmd.plant import factorization, thermal
from rtmd.plant.factorization import (
    GridMirror,
    StepMatrixNotPositiveDefinite,
    cholmod_available,
    factorize_spd,
    mirror_axes_of,
)
from rtmd.plant.thermal import MIRROR_AXES, TR_BDF2_D, PlantSettings, ThermalPlant

#: CHOLMOD comes with cvxopt, the optional ``rtmd[sim]`` extra: its comparisons skip without it.
needs_cholmod = pytest.mark.skipif(not cholmod_available(), reason="cvxopt (pip install 'rtmd[sim]') is not installed")
#: Both backends where CHOLMOD is installed, else SuperLU alone (the fallback is tested separately).
SOLVERS = [pytest.param("cholmod", marks=needs_cholmod), "superlu"]


def _laplacian_1d(n: int, shift: float) -> sp.csc_matrix:
    main = np.full(n, 2.0 + shift)
    return sp.diags([main, -np.ones(n - 1), -np.ones(n - 1)], [0, -1, 1], format="csc")


@needs_cholmod
def test_cholmod_solves_a_known_system() -> None:
    n = 200
    M = _laplacian_1d(n, 0.01)
    x_true = np.sin(np.linspace(0.0, 3.0, n))
    x = factorize_spd(M, "cholmod")(M @ x_true)
    np.testing.assert_allclose(x, x_true, rtol=0, atol=1e-10)


@needs_cholmod
def test_cholmod_and_superlu_agree_on_the_plant_step_matrix() -> None:
    plant = ThermalPlant(settings=PlantSettings(resolution="coarse"))
    M = sp.diags(plant.capacity_j_k / 20.0 + plant._u0_cells) + plant._laplacian
    rhs = np.random.default_rng(0).uniform(0.0, 1e3, M.shape[0])
    a = factorize_spd(M, "cholmod")(rhs)
    b = factorize_spd(M, "superlu")(rhs)
    assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b))
    assert np.linalg.norm(M @ a - rhs) <= 1e-10 * np.linalg.norm(rhs)


@needs_cholmod
def test_plant_runs_agree_across_solvers() -> None:
    """The same S1-like heat-up with either backend: sensor temperatures equal to round-off."""
    temps = []
    for solver in ("cholmod", "superlu"):
        plant = ThermalPlant(settings=PlantSettings(resolution="coarse", linear_solver=solver))
        for k in range(10):
            plant.step(np.full(20, 0.2 + 0.05 * (k % 3)), 200.0)
        temps.append(plant.true_sensor_temperatures())
    np.testing.assert_allclose(temps[0], temps[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("solver", SOLVERS)
def test_indefinite_matrix_is_refused(solver: str) -> None:
    M = _laplacian_1d(10, 0.0) - sp.identity(10) * 5.0
    with pytest.raises(StepMatrixNotPositiveDefinite, match="not positive definite"):
        factorize_spd(M, solver)(np.ones(10))


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="unknown 'lapack'"):
        factorize_spd(_laplacian_1d(4, 0.1), "lapack")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="square"):
        factorize_spd(sp.csc_matrix(np.ones((2, 3))))
    bad = _laplacian_1d(4, 0.1).tolil()
    bad[0, 0] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        factorize_spd(bad)
    with pytest.raises(ValueError, match="PlantSettings.linear_solver"):
        ThermalPlant(settings=PlantSettings(resolution="coarse", linear_solver="mumps"))  # type: ignore[arg-type]


# ------------------------------------------------------------------ mirror decomposition
def _step_matrix(plant: ThermalPlant, dt: float = TR_BDF2_D * 100.0) -> sp.csc_matrix:
    """The plant's TR-BDF2 step matrix C/(d h) + U0 + K at h = 100 s, W/K."""
    return sp.csc_matrix(sp.diags(plant.capacity_j_k / dt + plant._u0_cells) + plant._laplacian)


def _relative_gap(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(a - b)) / np.max(np.abs(b)))


@pytest.fixture(scope="module")
def test_plant() -> ThermalPlant:
    return ThermalPlant(settings=PlantSettings(resolution="test"))


@pytest.mark.parametrize("solver", SOLVERS)
def test_mirror_solve_equals_the_full_solves_on_the_plant_step_matrix(test_plant: ThermalPlant, solver: str) -> None:
    M = _step_matrix(test_plant)
    mirror = GridMirror(test_plant.grid.shape)
    assert test_plant.grid.shape[0] % 2 == 0 and test_plant.grid.shape[1] % 2 == 0
    assert mirror_axes_of(M, mirror) == (0, 1)  # the decomposition is really used
    rhs = np.random.default_rng(5).uniform(-1e3, 1e3, (3, M.shape[0]))  # no symmetry at all
    solve = factorize_spd(M, solver, mirror=mirror)
    # the full factor of each backend installed (CHOLMOD needs the rtmd[sim] extra)
    fulls = [factorize_spd(M, s) for s in ("cholmod", "superlu") if s == "superlu" or cholmod_available()]
    for b in rhs:
        x = solve(b)
        for full in fulls:
            assert _relative_gap(x, full(b)) <= 1e-10
        assert np.linalg.norm(M @ x - b) <= 1e-12 * np.linalg.norm(b)


def test_asymmetric_matrix_falls_back_to_the_full_factor_and_stays_exact(test_plant: ThermalPlant) -> None:
    capacity = test_plant.capacity_j_k.copy()
    cell = test_plant._cav_cells[7]
    capacity[cell] *= 1.5  # one cavity cell: breaks both mirror planes
    M = sp.csc_matrix(sp.diags(capacity / 20.0 + test_plant._u0_cells) + test_plant._laplacian)
    mirror = GridMirror(test_plant.grid.shape)
    assert mirror_axes_of(M, mirror) == ()
    b = np.random.default_rng(6).uniform(-1e3, 1e3, M.shape[0])
    assert _relative_gap(factorize_spd(M, mirror=mirror)(b), factorize_spd(M, "superlu")(b)) <= 1e-10


def test_resin_front_mid_fill_keeps_only_the_y_mirror() -> None:
    plant = ThermalPlant(settings=PlantSettings(resolution="test", cavity="dry_preform"))
    plant.schedule_injection(0.0, fill_time_s=1000.0)
    plant.step(np.full(20, 0.3), 400.0)  # the front is 40 % along x
    assert 0.0 < plant.cavity_fill_fraction() < 1.0
    M = _step_matrix(plant)
    mirror = GridMirror(plant.grid.shape)
    assert mirror_axes_of(M, mirror) == (1,)
    b = np.random.default_rng(7).uniform(-1e3, 1e3, M.shape[0])
    assert _relative_gap(factorize_spd(M, mirror=mirror)(b), factorize_spd(M, "superlu")(b)) <= 1e-10


def test_odd_axis_is_not_split() -> None:
    """On a 5 x 4 x 3 grid with mirror-symmetric coefficients only y (4 cells) can be split."""
    shape = (5, 4, 3)
    lap = [sp.diags([np.full(n - 1, -1.0), np.full(n, 2.0), np.full(n - 1, -1.0)], [-1, 0, 1]) for n in shape]
    K = sp.kronsum(sp.kronsum(lap[2], lap[1]), lap[0])  # C order: x slowest, z fastest
    cells = np.arange(60).reshape(shape)
    shift = 1.0 + np.abs(np.arange(4) - 1.5)[None, :, None] + np.arange(3)[None, None, :] + 0 * cells
    M = sp.csc_matrix(K + sp.diags(shift.ravel().astype(float)))
    mirror = GridMirror(shape, (0, 1, 2))
    assert mirror_axes_of(M, mirror) == (1,)
    b = np.random.default_rng(8).normal(size=60)
    np.testing.assert_allclose(factorize_spd(M, mirror=mirror)(b), np.linalg.solve(M.toarray(), b), rtol=1e-12)


def test_symmetric_rhs_gives_an_exactly_mirrored_solution(test_plant: ThermalPlant) -> None:
    """A mirror-symmetric right-hand side: the odd classes are skipped, the result is still the full solve."""
    M = _step_matrix(test_plant)
    nx, ny, nz = test_plant.grid.shape
    b = np.random.default_rng(9).uniform(0.0, 1e3, (nx, ny, nz))
    b = b + b[::-1] + b[:, ::-1] + b[::-1, ::-1]
    x = factorize_spd(M, mirror=GridMirror(test_plant.grid.shape))(b.ravel()).reshape(nx, ny, nz)
    assert _relative_gap(x.ravel(), factorize_spd(M, "superlu")(b.ravel())) <= 1e-10
    assert np.array_equal(x, x[::-1]) and np.array_equal(x, x[:, ::-1])


@pytest.mark.parametrize("solver", SOLVERS)
def test_indefinite_matrix_is_refused_with_the_mirror(solver: str) -> None:
    shape = (4, 2, 1)
    M = sp.csc_matrix(sp.kronsum(_laplacian_1d(2, 0.0), _laplacian_1d(4, 0.0)) - 3.5 * sp.identity(8))
    assert mirror_axes_of(M, GridMirror(shape)) == (0, 1)
    with pytest.raises(StepMatrixNotPositiveDefinite, match="not positive definite|singular"):
        factorize_spd(M, solver, mirror=GridMirror(shape))


def test_bad_mirror_is_refused() -> None:
    with pytest.raises(ValueError, match="GridMirror.axes"):
        GridMirror((4, 4), (0, 2))
    with pytest.raises(ValueError, match="GridMirror.shape"):
        GridMirror((4, 0))
    with pytest.raises(ValueError, match="does not match the mirror grid"):
        factorize_spd(_laplacian_1d(6, 0.1), mirror=GridMirror((4,), (0,)))


def test_plant_run_with_and_without_the_mirror_agree(monkeypatch: pytest.MonkeyPatch) -> None:
    """Asymmetric duties and an injection (the fallback mid-fill): same temperatures and ledger either way."""
    runs = []
    for axes in (MIRROR_AXES, ()):
        monkeypatch.setattr(thermal, "MIRROR_AXES", axes)
        plant = ThermalPlant(settings=PlantSettings(resolution="coarse", cavity="dry_preform",
                                                    initial_temperature_c=120.0))
        plant.schedule_injection(400.0, fill_time_s=600.0)
        rng = np.random.default_rng(10)
        for _ in range(8):
            plant.step(rng.uniform(0.2, 1.0, 20), 200.0)
        runs.append((plant.T.copy(), plant.ledger.lost_j))
    np.testing.assert_allclose(runs[0][0], runs[1][0], rtol=0, atol=1e-9)
    assert runs[0][1] == pytest.approx(runs[1][1], rel=1e-12)


def test_without_cvxopt_cholmod_falls_back_to_superlu_and_says_so_once(monkeypatch: pytest.MonkeyPatch) -> None:
    """The daemon's own install has no cvxopt (GPL-3): the simulator still runs, on SuperLU."""
    import sys

    from structlog.testing import capture_logs

    monkeypatch.setitem(sys.modules, "cvxopt", None)  # import cvxopt raises ImportError
    monkeypatch.setattr(factorization, "_fallback_logged", False)
    assert not cholmod_available()
    M = _laplacian_1d(50, 0.05)
    x_true = np.cos(np.linspace(0.0, 2.0, 50))
    with capture_logs() as logs:
        x = factorize_spd(M, "cholmod")(M @ x_true)
        factorize_spd(M, "cholmod")
    np.testing.assert_allclose(x, x_true, rtol=0, atol=1e-10)
    fallback = [e for e in logs if e["event"] == "cholmod_unavailable"]
    assert len(fallback) == 1 and fallback[0]["log_level"] == "warning" and fallback[0]["using"] == "superlu"
    assert "rtmd[sim]" in fallback[0]["hint"]
    # an indefinite matrix is still refused on the fallback
    with pytest.raises(StepMatrixNotPositiveDefinite):
        factorize_spd(_laplacian_1d(10, 0.0) - sp.identity(10) * 5.0, "cholmod")
