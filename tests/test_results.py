"""The results page (lmcsn_opt.results): statistics across seeds and the solver table, by hand."""

import numpy as np
import pytest

from lmcsn_opt import results


def _rows():
    rows = []
    for seed, atc, p5 in [(1, 5.0, 0.03), (2, 5.5, 0.04), (3, 6.0, 0.02)]:
        for sch, f in [("round_robin", 1.0), ("illumination_sca_pf", 1.1)]:
            for k, stat, v in [("area_traffic_capacity", "p50", atc * f), ("user_experienced_data_rate", "p5", p5 * f)]:
                r = {"scenario": f"full_buffer__seed={seed}", "base": "full_buffer", "scheme": sch, "kpi": k,
                     "unit": "u", "p5": np.nan, "p50": np.nan, "p95": np.nan, "mean": np.nan, "n": 3,
                     "grid": {"seed": seed}}
                r[stat] = v
                rows.append(r)
    return rows


def test_across_seeds_is_the_student_t_interval_of_the_named_statistic():
    agg = results.across_seeds(_rows())
    m, lo, hi, n, unit, stat = agg[("full_buffer", "round_robin", "area_traffic_capacity")]
    assert (m, n, stat) == (pytest.approx(5.5), 3, "p50")
    half = 4.302652730 * np.std([5.0, 5.5, 6.0], ddof=1) / np.sqrt(3)  # t(0.975, 2)
    assert (lo, hi) == (pytest.approx(5.5 - half), pytest.approx(5.5 + half))
    assert agg[("full_buffer", "illumination_sca_pf", "user_experienced_data_rate")][0] == pytest.approx(0.033)


def test_solver_table_medians_and_gap():
    solves = [{"scenario": "full_buffer__seed=1", "scheme": "illumination_sca_pf", "solver": "clarabel",
               "status": "optimal", "objective": 95.0, "bound": 100.0, "compile_s": 1.0, "solve_s": s, "rounds": 4}
              for s in (10.0, 20.0, 30.0)]
    solves.append({"scenario": "full_buffer__seed=2", "scheme": "illumination_sca_pf", "solver": "clarabel",
                   "status": "solver_error: x; fallback round_robin", "objective": np.nan, "bound": np.nan,
                   "compile_s": 1.0, "solve_s": 1.0, "rounds": 1})
    solves.append({"scenario": "full_buffer__seed=1", "scheme": "round_robin", "solver": "heuristic"})
    (t,) = results.solver_table(solves)
    assert t["solves"] == 4 and t["gap_p50"] == pytest.approx(0.05) and t["solve_s"] == pytest.approx(15.0)
    assert t["statuses"] == "optimal x3; solver_error: x; fallback round_robin x1"
    md = results.results_markdown(_rows(), solves, "lmcsn run X` then `lmcsn report Y --results Z", None)
    assert "| full_buffer | illumination_sca_pf | clarabel | 4 |" in md
    assert "| Area traffic capacity (full buffer) | p50 | u | 5.5 [" in md
