"""Run store: kill and resume, corrupt records, workers, changed study, report from the store."""

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from lmcsn_opt import pipeline
from lmcsn_opt.rundir import RunDir

ROOT = Path(__file__).resolve().parents[1]
# the reference study on a 6 x 6 deg part of its area, without figures: what is tested is the run protocol
STUDY = ROOT / "tests" / "small_paper.toml"


def _cmd(out, *extra, study=STUDY):
    return [sys.executable, "-m", "lmcsn_opt.cli", "run", str(study), "--snapshots", "6", "--out", str(out),
            "--quiet", "--checkpoint-every", "2", "--no-figures", *extra]


def _run(out, *extra, study=STUDY):
    return subprocess.run(_cmd(out, *extra, study=study), capture_output=True, text=True, cwd=ROOT, timeout=600)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    out = tmp_path_factory.mktemp("ref")
    r = _run(out, "--workers", "1")
    assert r.returncode == 0, r.stderr
    return out


def test_two_workers_identical_to_one(reference, tmp_path):
    r = _run(tmp_path, "--workers", "2")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()
    assert (tmp_path / "decisions.csv").read_bytes() == (reference / "decisions.csv").read_bytes()


def _start_and_wait_for_records(out, workers: str, scenario: str, n_records: int):
    """Start a run and return its process once ``n_records`` round-robin records of ``scenario`` exist."""
    p = subprocess.Popen(_cmd(out, "--workers", workers), cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL)
    rec = out / "records" / scenario / "round_robin"
    t0 = time.time()
    while time.time() - t0 < 300:
        if rec.is_dir() and len(list(rec.glob("*.npz"))) >= n_records:
            break
        time.sleep(0.05)
    return p


def test_kill_midway_then_resume_gives_the_same_kpis(reference, tmp_path):
    p = _start_and_wait_for_records(tmp_path, "1", "ue100", 3)
    p.send_signal(signal.SIGKILL)
    p.wait()
    m = json.loads((tmp_path / "manifest.json").read_text())
    assert m["complete"] is False  # a killed run never looks complete
    assert not (tmp_path / "kpis.csv").exists()
    r = _run(tmp_path, "--workers", "1", "--resume")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is True


