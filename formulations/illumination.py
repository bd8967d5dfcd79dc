"""Beam illumination as a convex time-share relaxation (illumination_lp) and as an exact binary program
on small instances (illumination_milp).

Relaxation, over the target links l of a snapshot (x_l = share of the frame's slots in which l is lit):

    x_l in [0, 1]                                   (Variable bounds, not rows: docs/MODEL.md)
    sum_{l of satellite s} x_l <= B                 beam budget (average over the frame)
    sum_{l on cell c} x_l <= 1                      at most one serving beam per cell per slot
    sum_{l on cells of K} x_l <= 1                  interference avoidance, for every clique K of
                                                    mutually conflicting cells (closer than the
                                                    exclusion distance): triangles and lone edges
    served_c = sum_{l on c} r_l x_l                 r_l = W SE(SNR_l) T, bits if lit all the time

Objectives (demand d_c, bits; all in Mbit for conditioning):
- max_served:  maximise sum_c min(d_c, served_c)                       (LP; OSQP gets a -eps ||x||^2)
- max_min:     maximise t, t <= 1, t <= sum_{l on c} (r_l / d_c) x_l for cells with demand   (LP)
- proportional_fair: maximise sum_c log(eps + min(d_c, served_c))     (exponential cone)

The problem is built with cp.Parameter vectors for the per-snapshot numbers (r, d, r/d, masks) and
constant sparse incidence matrices, and cached by the instance's structure: a re-solve on the same
structure (other demand, another solver, the DPP test) only updates ``.value``; a new structure (the
visible links change from snapshot to snapshot) is rebuilt, and the compile time is recorded.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse as sp

from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, SolveInfo, fallback_schemes, make, register
from lmcsn_opt.solvers import installed_solvers, solve

from .common import LinkData, link_data
from .rounding import round_pattern

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from lmcsn_opt.config import Config
    from lmcsn_opt.snapshot import Snapshot

OBJECTIVES = ("max_served", "max_min", "proportional_fair")
SUITS = {  # which solvers each objective suits (exponential cone: Clarabel or SCS only)
    "max_served": ("clarabel", "highs", "osqp", "scs"),
    "max_min": ("clarabel", "highs", "osqp", "scs"),
    "proportional_fair": ("clarabel", "scs"),
    "milp": ("highs",),
}
MBIT = 1e6


def incidence(groups: np.ndarray, n_groups: int) -> sp.csr_matrix:
    """[group, member] CSR 0/1 matrix with a 1 at (groups[i], i): row g sums the members of group g."""
    n = groups.size
    return sp.csr_matrix((np.ones(n), (groups, np.arange(n))), shape=(n_groups, n))


def clique_matrix(data: LinkData) -> sp.csr_matrix:
    """[clique, link] CSR 0/1 matrix: the links on the cells of each clique of ``data.cliques`` (the rows of sum x <=
    1); no rows without cliques."""
    if not data.cliques:
        return sp.csr_matrix((0, data.n))
    members = [np.flatnonzero(np.isin(data.cell, q)) for q in data.cliques]
    rows = np.concatenate([np.full(m.size, i) for i, m in enumerate(members)])
    cols = np.concatenate(members)
    return sp.csr_matrix((np.ones(cols.size), (rows, cols)), shape=(len(members), data.n))


@dataclass
class Built:
    """A relaxation built by build_relaxation: the cvxpy problem, its share variable x [link], its parameters by
    name, the structure key it was built for, its objective and solver family."""

    problem: object
    x: object
    params: dict
    key: tuple
    objective: str
    solver_family: str  # "qp" when the OSQP regulariser is in, else "conic"


def build_relaxation(data: LinkData, objective: str, osqp_reg: float = 0.0):
    """Build the cvxpy relaxation for an instance structure; returns Built (parameters unset)."""
    import cvxpy as cp

    if objective not in OBJECTIVES:
        raise ValueError(f"unknown objective {objective!r}; allowed: {', '.join(OBJECTIVES)}")
    n, nc = data.n, data.n_cells
    x = cp.Variable(n, bounds=[0, 1], name="x")
    A_cell = incidence(data.cell, nc)
    n_sat = int(data.sat.max(initial=-1)) + 1
    cons = [incidence(data.sat, n_sat) @ x <= data.beams_per_sat, A_cell @ x <= 1]
    Q = clique_matrix(data)
    if Q.shape[0]:
        cons.append(Q @ x <= 1)
    r = cp.Parameter(n, nonneg=True, name="rate_mbit")
    d = cp.Parameter(nc, nonneg=True, name="demand_mbit")
    params = {"r": r, "d": d}
    served = A_cell @ cp.multiply(r, x)
    if objective == "max_served":
        obj = cp.sum(cp.minimum(d, served))
    elif objective == "max_min":
        w = cp.Parameter(n, nonneg=True, name="rate_over_demand")
        free = cp.Parameter(nc, nonneg=True, name="satisfied_mask")  # large for cells without demand
        t = cp.Variable(name="t")
        cons += [t <= 1, A_cell @ cp.multiply(w, x) + free >= t]
        params.update(w=w, free=free)
        obj = t
    else:
        obj = cp.sum(cp.log(1e-3 + cp.minimum(d, served)))
    if osqp_reg > 0:
        obj = obj - osqp_reg * cp.sum_squares(x)
    prob = cp.Problem(cp.Maximize(obj), cons)
    return Built(prob, x, params, data.structure_key(), objective, "qp" if osqp_reg > 0 else "conic")


def set_values(b: Built, data: LinkData) -> None:
    """Per-snapshot numbers into the parameters (Mbit); infinite demand is capped at the cell's rate."""
    d = data.demand_bits.copy()
    cell_rate = np.bincount(data.cell, weights=data.rate_bits, minlength=data.n_cells)
    d = np.where(np.isfinite(d), d, cell_rate)
    b.params["r"].value = data.rate_bits / MBIT
    b.params["d"].value = d / MBIT
    if "w" in b.params:
        dd = d[data.cell]
        b.params["w"].value = np.where(dd > 0, data.rate_bits / np.maximum(dd, 1e-9), 0.0)
        b.params["free"].value = np.where(d > 0, 0.0, 2.0)


