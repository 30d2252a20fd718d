"""The step-matrix factorizations: CHOLMOD agrees with SuperLU, and bad matrices are refused."""
from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from rtmd.plant.factorization import StepMatrixNotPositiveDefinite, factorize_spd
from rtmd.plant.thermal import PlantSettings, ThermalPlant


def _laplacian_1d(n: int, shift: float) -> sp.csc_matrix:
    main = np.full(n, 2.0 + shift)
    return sp.diags([main, -np.ones(n - 1), -np.ones(n - 1)], [0, -1, 1], format="csc")


def test_cholmod_solves_a_known_system() -> None:
    n = 200
    M = _laplacian_1d(n, 0.01)
    x_true = np.sin(np.linspace(0.0, 3.0, n))
    x = factorize_spd(M, "cholmod")(M @ x_true)
    np.testing.assert_allclose(x, x_true, rtol=0, atol=1e-10)


def test_cholmod_and_superlu_agree_on_the_plant_step_matrix() -> None:
    plant = ThermalPlant(settings=PlantSettings(resolution="coarse"))
    M = sp.diags(plant.capacity_j_k / 20.0 + plant._u0_cells) + plant._laplacian
    rhs = np.random.default_rng(0).uniform(0.0, 1e3, M.shape[0])
    a = factorize_spd(M, "cholmod")(rhs)
    b = factorize_spd(M, "superlu")(rhs)
    assert np.max(np.abs(a - b)) <= 1e-9 * np.max(np.abs(b))
    assert np.linalg.norm(M @ a - rhs) <= 1e-10 * np.linalg.norm(rhs)


def test_plant_runs_agree_across_solvers() -> None:
    """The same S1-like heat-up with either backend: sensor temperatures equal to round-off."""
    temps = []
    for solver in ("cholmod", "superlu"):
        plant = ThermalPlant(settings=PlantSettings(resolution="coarse", linear_solver=solver))
        for k in range(10):
            plant.step(np.full(20, 0.2 + 0.05 * (k % 3)), 200.0)
        temps.append(plant.true_sensor_temperatures())
    np.testing.assert_allclose(temps[0], temps[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("solver", ["cholmod", "superlu"])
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
