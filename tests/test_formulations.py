"""Formulations: small problems with known optima on every suitable installed solver (cvxpy style)."""

import numpy as np
import pytest
from formulations_toys import toy_2sat_4cell
from hypothesis import given, settings
from hypothesis import strategies as st

from lmcsn_opt.formulations import illumination as il
from lmcsn_opt.formulations.rounding import round_pattern
from lmcsn_opt.solvers import installed_solvers, solve

INSTALLED = installed_solvers()


def _solve(data, objective, solver):
    reg = 1e-6 if solver == "osqp" else 0.0
    b = il.build_relaxation(data, objective, reg)
    il.set_values(b, data)
    out = solve(b.problem, solver, 30.0)
    return b, out


@pytest.mark.parametrize("solver", [s for s in il.SUITS["max_served"] if s in INSTALLED])
def test_lp_toy_max_served_hand_optimum(solver):
    # hand optimum (see formulations_toys.py): x = (0.5, 0.5, 0.5, 0, 0.5), served 5 + 7 + 0 + 2.5 = 14.5 Mbit
    data = toy_2sat_4cell()
    b, out = _solve(data, "max_served", solver)
    assert out.status == "optimal", out.status
    x = np.asarray(b.x.value)
    tol = 2e-3 if solver in ("osqp", "scs") else 1e-5
    assert il.objective_value("max_served", data, x) == pytest.approx(14.5, abs=14.5 * tol)
    assert np.allclose(x, [0.5, 0.5, 0.5, 0.0, 0.5], atol=5e-2 if solver in ("osqp", "scs") else 1e-4)


@pytest.mark.parametrize("solver", [s for s in il.SUITS["max_min"] if s in INSTALLED])
def test_lp_toy_max_min_hand_optimum(solver):
    # max-min satisfaction: the clique {1, 2} and satellite 1 leave t* = 0.5
    data = toy_2sat_4cell()
    b, out = _solve(data, "max_min", solver)
    assert out.status == "optimal", out.status
    x = np.asarray(b.x.value)
    assert il.objective_value("max_min", data, x) == pytest.approx(0.5, abs=2e-3)


@pytest.mark.parametrize("solver", [s for s in il.SUITS["proportional_fair"] if s in INSTALLED])
def test_lp_toy_pf_beats_the_max_served_point_on_its_own_objective(solver):
    data = toy_2sat_4cell()
    b, out = _solve(data, "proportional_fair", solver)
    assert out.status == "optimal", out.status
    x_pf = np.asarray(b.x.value)
    x_ms = np.array([0.5, 0.5, 0.5, 0.0, 0.5])  # the max-served optimum leaves cell 2 dark: log(1e-3)
    assert il.objective_value("proportional_fair", data, x_pf) > il.objective_value("proportional_fair", data, x_ms)
    assert il.objective_value("proportional_fair", data, x_pf) < 0.5 + np.log(5 * 8 * 4 * 5)  # below all-served


def test_exp_cone_refused_by_osqp_and_highs():
    data = toy_2sat_4cell()
    for s in ("osqp", "highs"):
        if s in INSTALLED:
            b = il.build_relaxation(data, "proportional_fair")
            il.set_values(b, data)
            out = solve(b.problem, s, 10.0)
            assert out.status.startswith("solver_error") or out.status.startswith("not_applicable"), out.status


def test_dpp_resolve_equals_fresh_build():
    # same structure, new demand: updating the parameters gives the fresh build's answer
    data = toy_2sat_4cell()
    b = il.build_relaxation(data, "max_served")
    il.set_values(b, data)
    solve(b.problem, "clarabel", 30.0)
    assert b.problem.is_dpp()
    data2 = toy_2sat_4cell(demand_mbit=(1.0, 20.0, 4.0, 0.5))
    il.set_values(b, data2)
    out1 = solve(b.problem, "clarabel", 30.0)
    v1 = il.objective_value("max_served", data2, np.asarray(b.x.value))
    fresh = il.build_relaxation(data2, "max_served")
    il.set_values(fresh, data2)
    out2 = solve(fresh.problem, "clarabel", 30.0)
    v2 = il.objective_value("max_served", data2, np.asarray(fresh.x.value))
    assert out1.status == out2.status == "optimal"
    assert v1 == pytest.approx(v2, rel=1e-6)


