"""The MPC's cost at the reference's corners between two control instants (issue 16, S2's final hold).

The paper's cost (Eq. MPC_eq) weighs the predicted outputs at the control instants t + k Ts only.
A recipe's ramp that ends between two instants (S2's ramp to 185 C ends at 8550 s, 50 s before the
instant at 8600 s) is then invisible: the plan lands on the hold at the next instant, and the
temperatures rise smoothly through the corner, 1.5 to 2 C under the reference at the ramp's end
on every plant of the family (docs/commissioning.md) while within 0.2 C of it at the instants.

This module adds, for each fine instant t + (j + a) Ts (0 <= j < Np, 0 < a < 1, on a grid of
:data:`CORNER_SUBSTEPS` per period) where the reference departs from the straight line between its
values at the two instants around it by more than :data:`CORNER_TOL_C`, the term

    J_c = q_c sum_i ((1 - a) Y_{j,i} + a Y_{j+1,i} - r(t + (j + a) Ts))^2

over the weighted outputs i: the outputs interpolated linearly between the predictions at those
instants (Y_0: the outputs now, no decision in it), against the reference there. Where the
reference is straight between two instants there is no term, so ramps and holds keep the paper's
cost; only the corners' intervals get it. Linear interpolation is what the prediction can say
between instants; it is the chord of a smooth rise.

Units: temperatures as rises above ambient in K (= C differences), times in s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = ["CORNER_SUBSTEPS", "CORNER_TOL_C", "CORNER_WEIGHT", "Corner", "CornerTerms", "corner_terms",
           "corners_key", "find_corners"]

#: Fine samples per control period on which the reference's corners are looked for (Ts / 4 = 50 s
#: at Ts = 200 s: the resolution of a corner's position).
CORNER_SUBSTEPS = 4
#: Departure of the reference from the chord between two instants that makes a fine sample a
#: corner's, K (far below a 2 C/min ramp's 1.7 C per 50 s, above float noise).
CORNER_TOL_C = 0.01
#: Default q_c (``ControllerSettings.corner_weight``), per K^2 per corner sample: the paper's Q, so a
#: corner's samples weigh as the instants do. Chosen once, on S2's nominal plant (final-hold max at
#: 0 / 0.5 / 1 / 2 / 4: standard MPC 1.73 / 1.37 / 1.38 / 1.57 / 1.83 C, symmetric 2.19 / 1.81 /
#: 1.82 / 2.01 / 2.07 C), then checked on the whole family (docs/control.md, "Corners between instants").
CORNER_WEIGHT = 1.0


@dataclass(frozen=True)
class Corner:
    """A fine sample off the chord: between instants ``j`` and ``j + 1`` (0: now), at fraction ``a``
    of the period, where the reference (rise) is ``rise_k``."""

    j: int
    a: float
    rise_k: float


def find_corners(fine_rise: NDArray[np.float64], horizon: int, *, tol: float = CORNER_TOL_C) -> tuple[Corner, ...]:
    """The fine samples of the reference that leave the chord between their two instants.

    Parameters
    ----------
    fine_rise : (horizon * n + 1,) the reference (rise or C) at t + m Ts / n, m = 0 .. horizon n,
        n >= 2 the substeps per period (m = 0: now; m = k n: the instant t + k Ts).
    horizon : Np.

    Raises
    ------
    ValueError
        If the length is not horizon * n + 1 for an integer n >= 2, or a value is not finite.
    """
    r = np.asarray(fine_rise, dtype=np.float64).reshape(-1)
    n, rem = divmod(r.size - 1, horizon) if horizon >= 1 else (0, 1)
    if rem or n < 2:
        raise ValueError(f"the intersample reference needs horizon x n + 1 values (n >= 2) for horizon "
                         f"{horizon}; got {r.size}")
    if not np.all(np.isfinite(r)):
        raise ValueError(f"the intersample reference is not finite at {np.flatnonzero(~np.isfinite(r)).tolist()}")
    inst = r[::n]                                   # the instants, 0..Np
    m = np.arange(r.size)
    j, s = np.divmod(m, n)
    inner = s > 0
    a = s / n
    chord = np.where(inner, (1 - a) * inst[np.minimum(j, horizon)] + a * inst[np.minimum(j + 1, horizon)], r)
    off = inner & (np.abs(r - chord) > tol)
    return tuple(Corner(int(j[k]), float(a[k]), float(r[k])) for k in np.flatnonzero(off))


def corners_key(corners: tuple[Corner, ...]) -> tuple[tuple[int, float], ...] | None:
    """What of the corners shapes the QP's Hessian (where they are); None without corners."""
    return tuple((c.j, c.a) for c in corners) or None


@dataclass(frozen=True)
class CornerTerms:
    """The corner cost in the QP's variables z (dU = T z - E0 u_prev): J_c / 2 = z' P z / 2 + q' z + c,
    q = Kx x_e - Ku u_prev - Kr r_c (r_c: the corners' reference rises, in ``key`` order).

    Attributes
    ----------
    P : (n_z, n_z). Kx : (n_z, n_e). Ku : (n_z, m). Kr : (n_z, n_corners).
    Lf, Lg : the interpolated outputs c = Lf x_e + Lg dU, rows corner-major (n_corners n_o).
    """

    P: NDArray[np.float64]
    Kx: NDArray[np.float64]
    Ku: NDArray[np.float64]
    Kr: NDArray[np.float64]
    Lf: NDArray[np.float64]
    Lg: NDArray[np.float64]


def corner_terms(key: tuple[tuple[int, float], ...], *, F: NDArray[np.float64], G: NDArray[np.float64],
                 Y0: NDArray[np.float64], n_out: int, T: NDArray[np.float64], E0: NDArray[np.float64],
                 weight: float) -> CornerTerms:
    """The QP blocks of J_c for corners at ``key`` ((j, a) pairs).

    Parameters
    ----------
    F, G : the weighted outputs' prediction rows, step-major ((Np n_out, n_e) and (Np n_out, nc m)):
        Y_k = F_k x_e + G_k dU for k = 1..Np.
    Y0 : (n_out, n_e) the weighted outputs now from x_e (no dU in them).
    T, E0 : dU = T z - E0 u_prev. weight : q_c, per K^2 per corner sample.
    """
    n_e, n_du = F.shape[1], G.shape[1]
    Lf = np.zeros((len(key) * n_out, n_e))
    Lg = np.zeros((len(key) * n_out, n_du))
    for c, (j, a) in enumerate(key):
        rows = slice(c * n_out, (c + 1) * n_out)
        f_j = Y0 if j == 0 else F[(j - 1) * n_out: j * n_out]
        g_j = np.zeros((n_out, n_du)) if j == 0 else G[(j - 1) * n_out: j * n_out]
        Lf[rows] = (1 - a) * f_j + a * F[j * n_out: (j + 1) * n_out]
        Lg[rows] = (1 - a) * g_j + a * G[j * n_out: (j + 1) * n_out]
    N = Lg @ T
    Nq = N.T * weight
    P = Nq @ N
    sel = np.kron(np.eye(len(key)), np.ones((n_out, 1)))     # a corner's reference, once per output
    return CornerTerms(P=0.5 * (P + P.T), Kx=Nq @ Lf, Ku=Nq @ Lg @ E0, Kr=Nq @ sel, Lf=Lf, Lg=Lg)
