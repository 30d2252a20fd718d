"""State-space forms of the reduced-order model (paper Eqs. ROM_ss_eq, ROM_ss_eq_pert, ROM_ss_eq_ext).

Conventions shared by the model, the observer and the controllers:

- outputs Y are temperature rises above the ROM's ambient reference, K, in the
  order of the mold's thermocouple channels (T1..T14: 6 control sensors then
  the 8 virtual-node positions);
- inputs U are heater duties 0..1 in actuator order (U1..U20);
- one step is Ts seconds (200 s for the reference mold).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

__all__ = ["StateSpace", "AugmentedModel"]


@dataclass(frozen=True)
class StateSpace:
    """X(t+1) = A X(t) + B U(t) + Bp P(t); Y(t) = C X(t) (Eqs. ROM_ss_eq, ROM_ss_eq_pert).

    Attributes
    ----------
    A, B, C : ARX model in state-space form, X = [Y_t; ...; Y_{t-r+1}; U_{t-1}; ...; U_{t-s}].
    Bp : how the perturbation states P enter the state update (n_x x n_p).
    Ts_s : sample time, s.
    output_ids, input_ids : channel and heater ids, in order.
    """

    A: NDArray[np.float64]
    B: NDArray[np.float64]
    C: NDArray[np.float64]
    Bp: NDArray[np.float64]
    Ts_s: float
    output_ids: tuple[str, ...]
    input_ids: tuple[str, ...]

    def __post_init__(self) -> None:
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ValueError(f"A must be square, got {self.A.shape}")
        if self.B.shape != (n, len(self.input_ids)):
            raise ValueError(f"B must be {n} x {len(self.input_ids)}, got {self.B.shape}")
        if self.C.shape != (len(self.output_ids), n):
            raise ValueError(f"C must be {len(self.output_ids)} x {n}, got {self.C.shape}")
        if self.Bp.ndim != 2 or self.Bp.shape[0] != n:
            raise ValueError(f"Bp must have {n} rows, got {self.Bp.shape}")
        for name in ("A", "B", "C", "Bp"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"state-space matrix {name} contains non-finite values")

    @property
    def n_states(self) -> int:
        """Number of ARX states n_x."""
        return int(self.A.shape[0])

    @property
    def n_perturbations(self) -> int:
        """Number of perturbation states n_p."""
        return int(self.Bp.shape[1])

    def augmented(self) -> AugmentedModel:
        """The model with the perturbations as states, Eq. ROM_ss_eq_ext.

        A_m = [[A, Bp], [0, I]], B_m = [B; 0], C_m = [C, 0].
        """
        n, p, m = self.n_states, self.n_perturbations, self.B.shape[1]
        A_m = np.block([[self.A, self.Bp], [np.zeros((p, n)), np.eye(p)]])
        B_m = np.vstack([self.B, np.zeros((p, m))])
        C_m = np.hstack([self.C, np.zeros((self.C.shape[0], p))])
        return AugmentedModel(A_m=A_m, B_m=B_m, C_m=C_m, n_perturbations=p, Ts_s=self.Ts_s,
                              output_ids=self.output_ids, input_ids=self.input_ids)


@dataclass(frozen=True)
class AugmentedModel:
    """X_m(t+1) = A_m X_m(t) + B_m U(t); Y_m(t) = C_m X_m(t) (Eq. ROM_ss_eq_ext).

    The last ``n_perturbations`` states are the perturbations P (random walk).
    Outputs: rise above ambient, K; inputs: duty 0..1; step Ts_s seconds.
    """

    A_m: NDArray[np.float64]
    B_m: NDArray[np.float64]
    C_m: NDArray[np.float64]
    n_perturbations: int
    Ts_s: float
    output_ids: tuple[str, ...]
    input_ids: tuple[str, ...]
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    @property
    def n_states(self) -> int:
        """Number of augmented states."""
        return int(self.A_m.shape[0])

    @property
    def n_outputs(self) -> int:
        """Number of outputs (14 for the reference mold)."""
        return int(self.C_m.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs (20 heaters)."""
        return int(self.B_m.shape[1])
