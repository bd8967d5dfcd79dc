"""The first-order solver of the MM surrogate (formulations/surrogate_solver.py) against the cvxpy/Clarabel
reference on toys: the same optimum (1e-4 relative), feasible points, a monotone objective, and every failure
path recorded with its status; the warm start of illumination_sca_pf (formulations/sca.py, warm_start)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_sca import grouped_instance, pair, random_instance

from lmcsn_opt import solvers
from lmcsn_opt.formulations import sca
from lmcsn_opt.formulations import surrogate_solver as ss

pytestmark = pytest.mark.skipif("clarabel" not in solvers.installed_solvers(), reason="Clarabel not installed")


def toy(kind: str, seed: int):
    return {"single": lambda: random_instance(seed), "demand": lambda: random_instance(seed, demand=True),
            "grouped": lambda: grouped_instance(seed),
            "grouped_demand": lambda: grouped_instance(seed, demand=True)}[kind]()


def round_data(inst, alpha=1.0, delta=0.01, K=3):
    x0 = np.maximum(sca.spread_start(inst, sca.best_start(inst, K, delta, alpha), 0.2), 1e-6)
    w, ratio = (None, None) if alpha >= 1.0 else sca.fair_weights(inst, x0, alpha)
    strong, weak = sca.split_coupling(inst, 0.0)
    return x0, strong, weak, w, ratio


def check_feasible(inst, x, tol=1e-9):
    assert np.all(x >= 0) and np.all(x <= 1 + tol)
    n_sat = int(inst.sat.max()) + 1
    for k in range(x.shape[1]):
        assert np.bincount(inst.sat, weights=x[:, k], minlength=n_sat).max() <= inst.beams_per_sat + tol
        assert inst.per_cell(x[:, k]).max() <= 1 + tol
    assert np.all(x[inst.weight[inst.groups] <= 0] == 0)  # cells without UEs stay dark


@pytest.mark.parametrize("kind", ["single", "demand", "grouped", "grouped_demand"])
@pytest.mark.parametrize("alpha", [1.0, 0.5])
@pytest.mark.parametrize("seed", range(4))
def test_first_order_reaches_the_cvxpy_optimum_of_the_surrogate(kind, alpha, seed):
    inst = toy(kind, seed)
    x0, strong, weak, w, ratio = round_data(inst, alpha)
    prob, xv, _, _ = sca.surrogate(inst, x0, strong, weak, tie_break=0.01, weight=w, tie_ratio=ratio)
    ref = solvers.solve(prob, "clarabel", 30.0, settings=sca.SOLVER_SETTINGS).status
    assert ref in ("optimal", "optimal_inaccurate")
    sd = sca.surrogate_data(inst, x0, weak, tie_break=0.01, weight=w, tie_ratio=ratio)
    terms = sca.first_order_terms(inst, sd, strong)
    out = ss.solve_first_order(terms, max_iterations=2000)
    assert out.status in ("optimal", "iteration_limit")  # slow linear convergence on some grouped toys: the value holds
    # the program's objective at Clarabel's point, by this module's evaluation, is cvxpy's value (one program)
    prog = ss.Program(terms)
    assert prog.value(np.maximum(xv.value[terms.links], 1e-300), 1e-9) == pytest.approx(prob.value, rel=1e-7, abs=1e-7)
    tol = 1e-4 * abs(prob.value)
    assert out.objective >= prob.value - tol  # never below the reference's optimum
    if ref == "optimal":  # and no higher than an optimum can be
        assert out.objective <= prob.value + tol
    x = np.zeros_like(x0)
    x[terms.links] = out.x
    check_feasible(inst, x)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), grouped=st.booleans(), demand=st.booleans(), alpha=st.sampled_from([1.0, 0.5]))
def test_first_order_objective_never_decreases_and_its_points_are_feasible(seed, grouped, demand, alpha):
    inst = grouped_instance(seed, demand=demand) if grouped else random_instance(seed, demand=demand)
    if not (inst.weight > 0).any():
        return
    x0, strong, weak, w, ratio = round_data(inst, alpha)
    terms = sca.first_order_terms(inst, sca.surrogate_data(inst, x0, weak, tie_break=0.01, weight=w, tie_ratio=ratio),
                                  strong)
    out = ss.solve_first_order(terms, max_iterations=300)
    h = np.array(out.history)
    assert np.all(np.diff(h) >= -1e-12 * np.maximum(np.abs(h[1:]), 1.0))
    x = np.zeros_like(x0)
    x[terms.links] = out.x
    check_feasible(inst, x)


def test_the_iteration_cap_and_a_non_finite_value_are_statuses():
    inst = random_instance(0)
    x0, strong, weak, _, _ = round_data(inst)
    terms = sca.first_order_terms(inst, sca.surrogate_data(inst, x0, weak), strong)
    capped = ss.solve_first_order(terms, max_iterations=1)
    assert capped.status == "iteration_limit" and capped.iterations == 1 and capped.x is not None
    timed = ss.solve_first_order(terms, time_limit_s=0.0)
    assert timed.status == "time_limit" and timed.x is not None
    bad = ss.solve_first_order(dataclass_replace(terms, snr=np.full(terms.snr.size, np.nan)))
    assert bad.status == "numerical_error" and bad.x is None


def dataclass_replace(obj, **kw):
    import dataclasses

    return dataclasses.replace(obj, **kw)


def test_solve_sca_with_the_first_order_solver_ends_where_clarabel_does():
    # whole MM runs (each round's surrogate to its optimum) from the same start, on the hand pair and on toys
    res = sca.solve_sca(pair(), K=2, solver="first_order", max_rounds=20, tolerance=1e-6, max_iterations=2000)
    assert res.phi == pytest.approx(2 * np.log(2.0), abs=1e-3)
    for seed in range(3):
        inst = grouped_instance(seed)
        a = sca.solve_sca(inst, K=3, solver="first_order", max_rounds=6, tolerance=0.0, coupling_floor=0.0,
                          max_iterations=2000, alpha=0.5)
        b = sca.solve_sca(inst, K=3, solver="clarabel", max_rounds=6, tolerance=0.0, coupling_floor=0.0, alpha=0.5)
        assert a.rounds == b.rounds == 6
        assert a.phi == pytest.approx(b.phi, rel=1e-4)


def test_a_failed_first_order_round_is_retried_and_without_a_retry_returns_no_point(monkeypatch):
    inst = random_instance(1)
    monkeypatch.setattr(sca, "solve_first_order",
                        lambda t, **kw: ss.FirstOrderOutcome("numerical_error", None, np.nan, 3, 0.0, []))
    res = sca.solve_sca(inst, K=3, solver="first_order", max_rounds=3, retry_solver=None)
    assert res.x is None and res.status == "numerical_error" and res.stop == "solver"
    res = sca.solve_sca(inst, K=3, solver="first_order", max_rounds=3, retry_solver="clarabel")
    assert res.x is not None and "first_order numerical_error, retried with clarabel: optimal" in res.status


def test_an_inexact_round_is_kept_only_when_it_raises_the_objective():
    inst = grouped_instance(2)
    res = sca.solve_sca(inst, K=3, solver="first_order", max_rounds=5, tolerance=0.0, max_iterations=2)
    assert res.status.startswith("optimal;") and "iteration_limit, verified" in res.status
    assert np.all(np.diff([res.phi_start] + res.history) >= -1e-9)


def test_warm_start_maps_shares_by_cell_and_satellite_and_releases_cells_whose_satellite_left():
    inst = random_instance(4)  # 8 cells on 2 satellites, one link each
    cold = sca.start_point(inst, 3)
    cell = np.arange(8)
    sat_id = np.array([10, 11] * 4)
    prev_x = np.full((8, 3), 0.25)
    prev_x[0] = [0.9, 0.05, 0.05]
    # the previous snapshot: cells 0-5 on the same satellites, cells 6 and 7 on a satellite that has left
    prev = sca.ScaState(cell=cell, sat_id=np.where(cell < 6, sat_id, 99), x=prev_x)
    x, carried = sca.warm_start(inst, cell, sat_id, prev, 3, cold)
    assert carried == 6
    want = np.vstack([prev_x[:6], cold[6:]])
    assert np.allclose(x, sca.feasible(inst, want))
    assert sca.warm_start(inst, cell, sat_id, None, 3, cold) == (None, 0)
    assert sca.warm_start(inst, cell, sat_id, sca.ScaState(cell, sat_id, prev_x[:, :2]), 3, cold) == (None, 0)
    # a cell whose carried shares are under half its cold start's starts cold
    weak = sca.ScaState(cell=cell, sat_id=sat_id, x=np.where(cell[:, None] == 3, 0.01, prev_x))
    x, _ = sca.warm_start(inst, cell, sat_id, weak, 3, cold)
    assert np.allclose(x[3], sca.feasible(inst, np.vstack([prev_x[:3], cold[3:4], prev_x[4:]]))[3])
