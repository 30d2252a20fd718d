"""What the observer hands to the controllers each cycle."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

__all__ = ["ObserverEstimate"]


@dataclass(frozen=True)
class ObserverEstimate:
    """The observer's posterior at one control cycle.

    Attributes
    ----------
    x_m : augmented state X_m (Eq. ROM_ss_eq_ext) after the update, rises in K.
    dx_m : X_m(t) - X_m(t-1), the increment the controller's extended state uses (Eq. MPC_sv_ext).
    y_rise_k : (n_outputs,) estimated rises above ``ambient_c`` at all outputs (T1..T14), K.
    ambient_c : ambient reference the rises are relative to, C.
    perturbation : the estimated perturbation states P.
    innovation_c : (n_measured,) measurement minus prediction, C (NaN where masked).
    valid : (n_measured,) which measurements were used.
    bias_c : (n_measured,) estimated calibration offsets of the measured channels, C (zeros when the
        observer has no offset states).
    measured : output indices of the measured channels, in the order of ``innovation_c``.
    nis : normalized innovation squared nu^T S^-1 nu of this update (NaN: no update with readings).
    nis_dof : number of readings in ``nis`` (its chi-square degrees of freedom).
    standardized_innovation : (n_measured,) nu_i / sqrt(S_ii) (NaN where masked).
    """

    x_m: NDArray[np.float64]
    dx_m: NDArray[np.float64]
    y_rise_k: NDArray[np.float64]
    ambient_c: float
    perturbation: NDArray[np.float64]
    innovation_c: NDArray[np.float64]
    valid: NDArray[np.bool_]
    bias_c: NDArray[np.float64] | None = None
    measured: tuple[int, ...] | None = None
    nis: float = float("nan")
    nis_dof: int = 0
    standardized_innovation: NDArray[np.float64] | None = field(default=None)

    @property
    def temperatures_c(self) -> NDArray[np.float64]:
        """Estimated temperatures at all outputs, C."""
        return self.y_rise_k + self.ambient_c