def test_not_installed_solver_is_recorded():
    from lmcsn_opt import solvers as common

    data = toy_2sat_4cell()
    b = il.build_relaxation(data, "max_served")
    il.set_values(b, data)
    saved = common.installed_solvers
    try:
        common.installed_solvers = lambda: ("clarabel",)
        out = common.solve(b.problem, "highs", 10.0)
    finally:
        common.installed_solvers = saved
    assert out.status == "not_installed"


def test_iteration_limit_is_not_optimal():
    data = toy_2sat_4cell()
    b = il.build_relaxation(data, "max_served")
    il.set_values(b, data)
    out = solve(b.problem, "clarabel", 30.0, max_iters=1)
    assert out.status != "optimal"


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 8), st.integers(1, 4))
def test_rounding_is_feasible_and_never_beats_the_relaxation(seed, F, B):
    data = toy_random(seed, B)
    b = il.build_relaxation(data, "max_served")
    il.set_values(b, data)
    out = solve(b.problem, "clarabel", 30.0)
    assert out.status == "optimal"
    x = np.clip(np.asarray(b.x.value), 0, 1)
    alpha = round_pattern(x, data.cell, data.sat, data.cliques, F, B, data.n_cells, data.rate_bits)
    # per slot: beam budget, one beam per cell, no two conflicting cells lit
    for f in range(F):
        lit = np.flatnonzero(alpha[f])
        assert np.bincount(data.sat[lit], minlength=data.sat.max() + 1).max(initial=0) <= B
        cells = data.cell[lit]
        assert np.unique(cells).size == cells.size
        for q in data.cliques:
            assert np.isin(cells, q).sum() <= 1
    relaxed = il.objective_value("max_served", data, x)
    rounded = il.objective_value("max_served", data, alpha.mean(axis=0))
    assert rounded <= relaxed + 1e-6 * max(1.0, abs(relaxed))


from formulations_toys import toy_random  # noqa: E402


@pytest.mark.skipif("highs" not in INSTALLED, reason="HiGHS not installed")
@settings(max_examples=15, deadline=None)
@given(st.integers(0, 10_000), st.integers(2, 4))
def test_milp_between_rounded_and_relaxed(seed, F):
    from lmcsn_opt.formulations import milp

    data = toy_random(seed, 1, n_cells=8, n_sats=3)
    b = il.build_relaxation(data, "max_served")
    il.set_values(b, data)
    assert solve(b.problem, "clarabel", 30.0).status == "optimal"
    x = np.clip(np.asarray(b.x.value), 0, 1)
    relaxed = il.objective_value("max_served", data, x)
    rounded = il.objective_value("max_served", data,
                                 round_pattern(x, data.cell, data.sat, data.cliques, F, 1, data.n_cells,
                                               data.rate_bits).mean(axis=0))
    alpha, info = milp.solve_milp(data, F, "max_served", "highs", 30.0)
    assert info.status == "optimal"
    tol = 1e-6 * max(1.0, relaxed)
    assert rounded - tol <= info.objective <= relaxed + tol