def objective_value(objective: str, data: LinkData, x: np.ndarray) -> float:
    """The relaxation's objective (without regulariser) at shares x, in the same units (Mbit)."""
    d = data.demand_bits.copy()
    cell_rate = np.bincount(data.cell, weights=data.rate_bits, minlength=data.n_cells)
    d = np.where(np.isfinite(d), d, cell_rate) / MBIT
    served = np.bincount(data.cell, weights=data.rate_bits * x, minlength=data.n_cells) / MBIT
    if objective == "max_served":
        return float(np.minimum(d, served).sum())
    if objective == "max_min":
        on = d > 0
        return float(min(1.0, np.min(served[on] / d[on]))) if on.any() else 1.0
    return float(np.log(1e-3 + np.minimum(d, served)).sum())


@dataclass(frozen=True)
class IlluminationOptions:
    """Options of the illumination LP scheme ([scheme_options.illumination_lp]); the base of MaxMinOptions and
    PFOptions."""

    objective: str = option("max_served", "Objective of the relaxation.", choices=OBJECTIVES)
    solver: str = option("clarabel", "Solver (cvxpy): clarabel, osqp (QP form), highs, scs.",
                       choices=("clarabel", "osqp", "highs", "scs"))
    fallback: str = option("round_robin", "Baseline used when the solve fails, is inaccurate, times out or the"
                         " solver is not installed.", choices=fallback_schemes)
    time_limit_s: float = option(60.0, "Solver time limit.", "s", lo=0.0, lo_open=True)
    osqp_regularization: float = option(1e-3, "Weight eps of the -eps ||x||^2 term given to OSQP (a QP solver: the"
                                      " pure LP needs >20,000 iterations, cvxpy PR #871).", lo=0.0, hi=1e3)
    warm_start: bool = option(False, "cvxpy warm start on re-solves (it can make HiGHS slower: docs/MODEL.md,"
                              " solver facts).")


