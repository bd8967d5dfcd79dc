"""Hardening of `lmcsn run` (issue 14), as real processes: run directories are never silently replaced,
bad outputs and impossible areas end with one line and exit 2, a snapshot without any satellite over
the area runs, real SIGINT / SIGTERM stop every child within 2 s and leave a resumable store, and the
help text documents every option."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from test_cli import assert_one_line_error, run, study_copy

from lmcsn_opt import kpi
from lmcsn_opt.cli import build_parser
from lmcsn_opt.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "studies" / "paper.toml"
SMALL = ROOT / "tests" / "small_paper.toml"  # the reference study on a 6 x 6 deg part of its area
POLAR = (("lat_min_deg = 25.0", "lat_min_deg = 85.0"), ("lat_max_deg = 45.0", "lat_max_deg = 88.0"),
         ("lon_min_deg = 90.0", "lon_min_deg = 0.0"), ("lon_max_deg = 110.0", "lon_max_deg = 40.0"))


def small_run(study, out, *extra):
    return run("run", str(study), "--scenario", "ue100", "--snapshots", "1", "--schemes", "round_robin",
               "--out", str(out), "--quiet", "--no-figures", *extra)


def kpi_table(out: Path) -> dict:
    with open(out / "kpis.csv") as f:
        return {(r["scenario"], r["scheme"], r["kpi"]): r for r in csv.DictReader(f)}


# ----------------------------------------------------------------------------- run directories


def test_out_is_an_existing_file(tmp_path):
    f = tmp_path / "taken"
    f.write_text("mine")
    assert_one_line_error(small_run(PAPER, f), "--out", "existing file")
    assert f.read_text() == "mine"


def test_out_is_not_writable(tmp_path):
    # /proc refuses new entries even to root (a chmod-ed directory does not stop root)
    assert_one_line_error(small_run(PAPER, "/proc/lmcsn_no_such_dir"), "--out", "writable directory")


@pytest.fixture(scope="module")
def polar_run(tmp_path_factory):
    """A run over 85-88 N, where no satellite of the 55 deg shell is ever visible, with 2 workers."""
    d = tmp_path_factory.mktemp("polar")
    study = study_copy(d, *POLAR, name="polar.toml")
    out = d / "run"
    proc = run("run", str(study), "--scenario", "ue100", "--snapshots", "2", "--schemes", "round_robin,greedy",
               "--workers", "2", "--out", str(out), "--quiet", "--no-figures")
    return study, out, proc


def test_another_studys_run_is_refused_then_overwritten(polar_run, tmp_path):
    study, out, proc = polar_run
    assert proc.returncode == 0, proc.stderr
    before = (out / "manifest.json").read_text()
    assert_one_line_error(small_run(PAPER, out), "--out", "polar.toml", "--overwrite")
    assert (out / "manifest.json").read_text() == before  # untouched
    # a copy of the polar run, so the module fixture stays intact for the other tests
    other = tmp_path / "copy"
    subprocess.run(["cp", "-r", str(out), str(other)], check=True)
    proc = small_run(SMALL, other, "--overwrite")
    assert proc.returncode == 0, proc.stderr
    m = json.loads((other / "manifest.json").read_text())
    assert m["complete"] and m["study_file"] == str(SMALL)
    assert not (other / "records" / "ue100" / "greedy").exists()  # nothing of the old run is left
    assert_one_line_error(small_run(PAPER, other, "--overwrite", "--resume"), "--overwrite", "--resume")


def test_directory_with_other_files_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    assert_one_line_error(small_run(PAPER, tmp_path), "--out", "no manifest.json")
    assert (tmp_path / "notes.txt").read_text() == "keep me"


def test_same_study_without_resume_refuses_a_complete_run_and_restarts_an_incomplete_one(polar_run, tmp_path):
    study, out, _ = polar_run
    d = tmp_path / "again"
    subprocess.run(["cp", "-r", str(out), str(d)], check=True)
    before = (d / "kpis.csv").read_bytes()
    assert_one_line_error(small_run(study, d), "--out", "holds a complete run of this study", "--overwrite")
    assert (d / "kpis.csv").read_bytes() == before  # nothing of it touched
    m = json.loads((d / "manifest.json").read_text())
    (d / "manifest.json").write_text(json.dumps(dict(m, complete=False)))  # as a run stopped before its end
    proc = small_run(study, d)
    assert proc.returncode == 0, proc.stderr
    assert "holds an incomplete run of this study" in proc.stderr and "starting afresh" in proc.stderr


# ----------------------------------------------------------------------------- areas


def test_area_without_cells_in_run_is_one_line(tmp_path):
    p = study_copy(tmp_path, ("lat_max_deg = 45.0", "lat_max_deg = 25.01"),
                   ("lon_max_deg = 110.0", "lon_max_deg = 90.01"))
    proc = small_run(p, tmp_path / "run", "--workers", "2")
    assert_one_line_error(proc, "area", "H3 cell")
    assert not (tmp_path / "run").exists()  # refused before anything was written


def test_more_hotspots_than_cells_is_one_line(tmp_path):
    p = study_copy(tmp_path, ("n_hotspots = 10", "n_hotspots = 100000"))
    assert_one_line_error(small_run(p, tmp_path / "run"), "cells.n_hotspots", "100000", "2349 service cells")


def test_no_satellite_over_the_area_runs_and_reports_unserved_demand(polar_run):
    _, out, proc = polar_run
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    t = kpi_table(out)
    for scheme in ("round_robin", "greedy"):
        assert float(t[("ue100", scheme, "n_asset_coverage")]["p95"]) == 0
        assert float(t[("ue100", scheme, "service_availability")]["p95"]) == 0
        assert float(t[("ue100", scheme, "area_traffic_capacity")]["p95"]) == 0
        recs = [RunDir(out).read_record("ue100", scheme, k, kpi.SnapshotRecord)[0] for k in (0, 1)]
        assert all(r.n_asset.max() == 0 and np.all(r.cell_offered_bps == 0) for r in recs)
        required = np.concatenate([r.cell_required_bps for r in recs])
        assert required.sum() > 0  # the UEs still ask
        # unmet capacity is the whole demand: its mean over cells and snapshots equals the required rate's
        assert float(t[("ue100", scheme, "unmet_capacity")]["mean"]) == pytest.approx(required.mean() / 1e6,
                                                                                      rel=2e-5)  # kpis.csv: 6 digits
    assert json.loads((out / "manifest.json").read_text())["complete"]


# ----------------------------------------------------------------------------- signals


def _children(pid: int) -> list[int]:
    out = []
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                fields = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(d))
    return out


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


# the reference study's 6 x 6 deg part over 40 snapshots: long enough (about 5 s here) to be stopped midway
RUN40 = ("--scenario", "ue100", "--snapshots", "40", "--schemes", "round_robin,greedy", "--workers", "2", "--quiet",
         "--no-figures")


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "run"
    proc = run("run", str(SMALL), *RUN40, "--out", str(out))
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signal_stops_every_child_and_leaves_a_resumable_run(tmp_path, clean_run, sig, code):
    out = tmp_path / "run"
    p = subprocess.Popen([sys.executable, "-m", "lmcsn_opt.cli", "run", str(SMALL), *RUN40, "--out", str(out)],
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    t0 = time.monotonic()
    kids: list = []
    while len(kids) < 3 and p.poll() is None and time.monotonic() - t0 < 120:  # producer and consumers at work
        time.sleep(0.1)
        kids = _children(p.pid)
    time.sleep(1.0)
    kids = _children(p.pid)
    assert len(kids) >= 3, kids
    t = time.monotonic()
    p.send_signal(sig)
    _, err = p.communicate(timeout=30)
    assert time.monotonic() - t < 2.0
    assert p.returncode == code, err
    while [k for k in kids if _alive(k)] and time.monotonic() - t < 2.0:  # e.g. the resource tracker, on EOF
        time.sleep(0.05)
    left = [k for k in kids if _alive(k)]
    assert not left, [Path(f"/proc/{k}/cmdline").read_bytes()[:200] for k in left]  # no orphans, 2 s after the signal
    assert "Traceback" not in err and err.count("\n") == 1 and "--resume" in err, err
    m = json.loads((out / "manifest.json").read_text())
    assert m["complete"] is False and m["interrupted"] == sig.name
    proc = run("run", str(SMALL), *RUN40, "--out", str(out), "--resume")
    assert proc.returncode == 0, proc.stderr
    assert kpi_table(out) == kpi_table(clean_run)  # the resumed run is the uninterrupted one
    assert not list(out.rglob(".*.tmp"))


# ----------------------------------------------------------------------------- help


def test_version():
    from lmcsn_opt import __version__

    proc = run("--version")
    assert proc.returncode == 0 and proc.stdout.strip() == f"lmcsn {__version__}"


def test_every_option_has_help_with_its_default_and_every_command_an_example():
    import argparse

    parser = build_parser()
    subs = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(subs.choices) >= {"geometry", "link-budget", "run", "report", "compare", "calibrate", "validate",
                                 "solvers"}
    for name, sp in subs.choices.items():
        assert sp.epilog and f"lmcsn {name}" in sp.epilog, name  # a worked example
        for a in sp._actions:
            if isinstance(a, argparse._HelpAction):
                continue
            assert a.help, (name, a.dest)
            if a.option_strings:
                assert "default" in a.help, (name, a.option_strings)
    proc = run("run", "--help")
    assert proc.returncode == 0 and "examples:" in proc.stdout and "--overwrite" in proc.stdout


# ----------------------------------------------------------------------------- memory


@pytest.mark.parametrize("replacements, key", [
    ((("planes = 60", "planes = 1000"), ("sats_per_plane = 30", "sats_per_plane = 1000")),
     "constellation.planes x constellation.sats_per_plane"),
    ((("[scenarios.ue100.traffic]\nue_per_cell = 100", "[scenarios.ue100.traffic]\nue_per_cell = 100000000"),),
     "traffic.ue_per_cell"),
])
def test_huge_study_is_refused_before_allocation(tmp_path, replacements, key):
    p = study_copy(tmp_path, *replacements)
    t = time.monotonic()
    assert_one_line_error(small_run(p, tmp_path / "run"), key, "GB", "--max-memory-gb")
    assert time.monotonic() - t < 30 and not (tmp_path / "run").exists()


def test_max_memory_gb_below_the_estimate_is_refused(tmp_path):
    assert_one_line_error(small_run(PAPER, tmp_path / "run", "--max-memory-gb", "0.05"), "GB", "--max-memory-gb 0.05")
