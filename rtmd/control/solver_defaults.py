"""OSQP's settings in rtmd: the one set of defaults of :class:`~rtmd.control.qp.OsqpQP` and of the
controller's settings (:class:`~rtmd.control.base.ControllerSettings`, ``[controller.settings]``).

A module of its own, without imports, so the configuration reads them without loading OSQP.
OSQP only has to identify the active set: the exact active-set refinement
(:class:`~rtmd.control.qp.ActiveSetRefiner`, on by default) finishes every solve, so the tolerances
are 1e-5 (OSQP's default 1e-3 is too loose to find the active set reliably) and OSQP's own polish,
which the refinement supersedes, is off.
"""
from __future__ import annotations

__all__ = ["OSQP_EPS_ABS", "OSQP_EPS_REL", "OSQP_MAX_ITER", "OSQP_POLISHING", "OSQP_TIME_LIMIT_S"]

#: OSQP's absolute and relative tolerances (eps_abs, eps_rel).
OSQP_EPS_ABS = 1e-5
OSQP_EPS_REL = 1e-5
#: OSQP's wall-time limit per solve, s.
OSQP_TIME_LIMIT_S = 1.0
#: OSQP's ADMM iteration limit.
OSQP_MAX_ITER = 20000
#: OSQP's own polish of its solution (superseded by the exact refinement).
OSQP_POLISHING = False
