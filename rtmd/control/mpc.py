"""The paper's three MPC controllers: standard, extended domain, symmetric actuation.

All three minimise, over the duties of the next Nc steps (held after Nc),

    J = (Ref - Y)' Q (Ref - Y) + dU' R dU  [+ split_weight sum_k ||U_k - mean(U_k)||^2]

with Y = F X_e + G dU (Eq. MPC_eq), subject on the whole horizon to
0 <= U_k <= Umax, |dU_k| <= rate limit (optional) and sum_i rated_i U_k,i <= power limit.

- ``standard`` (Eq. MPC_optim): Q on the control sensors only (T1..T6);
- ``extended`` (Eq. MPC_ext_optim): Q also on the 8 virtual nodes (T7..T14);
- ``symmetric``: extended + the mirror-pair equalities of Eq. Sym_numeration,
  implemented by the parametrisation U = S v (one column of S per mirror pair),
  so that paired duties are the same float, not equal to a tolerance.

Decision variables are the absolute duties z_k = v_k (k = 0..Nc-1), so the box
constraints are plain bounds; dU = T z - E0 u_prev with T = D kron S, D the
first-difference matrix. The QP's Hessian and constraint matrix are constant:
the solver is set up once per model and variant and each cycle only changes
q, l, u. A solve that does not report "solved" is never applied as is: the
previous plan shifted one step, projected onto the constraints, is applied and
reported as status "fallback".

Hard-constraint precedence in the applied duties: 0 <= U <= Umax first, then the
total power, then the rate limit (which is a comfort constraint: at step 0 it is
relaxed for a heater whose Umax dropped, for a mirror pair whose previous duties
differ by more than twice the limit, or entirely when ramping down at the limit
cannot reach the power limit; the message says so). In the symmetric variant a
pair's Umax is the smaller of the two; a failed heater (Umax 0) is released from its
pair instead: its row of S is zero (its duty is exactly 0) and its partner keeps the
pair's column to itself, so it can still heat. S, and with it P, A and the solver,
then change: the controller builds one QP structure per set of released heaters
(once, when a heater fails) and keeps it (with the field cost's ramp patterns and the corners'
positions, the most recent :data:`STRUCTURE_CACHE_SIZE` of them).
"""
from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

from rtmd.control.base import (
    STATUS_FALLBACK,
    STATUS_SOLVED,
    ControlInputError,
    ControlInputs,
    ControllerSettings,
    ControlResult,
    check_model_matches_mold,
    validate_common_inputs,
)
from rtmd.control.corner_cost import Corner, corner_terms, corners_key, find_corners
from rtmd.control.field_cost import FieldCost
from rtmd.control.prediction import extended_model, extended_state, prediction_matrices
from rtmd.control.qp import HildrethQP, OsqpQP, QPSolution
from rtmd.estimation.estimate import ObserverEstimate
from rtmd.model.statespace import AugmentedModel
from rtmd.mold import Mold

__all__ = ["MPCVariant", "MPCProblem", "MPCController", "symmetry_matrix", "POWER_MARGIN_REL"]

MPCVariant = Literal["standard", "extended", "symmetric"]
#: The applied duties keep the total power this far (relative) below the limit, so
#: that floating-point summation in any order cannot exceed it.
POWER_MARGIN_REL = 1e-12


def symmetry_matrix(n_inputs: int, pairs: list[tuple[int, int]], released: tuple[int, ...] = ()
                    ) -> tuple[NDArray[np.float64], NDArray[np.int_]]:
    """S (n_inputs x n_v) with U = S v, one column per mirror pair (Eq. Sym_numeration).

    Heaters in no pair get a column of their own. Columns are ordered by their
    lowest heater index. A heater in ``released`` (a failed heater whose partner
    works) has a zero row (its duty is 0) and ``column_of_heater`` -1; its pair's
    column then drives the partner alone. Returns (S, column_of_heater).
    """
    col = -np.ones(n_inputs, dtype=int)
    groups: list[list[int]] = []
    partner = {}
    for i, j in pairs:
        if not (0 <= i < n_inputs and 0 <= j < n_inputs) or i == j:
            raise ValueError(f"mirror pair {(i, j)} invalid for {n_inputs} heaters")
        if i in partner or j in partner:
            raise ValueError(f"heater in more than one mirror pair: {(i, j)}")
        partner[i], partner[j] = j, i
    for h in range(n_inputs):
        if col[h] >= 0:
            continue
        members = [h] + ([partner[h]] if h in partner else [])
        for k in members:
            col[k] = len(groups)
        groups.append(members)
    S = np.zeros((n_inputs, len(groups)))
    S[np.arange(n_inputs), col] = 1.0
    for h in released:
        if h not in partner or partner[h] in released:
            raise ValueError(f"heater {h} cannot be released: it needs a mirror partner that is not released")
        S[h] = 0.0
        col[h] = -1
    return S, col


