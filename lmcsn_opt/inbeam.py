"""In-beam band shares (the bandwidth_pf scheme's scheduler): split each lit beam's band (time-frequency resource)
among its UEs with data,

    maximise sum_i w_i log(s_i r_i)   subject to  sum_{i in beam b} s_i <= 1,  s >= 0,

the convex counterpart of the PF scheduler (Kelly 1997). The rates r_i only add constants
(log s_i r_i = log s_i + log r_i), so the optimum is the closed form s_i = w_i / sum_{j in b} w_j
(equal shares for equal weights); the program is solved with cvxpy (exponential cone: Clarabel or
SCS) and the closed form is its test.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from .scheme import SolveInfo
from .solvers import CVXPY_NAME, installed_solvers, solver_output, solvers_verbose

__all__ = ["closed_form_shares", "pf_shares"]


def pf_shares(group: np.ndarray, weights: np.ndarray | None = None, solver: str = "clarabel"):
    """(shares [ue], SolveInfo): the PF split of each group's (beam's) resource among its members."""
    import cvxpy as cp

    n = group.size
    w = np.ones(n) if weights is None else np.asarray(weights, dtype=float)
    if n == 0:
        return np.zeros(0), SolveInfo(solver=solver, status="optimal")
    if solver not in installed_solvers():
        return None, SolveInfo(solver=solver, status="not_installed")
    g = np.unique(group, return_inverse=True)[1]
    A = sp.csr_matrix((np.ones(n), (g, np.arange(n))), shape=(g.max() + 1, n))
    s = cp.Variable(n, name="share")
    prob = cp.Problem(cp.Maximize(w @ cp.log(s)), [A @ s <= 1])
    t0 = time.perf_counter()
    try:
        with solver_output(solvers_verbose()):  # solver banners reach stdout only with --verbose
            prob.solve(solver=getattr(cp, CVXPY_NAME[solver]))
    except cp.error.SolverError as exc:
        return None, SolveInfo(solver=solver, status=f"solver_error: {str(exc)[:60]}")
    st = prob.solver_stats
    info = SolveInfo(solver=solver, status=str(prob.status), objective=float(prob.value) if prob.value is not None
                     else np.nan, bound=np.nan, compile_s=float(getattr(prob, "compilation_time", 0.0) or 0.0),
                     solve_s=float(st.solve_time) if st and st.solve_time else time.perf_counter() - t0,
                     iterations=int(st.num_iters) if st and st.num_iters else 0)
    if prob.status != "optimal":
        return None, info
    return np.clip(np.asarray(s.value), 0.0, 1.0), info


def closed_form_shares(group: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """s_i = w_i / sum_{j in group(i)} w_j."""
    w = np.ones(group.size) if weights is None else np.asarray(weights, dtype=float)
    g = np.unique(group, return_inverse=True)[1]
    return w / np.bincount(g, weights=w)[g]
