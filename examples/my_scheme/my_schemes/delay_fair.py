"""delay_fair: minimum-potential-delay fair time shares of the beams (a convex formulation in cvxpy).

Each target cell c, served by its association link with rate r_c (bits over the snapshot if lit in every
slot), gets a time share x_c of the hopping frame. The shares minimise the total potential delay

    minimise   sum_c w_c / (x_c r_c)        (alpha-fair utility with alpha = 2; Mo and Walrand 2000)
    subject to sum_{c of satellite s} x_c <= B      (beams per satellite)
               sum_{c in q} x_c <= 1                (each clique q of conflicting cells, the avoidance rule)
               0 <= x_c <= 1,

with w_c = 1 for a cell with data (0 without), a second-order-cone program (inv_pos). The shares are
rounded to a feasible frame by the project's rounding (lmcsn_opt.formulations.rounding), the background
beams added; the relaxed optimum is reported as the bound and the rounded frame's value as the objective.
A failed or unavailable solve falls back to the ``fallback`` scheme, its status recorded.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from lmcsn_opt.baselines.hopping import add_background
from lmcsn_opt.formulations.common import link_data
from lmcsn_opt.formulations.illumination import clique_matrix, frame_slots, incidence, with_fallback
from lmcsn_opt.formulations.rounding import round_pattern
from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, SolveInfo, fallback_schemes, register
from lmcsn_opt.solvers import installed_solvers, solve

MBIT = 1e6


@dataclass(frozen=True)
class DelayFairOptions:
    solver: str = option("clarabel", "Conic solver (cvxpy).", choices=("clarabel", "scs"))
    time_limit_s: float = option(60.0, "Solver time limit.", "s", lo=0.0, lo_open=True)
    fallback: str = option("round_robin", "Scheme used when the solve fails or the solver is not installed.",
                           choices=fallback_schemes)


def utility(x: np.ndarray, rate_mbit: np.ndarray, weight: np.ndarray) -> float:
    """The alpha = 2 utility at shares x: minus the potential delay sum_c w_c / (x_c r_c), in 1/Mbit
    (-inf if a cell with data gets no share)."""
    on = weight > 0
    served = x[on] * rate_mbit[on]
    return -float(np.inf) if np.any(served <= 0) else -float(np.sum(weight[on] / served))


@register("delay_fair", DelayFairOptions, uses_cvxpy=True)
class DelayFair:
    """Minimum-potential-delay fair time shares (alpha = 2) under the beam budget and the avoidance cliques,
    rounded to a frame."""

    def __init__(self, cfg, options: DelayFairOptions):
        self.cfg, self.options = cfg, options

    def decide(self, snap, state):
        import cvxpy as cp

        o = self.options
        if o.solver not in installed_solvers():
            return with_fallback(self, snap, state, SolveInfo(solver=o.solver, status="not_installed"))
        t0 = time.perf_counter()
        data = link_data(snap, self.cfg)  # the association's links, their rates, the demand, the cliques
        if data.n == 0:
            return with_fallback(self, snap, state, SolveInfo(solver=o.solver, status="no links"))
        rate_mbit = data.rate_bits / MBIT
        weight = ((data.demand_bits[data.cell] > 0) & (rate_mbit > 0)).astype(float)
        x = cp.Variable(data.n)
        on = np.flatnonzero(weight > 0)
        cons = [x >= 0, x <= 1, incidence(data.sat, int(data.sat.max()) + 1) @ x <= data.beams_per_sat]
        Q = clique_matrix(data)
        if Q.shape[0]:
            cons.append(Q @ x <= 1)
        objective = cp.sum(cp.multiply(weight[on] / rate_mbit[on], cp.inv_pos(x[on]))) if on.size else cp.sum(x) * 0
        problem = cp.Problem(cp.Minimize(objective), cons)
        build_s = time.perf_counter() - t0
        out = solve(problem, o.solver, o.time_limit_s)
        if out.status != "optimal" or x.value is None:
            return with_fallback(self, snap, state, SolveInfo(solver=o.solver, status=out.status, build_s=build_s,
                                                              compile_s=out.compile_s, solve_s=out.solve_s))
        share = np.clip(np.asarray(x.value), 0.0, 1.0)
        t1 = time.perf_counter()
        F = frame_slots(snap, self.cfg, data.link)
        a_t = round_pattern(share, data.cell, data.sat, data.cliques, F, data.beams_per_sat, data.n_cells,
                            data.rate_bits)  # [F, link of data] bool
        alpha = np.zeros((F, snap.n_links), dtype=bool)
        alpha[:, data.link] = a_t
        alpha = add_background(snap, alpha, offset=snap.index)
        relaxed = np.zeros(snap.n_links)
        relaxed[data.link] = share
        # the rounded frame's utility (objective) is at most the relaxed optimum (bound)
        info = SolveInfo(solver=o.solver, status="optimal", objective=utility(a_t.mean(axis=0), rate_mbit, weight),
                         bound=utility(share, rate_mbit, weight), build_s=build_s,
                         compile_s=out.compile_s, solve_s=out.solve_s, iterations=out.iterations,
                         rounding_s=time.perf_counter() - t1)
        return Decision(scheme=self.name, alpha=alpha, relaxed=relaxed, info=info), state