#: Where the reference's corners between instants fall ((j, a) pairs; None: none, or no corner cost).
_CornersKey = tuple[tuple[int, float], ...] | None
#: QP structures kept (least recently used go first): a ramp's end meets one per corner position
#: (up to Np x (CORNER_SUBSTEPS - 1) over a recipe) besides the ramp's and the hold's; 8 hold one
#: ramp end's walk through the horizon with the hold and the ramp, so a long recipe's many ramp ends
#: do not grow the daemon's memory (about 0.6 MB a structure).
STRUCTURE_CACHE_SIZE = 8
#: What selects a QP structure: the heaters released from their pairs, the field cost's ramp
#: pattern and the corners' positions.
_StructureKey = tuple[tuple[int, ...], tuple[bool, ...] | None, _CornersKey]


@dataclass(frozen=True)
class _QPStructure:
    """What depends on S: the QP's constant matrices and the solver set up on them."""

    S: NDArray[np.float64]
    column_of_heater: NDArray[np.int_]
    T: NDArray[np.float64]
    P: NDArray[np.float64]
    A: sp.csc_matrix
    Kr: NDArray[np.float64]
    Kx: NDArray[np.float64]
    Ku: NDArray[np.float64]
    rated_v: NDArray[np.float64]
    solver: OsqpQP | HildrethQP
    Kfx: NDArray[np.float64] | None = None  # field cost (issue 17): q += Kfx X_m - Kfr Ref
    Kfr: NDArray[np.float64] | None = None
    Kcx: NDArray[np.float64] | None = None  # corner cost: q += Kcx X_e - Kcu u_prev - Kcr r_c
    Kcu: NDArray[np.float64] | None = None
    Kcr: NDArray[np.float64] | None = None
    Lcf: NDArray[np.float64] | None = None  # the corners' interpolated outputs: Lcf X_e + Lcg dU
    Lcg: NDArray[np.float64] | None = None


@dataclass(frozen=True)
class MPCProblem:
    """The QP vectors of one cycle (P and A are the controller's constant ones).

    Attributes
    ----------
    q, l, u : QP linear term and row bounds.
    x_e : extended state [dX_m; Y_m], K. ref_rise : (Np,) reference rises, K.
    u_prev : previous duties. lo0, hi0 : (n_v,) bounds applied to the first move.
    ambient_c : the estimate's ambient, C. notes : relaxations made this cycle.
    released : heaters released from their mirror pair (symmetric variant, failed heaters).
    ramp : the field cost's ramp pattern of the horizon (:func:`rtmd.control.field_cost.ramp_pattern`;
        None: every instant holds, or no field cost); with ``released``, it selects the QP structure.
    x_m : the ROM state, for the field cost (None without it).
    corners : the reference's corners between instants weighed this cycle (rtmd/control/corner_cost.py).
    """

    q: NDArray[np.float64]
    l: NDArray[np.float64]
    u: NDArray[np.float64]
    x_e: NDArray[np.float64]
    ref_rise: NDArray[np.float64]
    u_prev: NDArray[np.float64]
    lo0: NDArray[np.float64]
    hi0: NDArray[np.float64]
    ambient_c: float
    notes: tuple[str, ...]
    released: tuple[int, ...] = ()
    x_m: NDArray[np.float64] | None = None
    ramp: tuple[bool, ...] | None = None
    corners: tuple[Corner, ...] = ()