class _Relaxed:
    """Shared logic of the LP schemes."""

    def __init__(self, cfg: Config, options: IlluminationOptions):
        self.cfg, self.options = cfg, options
        self._built: Built | None = None

    def problem_for(self, data: LinkData):
        o = self.options
        reg = o.osqp_regularization if o.solver == "osqp" else 0.0
        key = (data.structure_key(), o.objective, reg)
        t0 = time.perf_counter()
        if self._built is None or (self._built.key, self._built.objective, self._reg) != key:
            self._built = build_relaxation(data, o.objective, reg)
            self._reg = reg
        build_s = time.perf_counter() - t0
        set_values(self._built, data)
        return self._built, build_s

    @staticmethod
    def suitable_solvers(options: IlluminationOptions) -> tuple[str, ...]:
        """The solvers this objective suits (`lmcsn compare`, `lmcsn solvers`)."""
        return tuple(SUITS[options.objective])

    def rounded_info(self, data: LinkData, x: np.ndarray, F: int, info: SolveInfo) -> tuple[np.ndarray, SolveInfo]:
        """The relaxation ``x`` rounded to an F-slot frame of data's links ([F, link] bool) and ``info`` with
        the rounded frame's objective (the bound stays the relaxed optimum)."""
        a_t = round_pattern(x, data.cell, data.sat, data.cliques, F, data.beams_per_sat, data.n_cells,
                            data.rate_bits)
        return a_t, dataclasses.replace(info, objective=objective_value(self.options.objective, data,
                                                                        a_t.mean(axis=0)))

    def solve_relaxed(self, data: LinkData):
        """(x or None, SolveInfo) for the relaxation of an instance."""
        o = self.options
        if o.solver not in SUITS[o.objective]:
            return None, SolveInfo(solver=o.solver, status=f"not_applicable ({o.objective})")
        if o.solver not in installed_solvers():
            return None, SolveInfo(solver=o.solver, status="not_installed")
        b, build_s = self.problem_for(data)
        out = solve(b.problem, o.solver, o.time_limit_s, warm_start=o.warm_start)
        x = None if out.status != "optimal" or b.x.value is None else np.clip(np.asarray(b.x.value), 0.0, 1.0)
        obj = objective_value(o.objective, data, x) if x is not None else float("nan")
        return x, SolveInfo(solver=o.solver, status=out.status, objective=obj, bound=obj,
                            compile_s=out.compile_s + build_s, solve_s=out.solve_s, iterations=out.iterations)


def frame_slots(snap: Snapshot, cfg: Config, links=None) -> int:
    """Frame length: the heuristics' frame (baselines.hopping.frame_length) of the association's links
    (``links``, e.g. LinkData.link, when the caller has them: the association is not solved again)."""
    from lmcsn_opt.baselines.hopping import frame_length, serving_links

    if links is None:
        serve = serving_links(snap, cfg)
        links = serve[serve >= 0]
    return frame_length(snap, links, cfg)


def with_fallback(scheme_self, snap: Snapshot, state, info: SolveInfo):
    """The fallback scheme's pattern for ``snap`` under ``scheme_self``'s name, ``info``'s status extended with
    the fallback's name (a formulation whose solve failed)."""
    base = make(scheme_self.options.fallback, scheme_self.cfg)
    dec, _ = base.decide(snap, None)
    info = dataclasses.replace(info, status=f"{info.status}; fallback {scheme_self.options.fallback}")
    return Decision(scheme=scheme_self.name, alpha=dec.alpha, info=info), state


def _decide_relaxed(self, snap: Snapshot, state):
    from lmcsn_opt.baselines.hopping import add_background

    data = link_data(snap, self.cfg)
    x, info = self.solve_relaxed(data)
    if x is None:
        return with_fallback(self, snap, state, info)
    F = frame_slots(snap, self.cfg, data.link)
    a_t, info = self.rounded_info(data, x, F, info)  # the feasible pattern's value; bound = relaxed optimum
    alpha = np.zeros((F, snap.n_links), dtype=bool)
    alpha[:, data.link] = a_t
    alpha = add_background(snap, alpha, offset=snap.index)
    relaxed = np.zeros(snap.n_links)
    relaxed[data.link] = x
    return Decision(scheme=self.name, alpha=alpha, relaxed=relaxed, info=info), state


@register("illumination_lp", IlluminationOptions, uses_cvxpy=True, base=True)
class IlluminationLP(_Relaxed):
    """Time-share relaxation of beam illumination (beam budget, one beam per cell, visibility, clique
    interference avoidance) with objective max_served, max_min or proportional_fair, solved by cvxpy,
    then rounded to a feasible per-slot pattern; the relaxed optimum is the bound."""

    decide = _decide_relaxed


@dataclass(frozen=True)
class MaxMinOptions(IlluminationOptions):
    """Options of illumination_lp_maxmin ([scheme_options.illumination_lp_maxmin]): IlluminationOptions with the
    max_min objective by default."""

    objective: str = option("max_min", "Objective of the relaxation.", choices=OBJECTIVES)


@dataclass(frozen=True)
class PFOptions(IlluminationOptions):
    """Options of illumination_lp_pf ([scheme_options.illumination_lp_pf]): IlluminationOptions with the
    proportional_fair objective by default."""

    objective: str = option("proportional_fair", "Objective of the relaxation.", choices=OBJECTIVES)


@register("illumination_lp_maxmin", MaxMinOptions, uses_cvxpy=True, base=True)
class IlluminationLPMaxMin(_Relaxed):
    """illumination_lp with the max-min demand-satisfaction objective."""

    decide = _decide_relaxed


@register("illumination_lp_pf", PFOptions, uses_cvxpy=True, base=True)
class IlluminationLPPF(_Relaxed):
    """illumination_lp with the proportional-fairness (sum log served) objective, an exponential-cone
    program (Clarabel or SCS)."""

    decide = _decide_relaxed