def _our_processes(marker: str) -> list:
    """PIDs whose command line names ``marker`` (the run directory): the CLI and its forked children."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if marker.encode() in (d / "cmdline").read_bytes():
                    pids.append(int(d.name))
            except OSError:
                pass
    return pids


@pytest.mark.skipif(not Path("/proc").is_dir() or not Path("/dev/shm").is_dir(),
                    reason="needs /proc to find the children, /dev/shm to find the shared memory")
def test_kill_pipeline_midway_leaves_no_process_or_shared_memory_and_resumes(reference, tmp_path):
    p = _start_and_wait_for_records(tmp_path, "2", "ue300", 2)
    assert len(_our_processes(str(tmp_path))) >= 3  # the CLI, the snapshot producer, chain processes
    tag = RunDir(tmp_path).slot_prefix

    def slots():  # pipeline.run_group names the run's slots <RunDir.slot_prefix><6 hex>_<k>
        return {x for x in pipeline.named_slots(tag) if re.fullmatch(rf"{tag}[0-9a-f]{{6}}_\d+", x)}

    assert slots()  # the run's snapshot slots, while it runs
    p.send_signal(signal.SIGKILL)  # the parent only: its children must notice and stop
    p.wait()
    t0 = time.time()
    while _our_processes(str(tmp_path)) and time.time() - t0 < 30:
        time.sleep(0.2)
    assert _our_processes(str(tmp_path)) == []
    while slots() and time.time() - t0 < 30:  # the resource tracker unlinks them
        time.sleep(0.2)
    assert slots() == set()
    assert json.loads((tmp_path / "manifest.json").read_text())["complete"] is False
    r = _run(tmp_path, "--workers", "2", "--resume")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()


def test_corrupt_record_is_detected_and_recomputed(reference, tmp_path):
    import shutil

    shutil.copytree(reference, tmp_path / "run")
    out = tmp_path / "run"
    bad = out / "records" / "ue300" / "ssb_plan_nearest" / "00002.npz"
    data = bad.read_bytes()
    bad.write_bytes(data[: len(data) // 3])
    rep = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "report", str(out)], capture_output=True, text=True,
                         cwd=ROOT)
    assert rep.returncode == 2 and "corrupt" in rep.stderr and "Traceback" not in rep.stderr
    r = _run(out, "--workers", "1", "--resume")
    assert r.returncode == 0, r.stderr
    assert "00002.npz corrupt" in r.stderr
    assert (out / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()


def test_changed_study_refuses_resume(reference, tmp_path):
    import shutil

    shutil.copytree(reference, tmp_path / "run")
    changed = tmp_path / "changed.toml"
    changed.write_text(STUDY.read_text().replace("seed = 20241212", "seed = 7"))
    r = _run(tmp_path / "run", "--resume", study=changed)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("lmcsn: error: --resume") and "study file changed" in r.stderr
    assert "Traceback" not in r.stderr


def test_report_regenerates_identical_tables_and_draws_the_figures_a_run_skipped(reference, tmp_path):
    import shutil

    assert not list((reference / "figures").glob("*.png"))  # run with --no-figures
    assert "figures/" not in (reference / "summary.html").read_text()
    shutil.copytree(reference, tmp_path / "run")
    out = tmp_path / "run"
    for f in ("kpis.csv", "kpis.md", "kpis.tex", "decisions.csv"):
        (out / f).unlink()
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "report", str(out), "--quiet"], capture_output=True,
                       text=True, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    for f in ("kpis.csv", "kpis.md", "kpis.tex", "decisions.csv"):
        assert (out / f).read_bytes() == (reference / f).read_bytes(), f
    drawn = sorted(p.name for p in (out / "figures").glob("*.png"))
    assert len(drawn) >= 10 and all(f"figures/{f}" in json.loads((out / "manifest.json").read_text())["files"]
                                    for f in drawn)


def test_dask_local_cluster_identical(reference, tmp_path):
    pytest.importorskip("distributed")
    r = _run(tmp_path, "--workers", "2", "--backend", "dask")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()
    assert json.loads((tmp_path / "manifest.json").read_text())["backend"] == "dask"


def test_scheduler_without_dask_backend_is_an_error(tmp_path):
    r = _run(tmp_path, "--scheduler", "tcp://127.0.0.1:8786")
    assert r.returncode == 2 and "--scheduler" in r.stderr and "Traceback" not in r.stderr


def test_sweep_run_has_grid_columns_and_seed_confidence_intervals(tmp_path):
    import csv

    import numpy as np

    text = ((ROOT / "studies" / "sweep_seeds.toml").read_text().replace("[30, 50]", "[50]")
            .replace("[1, 2, 3]", "[1, 2]"))
    # over a 6 x 6 deg part of the area (about 200 cells), one warm-up snapshot: what is tested is the sweep's
    # bookkeeping
    text += ("\n[area]\nlat_min_deg = 31.0\nlat_max_deg = 37.0\nlon_min_deg = 97.0\nlon_max_deg = 103.0\n"
             "\n[time]\nwarmup_snapshots = 1\n")
    study = tmp_path / "sweep.toml"
    study.write_text(text)
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(study), "--snapshots", "1", "--out",
                        str(tmp_path / "run"), "--quiet", "--no-figures"], capture_output=True, text=True, cwd=ROOT,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "run" / "kpis.csv") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0].keys())[-4:] == ["ci_low", "ci_high", "service_beams.beams_per_satellite", "seed"]
    assert {x["seed"] for x in rows} == {"1", "2"}
    cov = [x for x in rows if x["kpi"] == "n_asset_coverage" and x["scheme"] == "round_robin"]
    means = np.array([float(x["mean"]) for x in cov])
    lo, hi = float(cov[0]["ci_low"]), float(cov[0]["ci_high"])
    assert lo <= means.mean() <= hi  # the interval brackets the mean over the seeds
    # t-interval by hand: mean +- t(0.975, 1) * sd / sqrt(2)
    half = 12.706204736 * means.std(ddof=1) / np.sqrt(2)
    assert hi - lo == pytest.approx(2 * half, rel=5e-3, abs=1e-6)  # kpis.csv keeps 6 significant digits
    # the results page of the run: one column per scheme, the ATC p50 mean over the seeds with its interval
    page = tmp_path / "docs" / "RESULTS.md"
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "report", str(tmp_path / "run"), "--results", str(page),
                        "--quiet", "--no-figures"], capture_output=True, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stderr
    text = page.read_text()
    atc = [float(x["p50"]) for x in rows if x["kpi"] == "area_traffic_capacity" and x["scheme"] == "round_robin"]
    assert "## ue100 (2 seeds)" in text and f"lmcsn report {tmp_path / 'run'} --results {page}" in text
    line = next(x for x in text.splitlines() if x.startswith("| Area traffic capacity"))
    assert line.split("|")[2].strip() == "p50" and line.split("|")[4].strip().startswith(
        f"{np.mean(atc):.4g} [")
    # each seed is its own physical layer: with 4 workers both groups run at once (spawned children)
    r4 = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(study), "--snapshots", "1", "--out",
                         str(tmp_path / "run4"), "--quiet", "--no-figures", "--workers", "4"], capture_output=True,
                        text=True, cwd=ROOT, timeout=600)
    assert r4.returncode == 0, r4.stderr
    assert (tmp_path / "run4" / "kpis.csv").read_bytes() == (tmp_path / "run" / "kpis.csv").read_bytes()


def test_flipped_bits_in_a_record_are_never_read_as_data(tmp_path):
    import numpy as np

    from lmcsn_opt import kpi, store

    n = 7
    rec = kpi.SnapshotRecord(index=3, time_s=30.0, n_asset=np.arange(n), cell_required_bps=np.ones(n),
                             cell_offered_bps=np.ones(n), lit_share=np.full(n, 0.5), ue_rate_bps=np.ones(5, np.float32),
                             delivered_bits=1.0, energy_j=2.0, serving_delay_s=np.ones(n), nearest_delay_s=np.ones(n),
                             hop_wait_slots=np.zeros(n), cell_capacity_bps=np.ones(n),
                             user_se_bps_per_hz=np.ones(2 * n, np.float32), ue_count=np.ones(2 * n, np.int32))
    p = tmp_path / "r.npz"
    store.write_record(p, rec)
    good = p.read_bytes()
    ok, _ = store.read_record(p, kpi.SnapshotRecord)
    assert ok is not None and np.array_equal(ok.n_asset, rec.n_asset)
    rng = np.random.default_rng(0)
    for pos in rng.choice(len(good), 300, replace=False):
        bad = bytearray(good)
        bad[pos] ^= 1 << int(rng.integers(8))
        p.write_bytes(bytes(bad))
        got, why = store.read_record(p, kpi.SnapshotRecord)
        if got is not None:  # a flip in a part the zip format ignores: the data must then be intact
            assert np.array_equal(got.n_asset, rec.n_asset) and np.array_equal(got.lit_share, rec.lit_share)


@pytest.mark.skipif(__import__("shutil").which("pdflatex") is None,
                    reason="no pdflatex (Debian: texlive-latex-recommended)")
def test_kpis_tex_compiles_as_a_table_in_a_paper(reference, tmp_path):
    import shutil

    shutil.copy(reference / "kpis.tex", tmp_path / "kpis.tex")
    # kpis.tex holds its own `table` floats (one per scenario, captioned): \input in the body of an article
    (tmp_path / "paper.tex").write_text("\\documentclass{article}\n\\usepackage{booktabs}\n\\begin{document}\n"
                                        "\\input{kpis.tex}\n\\end{document}\n")
    r = subprocess.run(["pdflatex", "-interaction=nonstopmode", "-halt-on-error", "paper.tex"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout[-2000:]
    assert (tmp_path / "paper.pdf").stat().st_size > 1000
    assert "Undefined control sequence" not in r.stdout and "Missing" not in r.stdout
    assert "Overfull \\hbox" not in (tmp_path / "paper.log").read_text()  # every table fits \textwidth


def test_resume_of_a_complete_run_with_workers_recomputes_nothing(reference, tmp_path):
    import shutil

    shutil.copytree(reference, tmp_path / "run")
    before = {p: p.stat().st_mtime_ns for p in (tmp_path / "run" / "records").rglob("*.npz")}
    r = _run(tmp_path / "run", "--workers", "2", "--resume")  # every chain complete: the producer has no work
    assert r.returncode == 0, r.stderr
    assert {p: p.stat().st_mtime_ns for p in (tmp_path / "run" / "records").rglob("*.npz")} == before
    assert (tmp_path / "run" / "kpis.csv").read_bytes() == (reference / "kpis.csv").read_bytes()


def test_a_checkpoint_of_another_schema_is_not_resumed_from(tmp_path):
    # a checkpoint written before issue 16 (the bare pickled state, no queue) must be recomputed, not resumed
    import hashlib
    import pickle

    from lmcsn_opt import store

    p = tmp_path / "00009.pkl"
    store.write_checkpoint(p, {"x": 1})
    assert store.read_checkpoint(p) == {"x": 1}
    payload = pickle.dumps({"x": 1})
    p.write_bytes(hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    assert store.read_checkpoint(p) is None
    payload = pickle.dumps({"schema": store.CHECKPOINT_SCHEMA - 1, "state": {"x": 1}})
    p.write_bytes(hashlib.sha256(payload).hexdigest().encode() + b"\n" + payload)
    assert store.read_checkpoint(p) is None
