"""Exact binary beam illumination on small instances (illumination_milp), HiGHS through cvxpy.

alpha[f, l] in {0, 1} over an F-slot frame; per slot: beam budget per satellite, one beam per cell,
one lit cell per conflict clique; x_l = sum_f alpha[f, l] / F enters the same objective as the
relaxation. Its optimum lies between the rounded relaxation (a feasible point of it) and the
relaxed optimum (a relaxation of it), which is what it is for: measuring the true gap of
relaxation plus rounding.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, SolveInfo, fallback_schemes, make, register
from lmcsn_opt.solvers import installed_solvers, solve

from .common import LinkData, link_data
from .illumination import (
    MBIT,
    SUITS,
    IlluminationLP,
    IlluminationOptions,
    clique_matrix,
    frame_slots,
    incidence,
    objective_value,
)

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from lmcsn_opt.config import Config
    from lmcsn_opt.snapshot import Snapshot


def build_milp(data: LinkData, F: int, objective: str = "max_served"):
    """cvxpy MILP for an instance and frame length; returns (problem, alpha variable)."""
    import cvxpy as cp

    n, nc = data.n, data.n_cells
    a = cp.Variable((F, n), boolean=True, name="alpha")
    A_cell = incidence(data.cell, nc)
    n_sat = int(data.sat.max(initial=-1)) + 1
    S = incidence(data.sat, n_sat)
    cons = [S @ a.T <= data.beams_per_sat, A_cell @ a.T <= 1]
    Q = clique_matrix(data)
    if Q.shape[0]:
        cons.append(Q @ a.T <= 1)
    x = cp.sum(a, axis=0) / F
    d = data.demand_bits.copy()
    cell_rate = np.bincount(data.cell, weights=data.rate_bits, minlength=nc)
    d = np.where(np.isfinite(d), d, cell_rate) / MBIT
    r = data.rate_bits / MBIT
    served = A_cell @ cp.multiply(r, x)
    if objective == "max_served":
        obj = cp.sum(cp.minimum(d, served))
    elif objective == "max_min":
        t = cp.Variable()
        on = np.flatnonzero(d > 0)
        w = np.where(d[data.cell] > 0, r / np.maximum(d[data.cell], 1e-12), 0.0)
        cons += [t <= 1]
        if on.size:
            cons.append((A_cell @ cp.multiply(w, x))[on] >= t)
        obj = t
    else:
        raise ValueError(f"illumination_milp takes objective max_served or max_min, not {objective!r}")
    return cp.Problem(cp.Maximize(obj), cons), a


def sub_instance(data: LinkData, n_cells: int, centre: int | None = None) -> LinkData:
    """A small, spatially compact instance: the n_cells cells closest (in index of a breadth-first walk
    over the conflict cliques from ``centre``) and their links; cliques restricted to those cells."""
    adj = [set() for _ in range(data.n_cells)]
    for q in data.cliques:
        for i in q:
            adj[i].update(int(j) for j in q if j != i)
    has_link = np.zeros(data.n_cells, dtype=bool)
    has_link[data.cell] = True
    start = int(np.flatnonzero(has_link)[len(np.flatnonzero(has_link)) // 2]) if centre is None else centre
    order, seen, frontier = [], {start}, [start]
    while frontier and len(order) < n_cells:
        nxt = []
        for c in frontier:
            if has_link[c]:
                order.append(c)
            for j in sorted(adj[c]):
                if j not in seen:
                    seen.add(j)
                    nxt.append(j)
        frontier = nxt
    keep = np.array(sorted(order[:n_cells]))
    new_id = -np.ones(data.n_cells, dtype=np.int64)
    new_id[keep] = np.arange(keep.size)
    li = np.flatnonzero(new_id[data.cell] >= 0)
    sats = np.unique(data.sat[li])
    new_sat = -np.ones(int(data.sat.max()) + 1, dtype=np.int64)
    new_sat[sats] = np.arange(sats.size)
    cliques = tuple(new_id[q][new_id[q] >= 0] for q in data.cliques)
    cliques = tuple(q for q in cliques if q.size >= 2)
    return LinkData(link=data.link[li], cell=new_id[data.cell[li]], sat=new_sat[data.sat[li]],
                    rate_bits=data.rate_bits[li], demand_bits=data.demand_bits[keep], cliques=cliques,
                    beams_per_sat=data.beams_per_sat, n_cells=int(keep.size))


@dataclass(frozen=True)
class MilpOptions:
    """Options of the exact binary scheme ([scheme_options.illumination_milp])."""

    objective: str = option("max_served", "Objective (as illumination_lp).", choices=("max_served", "max_min"))
    solver: str = option("highs", "MILP solver through cvxpy.", choices=("highs",))
    time_limit_s: float = option(60.0, "Solver time limit.", "s", lo=0.0, lo_open=True)
    max_binaries: int = option(20000, "Largest instance (slots x links) attempted; larger ones fall back.", lo=1)
    fallback: str = option("round_robin", "Baseline when the MILP is too large, fails or times out.",
                         choices=fallback_schemes)


def solve_milp(data: LinkData, F: int, objective: str, solver: str, time_limit_s: float):
    """(alpha [F, n] or None, SolveInfo) of the MILP; bound = HiGHS's dual bound when it reports one."""
    if solver not in installed_solvers():
        return None, SolveInfo(solver=solver, status="not_installed")
    prob, a = build_milp(data, F, objective)
    out = solve(prob, solver, time_limit_s)
    if out.status != "optimal" or a.value is None:
        return None, SolveInfo(solver=solver, status=out.status, compile_s=out.compile_s, solve_s=out.solve_s,
                               iterations=out.iterations)
    alpha = np.asarray(a.value) > 0.5
    obj = objective_value(objective, data, alpha.mean(axis=0))
    extra = getattr(prob.solver_stats, "extra_stats", None)
    bound = obj
    if isinstance(extra, dict) and "mip_dual_bound" in extra:
        bound = float(extra["mip_dual_bound"])
    return alpha, SolveInfo(solver=solver, status="optimal", objective=obj, bound=bound, compile_s=out.compile_s,
                            solve_s=out.solve_s, iterations=out.iterations)


