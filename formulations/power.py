"""power_maxmin: per-beam power of one slot's lit beams maximising the minimum SINR, with interference
coupling, as a geometric program (cvxpy DGP, ``solve(gp=True)``).

Powers are shares q_b of the nominal beam power (q = 1: the configured EIRP). With s_jb the SNR that
beam j at nominal power produces at the centre of beam b's cell (Snapshot.rx_snr):

    maximise t
    subject to  t (1 + I_b + sum_{j != b} s_jb q_j) / (s_bb q_b) <= 1     for every lit beam b
                sum_{b of satellite l} q_b <= n_l                          satellite power budget
                q_b <= q_max                                               per-beam amplifier limit

a posynomial program (Boyd, Kim, Vandenberghe, Hassibi, "A tutorial on geometric programming", 2007,
section 6.2). Measured on paper-study slots (447 beams), Clarabel returns "optimal" on some instances
and "optimal_inaccurate" on others of the same family; the scheme therefore records the GP's status
and, when it is not optimal, solves the same max-min problem exactly by bisection on t (quasiconvex:
for fixed t the constraints are linear in q, an LP feasibility test with HiGHS through scipy;
Boyd & Vandenberghe, Convex Optimization, section 4.2.5), also recorded.
I_b is the interference of the beams held at nominal power (the background beams of
the interfering satellites) and of couplings below ``coupling_floor`` (folded in at nominal power to
keep the program sparse). Checked against bisection on t with an LP feasibility test in q.

The default method (``fixed_point_maxmin``) solves the same problem without a solver, from the structure of
max-min SINR balancing: with f(q) = diag(1/s_bb) (1 + I + C^T q) (positive and affine, hence concave) and the
monotone norm ||q|| = max(max_l sum_{b of l} q_b / n_l, max_b q_b / q_max) of the budget rows, the normalised
fixed-point iteration q <- f(q) / ||f(q)|| converges to the unique q* with f(q*) = lambda* q*, ||q*|| = 1
(Krause, "Concave Perron-Frobenius theory and applications", Nonlinear Analysis 2001; Cavalcante, Shen and
Stanczak, IEEE TSP 2016), and t* = 1 / lambda* is the max-min SINR (Tan, Chiang and Srikant, "Fast algorithms
and performance bounds for sum rate maximization in wireless networks", IEEE/ACM ToN 2013, for max-min
weighted SINR under several linear power constraints). Every beam then has SINR t*, and q* = t* f(q*) is the
least fixed point of the standard interference function t* f (Yates, IEEE JSAC 1995): the least-power powers
reaching t*, the point the bisection path's LP returns. One sparse product per iteration.
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from lmcsn_opt.scheme import SolveInfo

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from lmcsn_opt.snapshot import Snapshot


def power_maxmin(s_bb: np.ndarray, s_cross: sp.spmatrix, i_fixed: np.ndarray, sat: np.ndarray,
                 q_max: float = 2.0, solver: str = "clarabel"):
    """(q [b] or None, t, SolveInfo) of the max-min SINR power program for one slot.

    s_bb [b] own SNR at nominal power; s_cross [j, b] SNR of beam j at beam b's cell (diagonal
    ignored); i_fixed [b] interference at nominal power of the beams not optimised; sat [b] satellite
    of each beam (budget = its number of beams at nominal power)."""
    import cvxpy as cp

    from lmcsn_opt.solvers import CVXPY_NAME, installed_solvers, solver_output, solvers_verbose

    n = s_bb.size
    if solver not in installed_solvers():
        return None, np.nan, SolveInfo(solver=solver, status="not_installed")
    C = sp.csr_matrix(s_cross, dtype=float).tolil()
    C.setdiag(0)
    C = C.tocsc()
    C.eliminate_zeros()
    q = cp.Variable(n, pos=True, name="q")
    t = cp.Variable(pos=True, name="t")
    cons = [q <= q_max]
    for b in range(n):
        col = C.getcol(b)
        js, vals = col.indices, col.data
        denom = (1.0 + i_fixed[b])
        expr = denom
        if js.size:
            expr = denom + cp.sum(cp.multiply(vals, q[js]))
        cons.append(t * expr / (s_bb[b] * q[b]) <= 1)
    for l in np.unique(sat):
        idx = np.flatnonzero(sat == l)
        cons.append(cp.sum(q[idx]) <= float(idx.size))
    prob = cp.Problem(cp.Maximize(t), cons)
    t0 = time.perf_counter()
    try:
        with solver_output(solvers_verbose()):  # solver banners reach stdout only with --verbose
            prob.solve(gp=True, solver=getattr(cp, CVXPY_NAME[solver]))
    except cp.error.SolverError as exc:
        return None, np.nan, SolveInfo(solver=solver, status=f"solver_error: {str(exc)[:60]}",
                                       solve_s=time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    st = prob.solver_stats
    info = SolveInfo(solver=solver, status=str(prob.status),
                     objective=float(t.value) if t.value is not None else np.nan,
                     bound=float(t.value) if t.value is not None else np.nan,
                     compile_s=float(getattr(prob, "compilation_time", 0.0) or 0.0),
                     solve_s=float(st.solve_time) if st and st.solve_time else wall,
                     iterations=int(st.num_iters) if st and st.num_iters else 0)
    if prob.status != "optimal":
        return None, np.nan, info
    return np.asarray(q.value), float(t.value), info


def fixed_point_maxmin(s_bb: np.ndarray, s_cross: sp.spmatrix, i_fixed: np.ndarray, sat: np.ndarray,
                       q_max: float = 2.0, tol: float = 1e-10, max_iterations: int = 100_000):
    """(q [b] or None, t, SolveInfo) of the max-min SINR power program for one slot by the normalised
    fixed-point iteration (module docstring); arguments as ``power_maxmin``. Status "optimal" when the relative
    change of q falls below ``tol``, "iteration_limit" after ``max_iterations`` (the last point, feasible),
    "numerical_error" on a non-finite iterate."""
    t0 = time.perf_counter()
    C = sp.csr_matrix(s_cross, dtype=float).tolil()
    C.setdiag(0)
    CT = C.tocsr().T.tocsr()
    s_bb = np.asarray(s_bb, dtype=float)
    base = (1.0 + np.asarray(i_fixed, dtype=float)) / s_bb
    _, sat_idx = np.unique(sat, return_inverse=True)
    n_l = np.bincount(sat_idx).astype(float)

    def norm(q):
        return max(float((np.bincount(sat_idx, weights=q) / n_l).max()), float(q.max()) / q_max)

    q = np.ones(s_bb.size)
    q /= norm(q)
    status, it = "iteration_limit", 0
    for it in range(1, max_iterations + 1):
        y = base + (CT @ q) / s_bb
        c = norm(y)
        qn = y / c
        if not np.all(np.isfinite(qn)):
            return None, np.nan, SolveInfo(solver="fixed_point", status="numerical_error", iterations=it,
                                           solve_s=time.perf_counter() - t0)
        done = float(np.max(np.abs(qn - q) / qn)) <= tol
        q = qn
        if done:
            status = "optimal"
            break
    t = float((q * s_bb / (1.0 + i_fixed + CT @ q)).min())
    info = SolveInfo(solver="fixed_point", status=status, objective=t, bound=t, solve_s=time.perf_counter() - t0,
                     iterations=it)
    return q, t, info


def _lp_parts(s_cross, sat):
    """Dense coupling C [j, b] without its diagonal, and the satellite power-budget rows A q <= b."""
    C = np.asarray(sp.csr_matrix(s_cross).toarray(), dtype=float)
    np.fill_diagonal(C, 0.0)
    sats = np.unique(sat)
    A_b = np.array([(sat == l).astype(float) for l in sats])
    b_b = np.array([float((sat == l).sum()) for l in sats])
    return C, A_b, b_b


def bisection_maxmin(s_bb, s_cross, i_fixed, sat, q_max=2.0, tol=1e-7):
    """Reference: bisection on t; for fixed t the constraints are linear in q (scipy linprog feasibility)."""
    from scipy.optimize import linprog

    n = s_bb.size
    C, A_b, b_b = _lp_parts(s_cross, sat)

    def feasible(t):
        # t (1 + I_b + sum_j C_jb q_j) - s_bb q_b <= 0
        A = t * C.T - np.diag(s_bb)
        rhs = -t * (1.0 + i_fixed)
        res = linprog(np.zeros(n), A_ub=np.vstack([A, A_b]), b_ub=np.concatenate([rhs, b_b]),
                      bounds=[(0, q_max)] * n, method="highs")
        return res.status == 0

    lo, hi = 0.0, float(np.max(s_bb) * q_max / 1.0)
    while hi - lo > tol * max(1.0, hi):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if feasible(mid) else (lo, mid)
    return lo


def slot_instance(snap: Snapshot, lit_links: np.ndarray, coupling_floor: float = 1e-3):
    """Instance of one slot: the lit target links are optimised, the other lit links stay at nominal
    power. Returns (target links, s_bb, s_cross [j, b], i_fixed [b], sat [b])."""
    nt = snap.n_target_links
    tl = lit_links[lit_links < nt]
    other = lit_links[lit_links >= nt]
    cells = snap.link_cell[tl]
    rx = snap.rx_snr
    s_bb = np.asarray(rx[tl, cells]).ravel().astype(float)
    cross = rx[tl][:, cells].tocsr().astype(float)  # [j, b]
    small = cross.copy()
    small.data[small.data >= coupling_floor] = 0.0
    small.eliminate_zeros()
    cross.data[cross.data < coupling_floor] = 0.0
    cross.eliminate_zeros()
    i_fixed = np.asarray(rx[other][:, cells].sum(axis=0)).ravel() if other.size else np.zeros(tl.size)
    diag = small.diagonal()
    i_fixed = i_fixed + np.asarray(small.sum(axis=0)).ravel() - diag
    return tl, s_bb, cross, i_fixed, snap.link_row[tl]


def allocate(s_bb, s_cross, i_fixed, sat, q_max=2.0, solver="clarabel", method="gp_then_bisection"):
    """(q, t, status text, SolveInfo of the GP): the fixed-point iteration (method = "fixed_point", then
    bisection if it does not converge), the GP, and bisection when the GP is not optimal (or method =
    "bisection")."""
    if method == "fixed_point":
        q, t, info = fixed_point_maxmin(s_bb, s_cross, i_fixed, sat, q_max)
        if info.status == "optimal":
            return q, t, "fixed_point optimal", info
        method = "bisection"  # the exact fallback
        status_fp = info.status
    else:
        status_fp = ""
    info = SolveInfo(solver=solver, status="skipped")
    if method in ("gp", "gp_then_bisection"):
        q, t, info = power_maxmin(s_bb, s_cross, i_fixed, sat, q_max, solver)
        if q is not None or method == "gp":
            return q, t, f"gp {info.status}", info
    t0 = time.perf_counter()
    t = bisection_maxmin(s_bb, s_cross, i_fixed, sat, q_max, tol=1e-6)
    q = _feasible_q(t, s_bb, s_cross, i_fixed, sat, q_max)
    info = SolveInfo(solver="highs", status="optimal" if q is not None else "infeasible", objective=t, bound=t,
                     solve_s=info.solve_s + time.perf_counter() - t0)
    head = f"fixed_point {status_fp}" if status_fp else f"gp {info.status if method != 'bisection' else 'skipped'}"
    return q, t, f"{head}; bisection", info


def _feasible_q(t, s_bb, s_cross, i_fixed, sat, q_max):
    from scipy.optimize import linprog

    n = s_bb.size
    C, A_b, b_b = _lp_parts(s_cross, sat)
    A = t * C.T - np.diag(s_bb)
    res = linprog(np.ones(n), A_ub=np.vstack([A, A_b]), b_ub=np.concatenate([-t * (1.0 + i_fixed), b_b]),
                  bounds=[(0, q_max)] * n, method="highs")  # least total power achieving t
    return res.x if res.status == 0 else None