class MPCController:
    """One of the paper's MPC variants over a given ROM (see the module docstring).

    Parameters
    ----------
    mold : mold definition (heater order, rated powers, control/auxiliary sensors, mirror pairs).
    model : augmented ROM (Eq. ROM_ss_eq_ext) whose inputs/outputs are the mold's heaters/sensors.
    settings : controller settings.
    variant : "standard", "extended" or "symmetric".
    """

    #: plans with the ROM: rated-power-equivalent duties in and out (:class:`~rtmd.control.base.Controller`)
    model_based = True

    def __init__(self, *, mold: Mold, model: AugmentedModel, settings: ControllerSettings,
                 variant: MPCVariant) -> None:
        if variant not in ("standard", "extended", "symmetric"):
            raise ValueError(f"unknown MPC variant {variant!r}")
        check_model_matches_mold(mold, model)
        self.variant: MPCVariant = variant
        self.settings = settings
        self.model = model
        self.Ts_s = model.Ts_s
        self.horizon = settings.horizon
        self.nc = settings.nc
        m, n_y = model.n_inputs, model.n_outputs
        self.n_inputs, self.n_outputs = m, n_y
        self.rated_w = np.asarray(mold.rated_power_w, dtype=np.float64)
        self.power_limit_w = float(settings.power_limit_w if settings.power_limit_w is not None
                                   else self.rated_w.sum())
        ctrl = list(mold.control_indices)
        if variant == "standard":
            out_idx = ctrl
            q_out = np.full(len(ctrl), settings.q_weight)
        else:
            aux = list(mold.auxiliary_indices)
            out_idx = ctrl + aux
            qv = settings.q_virtual_weight if settings.q_virtual_weight is not None else settings.q_weight
            q_out = np.concatenate([np.full(len(ctrl), settings.q_weight), np.full(len(aux), qv)])
        self.output_indices = np.asarray(out_idx, dtype=int)
        self._pairs = list(mold.mirror_pairs) if variant == "symmetric" else []
        self._partner = {i: j for a, b in self._pairs for i, j in ((a, b), (b, a))}
        S0, _ = symmetry_matrix(m, self._pairs) if variant == "symmetric" else (np.eye(m), None)
        nv, nc, Np = S0.shape[1], self.nc, self.horizon
        self.n_v = nv
        self.ext = extended_model(model)
        self.prediction = prediction_matrices(self.ext, Np)
        rows = self.prediction.output_rows(self.output_indices)
        self._qd = np.tile(q_out, Np)
        self._Gc = self.prediction.G_blocked(nc)  # (Np n_y, nc m)
        self._D = np.eye(nc) - np.eye(nc, k=-1)
        self._E0 = np.zeros((nc * m, m))
        self._E0[:m] = np.eye(m)
        self._Fs, self._Gs, self._rows = self.prediction.F[rows], self._Gc[rows], rows
        self._has_rate = settings.rate_limit is not None and nc > 1
        n_rate = (nc - 1) * nv if self._has_rate else 0
        self._slices = (slice(0, nc * nv), slice(nc * nv, nc * nv + n_rate),
                        slice(nc * nv + n_rate, nc * nv + n_rate + nc))
        self._field: FieldCost | None = _field_cost(model, settings) if settings.field_cost else None
        self._structures: OrderedDict[_StructureKey, _QPStructure] = OrderedDict()   # least recent first
        self._released: tuple[int, ...] = ()
        self._ramp: tuple[bool, ...] | None = None
        self._corners: _CornersKey = None
        self._Y0 = self.ext.C_e[self.output_indices]   # the weighted outputs now, from X_e
        self._use_structure((), None, None)
        self._plan: NDArray[np.float64] | None = None  # (nc, nv)
        self._dual: NDArray[np.float64] | None = None

    @property
    def wants_intersample_reference(self) -> bool:
        """Whether this controller weighs the reference between instants (``ControlInputs.
        intersample_reference_c``: the corner cost is on)."""
        return self.settings.corner_weight > 0

    def _build_structure(self, released: tuple[int, ...], ramp: tuple[bool, ...] | None,
                         corners: _CornersKey = None) -> _QPStructure:
        """P, A, the q gains and the solver for U = S v with the heaters ``released`` from their pairs,
        the field cost's ramp pattern ``ramp`` of the horizon (None: every instant holds) and the
        reference's corners between instants at ``corners`` (None: none)."""
        settings, m, nc = self.settings, self.n_inputs, self.nc
        if self.variant == "symmetric":
            S, col = symmetry_matrix(m, self._pairs, released)
        else:
            S, col = np.eye(m), np.arange(m)
        nv = S.shape[1]
        T: NDArray[np.float64] = np.kron(self._D, S).astype(np.float64, copy=False)  # dU = T z - E0 u_prev
        M = self._Gs @ T
        Mq = M.T * self._qd
        r = settings.r_weight
        P = Mq @ M + r * (T.T @ T)
        if settings.split_weight > 0:
            centre = np.eye(m) - np.full((m, m), 1.0 / m)
            P = P + settings.split_weight * np.kron(np.eye(nc), S.T @ centre @ S)
        ft = self._field.terms(S, ramp) if self._field is not None else None
        if ft is not None:
            P = P + ft.P
        ct = None
        if corners is not None:
            ct = corner_terms(corners, F=self._Fs, G=self._Gs, Y0=self._Y0, n_out=self.output_indices.size,
                              T=T, E0=self._E0, weight=settings.corner_weight)
            P = P + ct.P
        P = 0.5 * (P + P.T)
        # q(X_e, Ref, u_prev) = -Kr Ref + Kx X_e - Ku u_prev  (from J/2 with Y = Fs X_e + Gs dU)
        Ku = Mq @ self._Gs @ self._E0 + r * (T.T @ self._E0)
        # Constraint rows: bounds on z (nc nv), rate rows for k >= 1 ((nc-1) nv), power rows (nc)
        rated_v = S.T @ self.rated_w
        blocks = [sp.identity(nc * nv, format="csr")]
        if self._has_rate:
            blocks.append(sp.csr_matrix(np.kron(self._D, np.eye(nv))[nv:]))
        # power rows scaled by the limit (bound 1) so every constraint row is O(1) for the solvers
        blocks.append(sp.csr_matrix(np.kron(np.eye(nc), rated_v[None, :] / self.power_limit_w)))
        A = sp.vstack(blocks, format="csc")
        solver: OsqpQP | HildrethQP
        if settings.solver == "osqp":
            solver = OsqpQP(
                P, A, eps_abs=settings.osqp_eps_abs, eps_rel=settings.osqp_eps_rel,
                time_limit_s=settings.osqp_time_limit_s, max_iter=settings.osqp_max_iter,
                polishing=settings.osqp_polishing, warm_starting=settings.warm_start,
                refine=settings.refine_exact, cold_active_set=settings.warm_start,
            )
        else:
            solver = HildrethQP(P, A, max_sweeps=settings.hildreth_max_sweeps,
                                tol=settings.hildreth_tol, refine=settings.refine_exact)
        return _QPStructure(S=S, column_of_heater=col, T=T, P=P, A=A, Kr=Mq, Kx=Mq @ self._Fs, Ku=Ku,
                            rated_v=rated_v, solver=solver, Kfx=None if ft is None else ft.Kx,
                            Kfr=None if ft is None else ft.Kr, Kcx=None if ct is None else ct.Kx,
                            Kcu=None if ct is None else ct.Ku, Kcr=None if ct is None else ct.Kr,
                            Lcf=None if ct is None else ct.Lf, Lcg=None if ct is None else ct.Lg)

    def _use_structure(self, released: tuple[int, ...], ramp: tuple[bool, ...] | None,
                       corners: _CornersKey) -> None:
        """Switch to the QP structure of ``released``, ``ramp`` and ``corners`` (built on first use, then kept)."""
        key = (released, ramp, corners)
        st = self._structures.get(key)
        if st is None:
            st = self._build_structure(released, ramp, corners)
        self._keep_structure(key, st)
        previous = getattr(self, "_solver", None)
        if isinstance(previous, OsqpQP) and isinstance(st.solver, OsqpQP) and previous is not st.solver:
            st.solver.continue_from(previous)   # the last cycle's active set seeds the new structure's first solve
        self._released, self._ramp, self._corners = released, ramp, corners
        self.S, self.column_of_heater, self.T, self.P, self.A = st.S, st.column_of_heater, st.T, st.P, st.A
        self._Kr, self._Kx, self._Ku, self.rated_v = st.Kr, st.Kx, st.Ku, st.rated_v
        self._Kfx, self._Kfr = st.Kfx, st.Kfr
        self._Kcx, self._Kcu, self._Kcr, self._Lcf, self._Lcg = st.Kcx, st.Kcu, st.Kcr, st.Lcf, st.Lcg
        self._solver = st.solver

    def released_heaters(self, umax: NDArray[np.float64]) -> tuple[int, ...]:
        """Failed heaters (Umax 0) whose mirror partner is not failed: released from their pair (symmetric)."""
        return tuple(int(h) for h in np.flatnonzero(umax == 0.0)
                     if int(h) in self._partner and umax[self._partner[int(h)]] > 0.0)

    # ---- formulation --------------------------------------------------------
    def _checked(self, inputs: ControlInputs) -> tuple[NDArray[np.float64], NDArray[np.float64],
                                                         NDArray[np.float64], ObserverEstimate, float]:
        """``inputs`` checked as every use of them needs: (reference C over the horizon, u_prev, umax,
        the estimate, its ambient C); ControlInputError naming what is wrong."""
        ref, u_prev, umax = validate_common_inputs(
            inputs, n_outputs=self.n_outputs, n_inputs=self.n_inputs, horizon=self.horizon)
        est = inputs.estimate
        if est is None:
            raise ControlInputError(f"the {self.variant} MPC needs an observer estimate (estimate=None)")
        ambient = float(est.ambient_c)
        if not np.isfinite(ambient):
            raise ControlInputError("estimate.ambient_c is not finite")
        return ref, u_prev, umax, est, ambient

    def _structure_of(self, inputs: ControlInputs, ref_rise: NDArray[np.float64], umax: NDArray[np.float64],
                      ambient_c: float) -> tuple[tuple[int, ...], tuple[bool, ...] | None, tuple[Corner, ...]]:
        """What selects this cycle's QP structure: the released heaters, the field cost's ramp pattern
        and the reference's corners between instants (ControlInputError on a bad intersample reference)."""
        released = self.released_heaters(umax)
        ramp = self._field.pattern_key(ref_rise) if self._field is not None else None
        corners: tuple[Corner, ...] = ()
        if self.wants_intersample_reference and inputs.intersample_reference_c is not None:
            try:
                corners = find_corners(np.asarray(inputs.intersample_reference_c, dtype=np.float64) - ambient_c,
                                       self.horizon)
            except ValueError as err:
                raise ControlInputError(f"intersample_reference_c: {err}") from None
        return released, ramp, corners

    def prepare(self, inputs: ControlInputs) -> bool:
        """Build the QP structure a step of ``inputs`` will use, if it is not built yet; True if it was built.

        For the next cycle, off the control path: the daemon hands it the next instant's projected
        reference once this cycle's duties are written, so the step at a ramp's end, whose ramp
        pattern and corners are new, finds its P, A, gains and OSQP set up (each about 4 ms) instead of
        building them between the read and the write. Changes nothing a step reads but the cache of
        structures (built whole, then inserted), so it may run in another thread than the steps.

        Raises
        ------
        ControlInputError
            As :meth:`formulate` would on the same inputs.
        """
        ref, _, umax, _, ambient = self._checked(inputs)
        released, ramp, corners = self._structure_of(inputs, ref - ambient, umax, ambient)
        key = (released, ramp, corners_key(corners))
        if key in self._structures:
            self._structures.move_to_end(key)
            return False
        self._keep_structure(key, self._build_structure(*key))
        return True

    def _keep_structure(self, key: _StructureKey, st: _QPStructure) -> None:
        """Cache ``st`` as the most recent structure; the least recent beyond :data:`STRUCTURE_CACHE_SIZE`
        go (each about 0.6 MB; one that is needed again is rebuilt, by :meth:`prepare` ahead of its cycle)."""
        self._structures[key] = st
        self._structures.move_to_end(key)
        while len(self._structures) > STRUCTURE_CACHE_SIZE:
            self._structures.popitem(last=False)

    def formulate(self, inputs: ControlInputs) -> MPCProblem:
        """Validate ``inputs`` and build the QP vectors q, l, u of this cycle.

        Raises
        ------
        ControlInputError
            No estimate, NaN in the state, ambient or reference, short reference, bad duties.
        """
        ref, u_prev, umax, est, ambient = self._checked(inputs)
        try:
            x_e = extended_state(self.model, est.x_m, est.dx_m)
        except ValueError as err:
            raise ControlInputError(str(err)) from None
        ref_rise = ref - ambient
        released, ramp, corners = self._structure_of(inputs, ref_rise, umax, ambient)
        ckey = corners_key(corners)
        if (released, ramp, ckey) != (self._released, self._ramp, self._corners):
            self._use_structure(released, ramp, ckey)
        nv, nc = self.n_v, self.nc
        notes: list[str] = []
        if released:
            notes.append(f"heaters {list(released)} failed: released from their mirror pairs (duty 0, partner free)")
        col = self.column_of_heater
        on = col >= 0  # heaters driven by a column (a released heater's duty is 0)
        col_on = col[on]
        umax_v = np.full(nv, np.inf)
        np.minimum.at(umax_v, col_on, umax[on])
        lo0, hi0 = np.zeros(nv), umax_v.copy()
        rate = self.settings.rate_limit
        if rate is not None:
            up_hi = np.full(nv, -np.inf)
            up_lo = np.full(nv, np.inf)
            np.maximum.at(up_hi, col_on, u_prev[on])
            np.minimum.at(up_lo, col_on, u_prev[on])
            r_lo, r_hi = np.maximum(0.0, up_hi - rate), np.minimum(umax_v, up_lo + rate)
            conflict = r_lo > r_hi
            dropped = ~on & (u_prev > rate)  # released heaters go to 0 at once
            if conflict.any() or dropped.any():
                heaters = np.flatnonzero(dropped | (on & conflict[np.where(on, col, 0)])).tolist()
                notes.append(f"rate limit relaxed at step 0 for heaters {heaters} (Umax drop or pair spread)")
            lo0 = np.where(conflict, 0.0, r_lo)
            hi0 = np.where(conflict, umax_v, r_hi)
            if float(self.rated_v @ lo0) > self.power_limit_w:
                notes.append("rate limit relaxed downward at step 0: the power limit needs a faster ramp-down")
                lo0 = np.zeros(nv)
        l_box = np.concatenate([lo0, np.zeros((nc - 1) * nv)])
        u_box = np.concatenate([hi0, np.tile(umax_v, nc - 1)])
        parts_l = [l_box]
        parts_u = [u_box]
        if self._has_rate:
            assert rate is not None
            parts_l.append(np.full((nc - 1) * nv, -rate))
            parts_u.append(np.full((nc - 1) * nv, rate))
        parts_l.append(np.full(nc, -np.inf))
        parts_u.append(np.ones(nc))
        ref_stack = np.repeat(ref_rise, self.output_indices.size)
        q = -self._Kr @ ref_stack + self._Kx @ x_e - self._Ku @ u_prev
        if self._Kfx is not None and self._Kfr is not None:
            q = q + self._Kfx @ np.asarray(est.x_m, dtype=np.float64) - self._Kfr @ ref_rise
        if self._Kcx is not None and self._Kcu is not None and self._Kcr is not None:
            q = q + self._Kcx @ x_e - self._Kcu @ u_prev - self._Kcr @ np.array([c.rise_k for c in corners])
        return MPCProblem(q=q, l=np.concatenate(parts_l), u=np.concatenate(parts_u), x_e=x_e,
                          ref_rise=ref_rise, u_prev=u_prev, lo0=lo0, hi0=hi0, ambient_c=ambient,
                          notes=tuple(notes), released=released, ramp=ramp,
                          x_m=np.asarray(est.x_m, dtype=np.float64) if self._field is not None else None,
                          corners=corners)

    # ---- helpers --------------------------------------------------------------
    def project_first_move(self, z0: NDArray[np.float64], lo0: NDArray[np.float64],
                           hi0: NDArray[np.float64]) -> NDArray[np.float64]:
        """Exact projection of a first move (v-space) onto its bounds and the power limit.

        Clips to [lo0, hi0], then, if the total power exceeds the limit, shrinks the part
        above ``lo0`` proportionally so the power is just below the limit.
        """
        z = np.clip(z0, lo0, hi0)
        limit = self.power_limit_w * (1.0 - POWER_MARGIN_REL)
        power = float(self.rated_v @ z)
        if power > limit:
            base = float(self.rated_v @ lo0)
            movable = power - base
            factor = max(0.0, (limit - base) / movable) if movable > 0 else 0.0
            z = lo0 + factor * (z - lo0)
            z = np.clip(z, lo0, hi0)
        return z

    def _shift(self, plan: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.vstack([plan[1:], plan[-1:]]) if plan.shape[0] > 1 else plan.copy()

    def _shift_dual(self, y: NDArray[np.float64]) -> NDArray[np.float64]:
        nc, nv = self.nc, self.n_v
        box, rate, power = (y[s] for s in self._slices)
        out = [self._shift(box.reshape(nc, nv)).ravel()]
        if rate.size:
            out.append(self._shift(rate.reshape(nc - 1, nv)).ravel())
        out.append(self._shift(power.reshape(nc, 1)).ravel())
        return np.concatenate(out)

    def duties_from_v(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        """U = S v by indexing (paired heaters get the very same float; a released heater 0)."""
        col = self.column_of_heater
        return np.where(col >= 0, v[np.maximum(col, 0)], 0.0)

    def predict(self, prob: MPCProblem, plan: NDArray[np.float64]) -> tuple[NDArray[np.float64], float]:
        """Predicted temperatures (Np, n_outputs) in C and the cost J of a plan (nc, n_v)."""
        z = plan.ravel()
        dU = self.T @ z - self._E0 @ prob.u_prev
        Y = self.prediction.F @ prob.x_e + self._Gc @ dU
        err = np.repeat(prob.ref_rise, self.output_indices.size) - Y[self._rows]
        cost = float(err @ (self._qd * err) + self.settings.r_weight * dU @ dU)
        if self.settings.split_weight > 0:
            U = plan @ self.S.T
            cost += float(self.settings.split_weight * np.sum((U - U.mean(axis=1, keepdims=True)) ** 2))
        if self._field is not None and prob.x_m is not None:
            cost += self._field.cost(prob.x_m, plan @ self.S.T, prob.ref_rise)
        if prob.corners and self._Lcf is not None and self._Lcg is not None:   # J_c (corner_cost.py)
            c_err = self._Lcf @ prob.x_e + self._Lcg @ dU - np.repeat([c.rise_k for c in prob.corners],
                                                                      self.output_indices.size)
            cost += float(self.settings.corner_weight * c_err @ c_err)
        return Y.reshape(self.horizon, self.n_outputs) + prob.ambient_c, cost

    # ---- Controller protocol ---------------------------------------------------
    def solve(self, prob: MPCProblem) -> QPSolution:
        """Solve the cycle's QP with the configured solver (warm start from the shifted plan)."""
        key = corners_key(prob.corners)
        if (prob.released, prob.ramp, key) != (self._released, self._ramp, self._corners):
            self._use_structure(prob.released, prob.ramp, key)
        if isinstance(self._solver, OsqpQP):
            x0 = y0 = y_guess = None
            if self.settings.warm_start and self._plan is not None:
                x0 = self._shift(self._plan).ravel()
                if self._dual is not None and self.settings.warm_start_dual:
                    y0 = self._shift_dual(self._dual)  # OSQP's warm start, consistent with x0
                    y_guess = self._dual  # active-set guess of the exact shortcut: same move indices
            return self._solver.solve(prob.q, prob.l, prob.u, x0=x0, y0=y0, x_feasible=self.feasible_plan(prob),
                                      y_guess=y_guess)
        return self._solver.solve(prob.q, prob.l, prob.u, x_feasible=self.feasible_plan(prob))

    def feasible_plan(self, prob: MPCProblem) -> NDArray[np.float64]:
        """A plan satisfying every constraint: hold the first move's lower bound (power-checked)."""
        return np.tile(prob.lo0, self.nc)

    def step(self, inputs: ControlInputs) -> ControlResult:
        """Compute this cycle's duties (see the module docstring); raises ControlInputError on bad input."""
        prob = self.formulate(inputs)
        sol = self.solve(prob)
        notes = list(prob.notes)
        if sol.solved:
            plan = sol.x.reshape(self.nc, self.n_v).copy()
            status, fallback = STATUS_SOLVED, False
            self._dual = sol.y
        else:
            if self._plan is not None:
                plan = self._shift(self._plan)
            else:
                hold = np.zeros(self.n_v)
                col = self.column_of_heater
                np.add.at(hold, col[col >= 0], prob.u_prev[col >= 0])
                hold /= np.maximum(np.bincount(col[col >= 0], minlength=self.n_v), 1)
                plan = np.tile(hold, (self.nc, 1))
            status, fallback = STATUS_FALLBACK, True
            notes.insert(0, f"solver {self.settings.solver} returned {sol.status!r}; previous plan shifted")
            self._dual = None
        plan[0] = self.project_first_move(plan[0], prob.lo0, prob.hi0)
        self._plan = plan
        predicted, cost = self.predict(prob, plan)
        return ControlResult(
            duties=self.duties_from_v(plan[0]), status=status, iterations=sol.iterations,
            solve_time_s=sol.solve_time_s, predicted_c=predicted, cost=cost, fallback=fallback,
            message="; ".join(notes) if notes else sol.status,
        )

    def reset(self) -> None:
        """Forget the previous plan (next solve is a cold start)."""
        self._plan = None
        self._dual = None

    def get_state(self) -> dict[str, Any]:
        """{"variant", "plan" (nc x n_v list or None), "dual" (list or None)}, JSON-serializable."""
        return {
            "variant": self.variant,
            "plan": None if self._plan is None else self._plan.tolist(),
            "dual": None if self._dual is None else self._dual.tolist(),
        }

    def set_state(self, state: dict[str, Any]) -> None:
        """Restore :meth:`get_state` output; raises ValueError if it belongs to another variant or size."""
        if state.get("variant") != self.variant:
            raise ValueError(f"state is for variant {state.get('variant')!r}, not {self.variant!r}")
        plan = state.get("plan")
        dual = state.get("dual")
        p = None if plan is None else np.asarray(plan, dtype=np.float64)
        d = None if dual is None else np.asarray(dual, dtype=np.float64)
        if p is not None and (p.shape != (self.nc, self.n_v) or not np.all(np.isfinite(p))):
            raise ValueError(f"state plan must be a finite {self.nc} x {self.n_v} array, got {p.shape}")
        if d is not None and (d.shape != (self.A.shape[0],) or not np.all(np.isfinite(d))):
            raise ValueError(f"state dual must be a finite vector of {self.A.shape[0]}, got {d.shape}")
        self._plan, self._dual = p, d


def _field_cost(model: AugmentedModel, settings: ControllerSettings) -> FieldCost:
    """The field cost of ``settings`` (issue 17) over ``model``'s field map; ValueError if there is none."""
    from rtmd.model.field import load_field_map, reference_field_path
    from rtmd.model.rom import RomError

    path = settings.field_map_path if settings.field_map_path is not None else reference_field_path()
    try:
        fmap = load_field_map(path, model=model)
    except RomError as err:
        raise ValueError(f"controller.settings.field_cost: no field map for this ROM ({err})") from None
    return FieldCost(model, fmap, horizon=settings.horizon, nc=settings.nc,
                     spread_weight=settings.field_spread_weight, mean_weight=settings.field_mean_weight,
                     ramp_factor=settings.field_ramp_factor)
