"""A scenario with user-plane schemes of its own (`[scenarios.NAME.schemes] user_plane`): `lmcsn run` without
--schemes runs each scenario's list, and the manifest, tables, results page, export and resume follow it."""

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

from toys import small_paper_study

from lmcsn_opt import config, runner

ROOT = Path(__file__).resolve().parents[1]


def _study(tmp_path) -> Path:
    """studies/paper.toml over a 4 x 4 deg box (about 100 cells); ue300 adds greedy to the study's round_robin."""
    return small_paper_study(tmp_path / "own_schemes.toml",
                             '\n[scenarios.ue300.schemes]\nuser_plane = ["round_robin", "greedy"]\n')


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


def _pairs(path: Path) -> set:
    with open(path) as f:
        return {(r["scenario"], r["scheme"]) for r in csv.DictReader(f)}


def test_each_scenario_runs_its_own_schemes(tmp_path):
    study = _study(tmp_path)
    own = {"ue100": ["round_robin"], "ue300": ["round_robin", "greedy"]}
    assert runner.schemes_of(own, "ue300") == ["round_robin", "greedy"] and runner.all_schemes(own) == [
        "round_robin", "greedy"]
    jobs = runner.dask_jobs(config.load_study(study), ["ue100", "ue300"], own, {"ue100": 2, "ue300": 2}, "", False,
                            10, True, 8)
    assert sorted(tuple(j[1]) for j in jobs if j[1]) == [("greedy",), ("round_robin",), ("round_robin",)]
    r2 = _cli("run", study, "--snapshots", "2", "--out", tmp_path / "w2", "--workers", "2", "--quiet",
              "--no-figures")
    assert r2.returncode == 0, r2.stderr
    m = json.loads((tmp_path / "w2" / "manifest.json").read_text())
    assert m["schemes"] == ["round_robin", "greedy"] and m["schemes_by_scenario"] == own and m["complete"] is True
    assert not (tmp_path / "w2" / "records" / "ue100" / "greedy").exists()
    assert len(list((tmp_path / "w2" / "records" / "ue300" / "greedy").glob("*.npz"))) == 2
    up = {("ue100", "round_robin"), ("ue300", "round_robin"), ("ue300", "greedy")}
    cp = {(s, x) for s in own for x in ("nearest", "ssb_plan_nearest")}
    assert _pairs(tmp_path / "w2" / "kpis.csv") == up | cp
    # greedy's last record lost, resumed in one process (pipeline.run_local): the same table; resumed with another
    # scheme list: refused in one line
    shutil.copytree(tmp_path / "w2", tmp_path / "w1")
    (tmp_path / "w1" / "records" / "ue300" / "greedy" / "00001.npz").unlink()
    rr = _cli("run", study, "--snapshots", "2", "--out", tmp_path / "w1", "--workers", "1", "--quiet", "--resume",
              "--no-figures")
    assert rr.returncode == 0, rr.stderr
    assert (tmp_path / "w1" / "records" / "ue300" / "greedy" / "00001.npz").exists()
    assert not (tmp_path / "w1" / "records" / "ue100" / "greedy").exists()
    assert (tmp_path / "w1" / "kpis.csv").read_bytes() == (tmp_path / "w2" / "kpis.csv").read_bytes()
    bad = _cli("run", study, "--snapshots", "2", "--out", tmp_path / "w1", "--quiet", "--resume", "--schemes",
               "round_robin,greedy")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "schemes" in bad.stderr
    # the results page: each scenario's table has its own schemes, and its command no --schemes
    page = tmp_path / "RESULTS.md"
    rep = _cli("report", tmp_path / "w1", "--results", page, "--quiet", "--no-figures")
    assert rep.returncode == 0, rep.stderr
    text = page.read_text()
    assert f"lmcsn run {study} --snapshots 2 --out {tmp_path / 'w1'}`" in text
    heads = [x for x in text.splitlines() if x.startswith("| KPI |")]
    assert "greedy" not in heads[0] and "greedy" in heads[1]
    # the export's per-cell rows: only where the scheme ran
    ex = _cli("export", tmp_path / "w1", "--out", tmp_path / "export", "--quiet")
    assert ex.returncode == 0, ex.stderr
    assert _pairs(tmp_path / "export" / "cells.csv") == up