@register("illumination_milp", MilpOptions, uses_cvxpy=True)
class IlluminationMILP:
    """Exact binary beam illumination of the snapshot's target links over the frame (HiGHS); only for
    small instances (max_binaries), otherwise the named fallback."""

    def __init__(self, cfg: Config, options: MilpOptions):
        self.cfg, self.options = cfg, options

    @staticmethod
    def compare_rows(cfg: Config, snap: Snapshot, solvers, cache: dict,
                     sub_cells: int = 150) -> list[tuple[str, str, SolveInfo]]:
        """`lmcsn compare` rows of one snapshot: on a compact sub-instance of ``sub_cells`` cells, the MILP on
        each solver (objective = its optimum, bound = the relaxation of the same sub-instance, so the gap is
        the true integrality gap there), and as formulation ``illumination_lp@sub`` the relaxation rounded to
        a frame on the same sub-instance (Clarabel). ``cache`` persists across the snapshots."""
        data = link_data(snap, cfg)
        F = frame_slots(snap, cfg, data.link)
        sub = sub_instance(data, sub_cells)
        relax = cache.setdefault("relaxation", IlluminationLP(cfg, IlluminationOptions(solver="clarabel")))
        x, linfo = relax.solve_relaxed(sub)
        rows = []
        if x is not None:
            rows.append(("illumination_lp@sub", "clarabel", relax.rounded_info(sub, x, F, linfo)[1]))
        for s in solvers:
            if s not in SUITS["milp"]:
                rows.append(("illumination_milp", s, SolveInfo(solver=s, status="not_applicable")))
                continue
            _, info = solve_milp(sub, F, "max_served", s, 120.0)
            if x is not None:
                info = dataclasses.replace(info, bound=linfo.bound)
            rows.append(("illumination_milp", s, info))
        return rows

    def decide(self, snap: Snapshot, state):
        """The MILP's frame of the snapshot's serving links: alpha [slot, link] over frame_slots slots, background
        beams included; the fallback's pattern, status extended with "; fallback NAME", when slots x links exceeds
        max_binaries or the solve fails. ``state`` is not used and is returned as given."""
        from lmcsn_opt.baselines.hopping import add_background

        o = self.options
        data = link_data(snap, self.cfg)
        F = frame_slots(snap, self.cfg, data.link)
        if F * data.n > o.max_binaries:
            alpha_t, info = None, SolveInfo(solver=o.solver, status=f"too_large ({F * data.n} binaries)")
        else:
            alpha_t, info = solve_milp(data, F, o.objective, o.solver, o.time_limit_s)
        if alpha_t is None:
            dec, _ = make(o.fallback, self.cfg).decide(snap, None)
            return Decision(scheme=self.name, alpha=dec.alpha,
                            info=dataclasses.replace(info, status=f"{info.status}; fallback {o.fallback}")), state
        alpha = np.zeros((F, snap.n_links), dtype=bool)
        alpha[:, data.link] = alpha_t
        return Decision(scheme=self.name, alpha=add_background(snap, alpha, offset=snap.index), info=info), state