@pytest.mark.skipif("highs" not in INSTALLED, reason="HiGHS not installed")
def test_milp_toy_optimum_by_enumeration():
    # brute force over every frame of 2 slots on the toy (5 links, 2^10 patterns)
    from itertools import product

    from lmcsn_opt.formulations import milp

    data = toy_2sat_4cell()
    best = -1.0
    for bits in product([0, 1], repeat=10):
        a = np.array(bits, dtype=bool).reshape(2, 5)
        ok = True
        for f in range(2):
            lit = np.flatnonzero(a[f])
            if np.bincount(data.sat[lit], minlength=2).max(initial=0) > 1:
                ok = False
            cells = data.cell[lit]
            if np.unique(cells).size != cells.size or np.isin(cells, [1, 2]).sum() > 1:
                ok = False
        if ok:
            best = max(best, il.objective_value("max_served", data, a.mean(axis=0)))
    alpha, info = milp.solve_milp(data, 2, "max_served", "highs", 30.0)
    assert info.status == "optimal"
    assert info.objective == pytest.approx(best, abs=1e-6)
    assert best == pytest.approx(14.5, abs=1e-9)  # F = 2 realises the LP optimum (all shares are halves)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_power_maxmin_gp_matches_bisection(seed):
    # 5 beams on 2 satellites with random couplings: the DGP optimum equals the bisection/LP answer
    import scipy.sparse as sp

    from lmcsn_opt.formulations.power import bisection_maxmin, power_maxmin

    rng = np.random.default_rng(seed)
    n = 5
    s_bb = rng.uniform(5, 50, n)
    C = rng.uniform(0, 2, (n, n)) * (rng.random((n, n)) < 0.7)
    np.fill_diagonal(C, 0)
    i_fixed = rng.uniform(0, 1, n)
    sat = np.array([0, 0, 0, 1, 1])
    q, t, info = power_maxmin(s_bb, sp.csr_matrix(C), i_fixed, sat, q_max=2.0)
    assert info.status == "optimal"
    ref = bisection_maxmin(s_bb, C, i_fixed, sat, q_max=2.0)
    assert t == pytest.approx(ref, rel=1e-4)
    # the powers respect the budgets, and every beam reaches (nearly) the common SINR t
    assert np.all(q <= 2.0 + 1e-6)
    for l in (0, 1):
        assert q[sat == l].sum() <= (sat == l).sum() + 1e-6
    sinr = q * s_bb / (1 + i_fixed + C.T @ q)
    assert sinr.min() == pytest.approx(t, rel=1e-4)


def test_power_maxmin_beats_equal_power():
    import scipy.sparse as sp

    from lmcsn_opt.formulations.power import power_maxmin

    s_bb = np.array([40.0, 5.0, 20.0])
    C = np.array([[0, 3.0, 0.5], [0.2, 0, 0.1], [0.5, 1.0, 0]])
    i0 = np.zeros(3)
    q, t, info = power_maxmin(s_bb, sp.csr_matrix(C), i0, np.array([0, 0, 0]))
    equal = (s_bb / (1 + C.T @ np.ones(3))).min()
    assert info.status == "optimal" and t > equal


def test_bandwidth_pf_equals_closed_form():
    # max sum w log(s) per beam: s_i = w_i / sum_beam w (equal shares for equal weights)
    from lmcsn_opt.inbeam import closed_form_shares, pf_shares

    group = np.array([0, 0, 0, 1, 1, 2, 5, 5, 5, 5])
    s, info = pf_shares(group)
    assert info.status == "optimal"
    # exponential-cone interior point: shares to 1e-4 (Clarabel default tolerances)
    assert np.allclose(s, closed_form_shares(group), atol=1e-4)
    assert np.allclose(s[:3], 1 / 3, atol=1e-4) and np.allclose(s[6:], 0.25, atol=1e-4)
    w = np.array([1, 2, 3, 1, 1, 1, 4, 3, 2, 1], dtype=float)
    s2, _ = pf_shares(group, w)
    assert np.allclose(s2, closed_form_shares(group, w), atol=1e-4)
    assert np.allclose(s2[:3], [1 / 6, 2 / 6, 3 / 6], atol=1e-4)


