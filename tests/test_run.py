"""`lmcsn run` end to end on the paper study (on a part of its area): every KPI row present and finite, reproducible."""

import csv
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from lmcsn_opt.kpi import CP_KPI_IDS, KPI_IDS

ROOT = Path(__file__).resolve().parents[1]


def _run(out, *extra):  # the reference study on a 6 x 6 deg part of its area (tests/small_paper.toml)
    return subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(ROOT / "tests" / "small_paper.toml"),
                           "--scenario", "ue100", "--snapshots", "3", "--out", str(out), "--quiet", *extra],
                          capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    a, b = tmp_path_factory.mktemp("a"), tmp_path_factory.mktemp("b")
    ra = _run(a, "--schemes", "round_robin,greedy")
    rb = _run(b, "--schemes", "round_robin,greedy", "--no-figures")  # compared by its tables
    return a, b, ra, rb


def test_every_kpi_row_present_and_finite(two_runs):
    a, b, ra, rb = two_runs
    assert ra.returncode == 0, ra.stderr
    with open(a / "kpis.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == ["scenario", "scheme", "kpi", "unit", "p5", "p50", "p95", "mean", "n", "ci_low",
                                    "ci_high"]
    for sch in ("round_robin", "greedy"):
        got = [r for r in rows if r["scheme"] == sch]
        assert [r["kpi"] for r in got] == list(KPI_IDS)
        for r in got:
            vals = [float(r[k]) for k in ("p5", "p50", "p95", "mean")]
            assert np.all(np.isfinite(vals)), r
            assert vals[0] <= vals[1] <= vals[2]
            assert int(r["n"]) > 0
    for sch in ("nearest", "ssb_plan_nearest"):  # control-plane schemes of the study
        got = [r for r in rows if r["scheme"] == sch]
        assert [r["kpi"] for r in got] == list(CP_KPI_IDS)
        for r in got:
            assert np.all(np.isfinite([float(r[k]) for k in ("p5", "p50", "p95", "mean")])), r
            assert int(r["n"]) > 0
    m = json.loads((a / "manifest.json").read_text())
    assert m["complete"] is True and m["snapshots_done"] == {"ue100": 3}
    assert len(m["study_sha256"]) == 64 and m["seed"] == 20241212
    assert m["versions"]["numpy"] and m["versions"]["cvxpy"]
    for f in ("kpis.md", "kpis.tex", "figures/cdf_ue_rate_ue100.png",
              "figures/map_service_availability_ue100_round_robin.png",
              "figures/map_unmet_capacity_ue100_greedy.png", "figures/required_vs_offered_ue100_round_robin.png",
              "figures/cdf_access_capacity.png", "figures/cdf_access_capacity_ue100.png",
              "figures/cdf_interruption_ue100.png", "figures/map_access_success_ue100_nearest.png",
              "figures/map_handover_failure_ue100_ssb_plan_nearest.png"):
        assert (a / f).stat().st_size > 0, f
    page = (a / "summary.html").read_text()
    assert page.count("data:image/png;base64,") >= 10 and "Access capacity" in page
    tex = (a / "kpis.tex").read_text()
    assert r"\toprule" in tex and r"\bottomrule" in tex and "5\\%" in tex


def test_same_seed_same_kpis(two_runs):
    a, b, ra, rb = two_runs
    assert rb.returncode == 0, rb.stderr
    assert (a / "kpis.csv").read_bytes() == (b / "kpis.csv").read_bytes()


def test_unknown_scheme_is_a_clear_error(tmp_path):
    r = _run(tmp_path, "--schemes", "round_robin,telepathy")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [r.stderr.strip()]
    assert "--schemes" in r.stderr and "telepathy" in r.stderr and "round_robin" in r.stderr
    assert "Traceback" not in r.stderr


def test_compare_writes_solver_tables(tmp_path):
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "compare", str(ROOT / "studies" / "paper.toml"),
                        "--scenario", "ue100", "--snapshots", "1", "--formulations",
                        "illumination_lp,illumination_lp_pf", "--solvers", "clarabel,osqp", "--out", str(tmp_path),
                        "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "solvers.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys()) == ["scenario", "formulation", "solver", "snapshot", "status", "objective", "bound",
                                    "gap", "compile_s", "solve_s", "iterations"]
    got = {(x["formulation"], x["solver"]): x for x in rows}
    assert got[("illumination_lp", "clarabel")]["status"] == "optimal"
    assert 0 <= float(got[("illumination_lp", "clarabel")]["gap"]) < 0.2
    assert got[("illumination_lp_pf", "osqp")]["status"] == "not_applicable"  # exponential cone
    assert (float(got[("illumination_lp", "clarabel")]["objective"])
            <= float(got[("illumination_lp", "clarabel")]["bound"]))
    assert "success" in (tmp_path / "solvers.md").read_text() and r"\toprule" in (tmp_path / "solvers.tex").read_text()
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is True


def test_solvers_lists_installed_solvers():
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "solvers"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0
    assert "clarabel" in r.stdout and "illumination_lp_pf" in r.stdout
