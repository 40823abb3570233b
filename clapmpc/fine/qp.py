"""Small dense QPs and the solvers behind them.

    minimize ½ xᵀ H x + cᵀ x   subject to   lb ≤ x ≤ ub,   G x ≤ h

``daqp`` (the default) is called directly: its qpsolvers wrapper costs ~13 µs of checks per
call, more than the solve itself on a 7-variable problem. ``osqp``, ``proxqp`` and
``quadprog`` go through qpsolvers.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from clapmpc.errors import SolverError, UnknownNameError

SOLVERS = ("daqp", "osqp", "proxqp", "quadprog")
_INF = 1e30


@dataclass
class QP:
    """One problem; arrays are views the caller may reuse between ticks."""

    H: np.ndarray
    c: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    G: np.ndarray
    h: np.ndarray

    def __repr__(self) -> str:
        return f"QP(n={self.H.shape[0]}, rows={self.G.shape[0]})"


class QPSolver:
    """Solve :class:`QP` instances with one named solver; returns None when infeasible."""

    def __init__(self, name: str = "daqp"):
        if name not in SOLVERS:
            raise UnknownNameError("QP solver", name, SOLVERS)
        self.name = name
        if name == "daqp":
            import daqp

            self._daqp = daqp.solve
            self._neg_inf = np.full(64, -_INF)
        else:
            import qpsolvers

            if name not in qpsolvers.available_solvers:
                raise SolverError(f"QP solver {name!r} is not installed")
            self._solve_qp = qpsolvers.solve_qp

    def __repr__(self) -> str:
        return f"QPSolver({self.name!r})"

    def solve(self, qp: QP) -> np.ndarray | None:
        if self.name == "daqp":
            m = qp.G.shape[0]
            if m > self._neg_inf.size:
                self._neg_inf = np.full(2 * m, -_INF)
            upper = np.concatenate((qp.ub, qp.h))
            lower = np.concatenate((qp.lb, self._neg_inf[:m]))
            x, _, flag, _ = self._daqp(qp.H, qp.c, qp.G, upper, lower)
            return np.asarray(x) if flag >= 1 else None
        H: object = qp.H
        G: object = qp.G if qp.G.shape[0] else None
        h = qp.h if qp.G.shape[0] else None
        kwargs: dict[str, Any] = {}
        if self.name == "osqp":  # osqp wants sparse matrices
            from scipy import sparse

            H = sparse.csc_matrix(qp.H)
            G = sparse.csc_matrix(qp.G) if G is not None else None
            kwargs = {"eps_abs": 1e-7, "eps_rel": 1e-7, "verbose": False}
        try:
            x = self._solve_qp(H, qp.c, G, h, lb=qp.lb, ub=qp.ub, solver=self.name, **kwargs)
        except ValueError:  # quadprog raises on infeasible problems
            return None
        return None if x is None else np.asarray(x)