def test_power_allocate_bisection_equals_gp():
    import scipy.sparse as sp

    from lmcsn_opt.formulations.power import allocate

    rng = np.random.default_rng(7)
    s_bb = rng.uniform(3, 30, 6)
    C = rng.uniform(0, 1, (6, 6))
    np.fill_diagonal(C, 0)
    sat = np.array([0, 0, 1, 1, 2, 2])
    q1, t1, st1, _ = allocate(s_bb, sp.csr_matrix(C), np.zeros(6), sat, method="gp")
    q2, t2, st2, _ = allocate(s_bb, sp.csr_matrix(C), np.zeros(6), sat, method="bisection")
    assert st1 == "gp optimal" and st2.endswith("bisection")
    assert t1 == pytest.approx(t2, rel=1e-4)
    assert (q2 * s_bb / (1 + C.T @ q2)).min() == pytest.approx(t2, rel=1e-4)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(2, 9), q_max=st.sampled_from([1.0, 1.5, 2.0, 10.0]))
def test_power_fixed_point_is_the_max_min_optimum_with_the_least_power(seed, n, q_max):
    # the normalised fixed-point iteration (Krause 2001; Tan, Chiang and Srikant 2013) against the exact
    # bisection on t with LP feasibility, and against the LP's least-total-power powers at that t (Yates 1995)
    import scipy.sparse as sp

    from lmcsn_opt.formulations.power import _feasible_q, bisection_maxmin, fixed_point_maxmin

    rng = np.random.default_rng(seed)
    s_bb = rng.uniform(1, 50, n)
    C = rng.uniform(0, 3, (n, n)) * (rng.random((n, n)) < 0.6)
    np.fill_diagonal(C, 0)
    i_fixed = rng.uniform(0, 2, n)
    sat = rng.integers(0, 3, n)
    q, t, info = fixed_point_maxmin(s_bb, sp.csr_matrix(C), i_fixed, sat, q_max)
    assert info.status == "optimal" and info.solver == "fixed_point"
    ref = bisection_maxmin(s_bb, C, i_fixed, sat, q_max, tol=1e-11)
    assert t == pytest.approx(ref, rel=1e-6)
    sinr = q * s_bb / (1 + i_fixed + C.T @ q)
    assert np.allclose(sinr, t, rtol=1e-8)  # every beam at the common SINR
    assert np.all(q <= q_max * (1 + 1e-9))
    for l in np.unique(sat):
        assert q[sat == l].sum() <= (sat == l).sum() * (1 + 1e-9)
    least = _feasible_q(ref * (1 - 1e-7), s_bb, sp.csr_matrix(C), i_fixed, sat, q_max)
    assert least is not None and np.allclose(q, least, rtol=1e-4, atol=1e-6)


def test_power_fixed_point_without_convergence_falls_back_to_bisection(monkeypatch):
    import scipy.sparse as sp

    from lmcsn_opt.formulations import power

    rng = np.random.default_rng(3)
    s_bb, C = rng.uniform(3, 30, 5), rng.uniform(0, 1, (5, 5))
    np.fill_diagonal(C, 0)
    sat = np.array([0, 0, 1, 1, 1])
    q, t, info = power.fixed_point_maxmin(s_bb, sp.csr_matrix(C), np.zeros(5), sat, max_iterations=2)
    assert info.status == "iteration_limit" and info.iterations == 2 and q is not None
    bad = power.fixed_point_maxmin(np.full(5, np.nan), sp.csr_matrix(C), np.zeros(5), sat)
    assert bad[0] is None and bad[2].status == "numerical_error"
    real = power.fixed_point_maxmin
    monkeypatch.setattr(power, "fixed_point_maxmin", lambda *a, **k: real(*a, max_iterations=2))
    q2, t2, status, _ = power.allocate(s_bb, sp.csr_matrix(C), np.zeros(5), sat, method="fixed_point")
    assert status == "fixed_point iteration_limit; bisection"
    assert t2 == pytest.approx(real(s_bb, sp.csr_matrix(C), np.zeros(5), sat)[1], rel=1e-4)
