"""Dask backend faults: an unreachable scheduler fails in bounded time with one line; a worker killed
mid-chain is replaced, its task rerun (resuming from the chain's checkpoint) and the results are the
same bits as a run without the kill."""

import dataclasses
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("distributed")

from lmcsn_opt import config, kpi, mobility, runner, tables  # noqa: E402
from lmcsn_opt.config import ConfigError  # noqa: E402
from lmcsn_opt.rundir import RunDir  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "studies" / "paper.toml"
N = 12  # snapshots: the round-robin chain takes a few seconds, time enough to kill its worker midway


def _small_study(tmp_path: Path) -> Path:
    """The paper study over 30-33 N, 100-103 E (a few dozen cells): a chain in a fraction of a second
    per snapshot."""
    text = PAPER.read_text()
    for old, new in (("lat_min_deg = 25.0", "lat_min_deg = 30.0"), ("lat_max_deg = 45.0", "lat_max_deg = 33.0"),
                     ("lon_min_deg = 90.0", "lon_min_deg = 100.0"), ("lon_max_deg = 110.0", "lon_max_deg = 103.0")):
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    p = tmp_path / "small.toml"
    p.write_text(text)
    return p


def _unreachable(address: str, timeout_s: float) -> tuple[ConfigError, float]:
    t0 = time.perf_counter()
    with pytest.raises(ConfigError) as err:
        runner.run_dask(config.load_study(PAPER), ["ue100"], ["round_robin"], {"ue100": 2}, "unused", False, 2, True,
                        address, 1, connect_timeout_s=timeout_s)
    return err.value, time.perf_counter() - t0


def test_unreachable_scheduler_is_a_config_error_within_the_timeout():
    err, wall = _unreachable("tcp://127.0.0.1:1", 2.0)  # nothing listens on port 1: refused, retried
    assert err.key == "--scheduler" and err.value == "tcp://127.0.0.1:1"
    assert "no connection within 2 s" in err.allowed and "--connect-timeout" in err.allowed
    assert 0.75 * 2.0 < wall < 2.0 + 3.0  # the 2 s timeout, plus the Client's start and teardown
    # the timeout governs the wait: a second more of timeout, about a second more of waiting
    _, wall_3 = _unreachable("tcp://127.0.0.1:1", 3.0)
    assert 0.5 < wall_3 - wall < 2.5, (wall, wall_3)


def test_silent_port_is_a_config_error_within_the_timeout():
    # a port that accepts and never answers (a tunnel with nothing behind it): distributed's handshake
    # alone would wait for ever
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    held = []
    threading.Thread(target=lambda: [held.append(srv.accept()) for _ in range(8)], daemon=True).start()
    try:
        address = f"tcp://127.0.0.1:{srv.getsockname()[1]}"
        err, wall = _unreachable(address, 2.0)
        assert err.key == "--scheduler" and err.value == address and "no connection within 2 s" in err.allowed
        assert wall < 8.0
    finally:
        srv.close()


def test_unreachable_scheduler_from_the_cli_is_one_line(tmp_path):
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(PAPER), "--scenario", "ue100", "--snapshots",
                        "2", "--out", str(tmp_path / "run"), "--quiet", "--backend", "dask", "--scheduler",
                        "tcp://127.0.0.1:1", "--connect-timeout", "2"], capture_output=True, text=True, cwd=ROOT,
                       timeout=60)
    wall = time.perf_counter() - t0
    assert r.returncode == 2, r.stderr
    assert r.stderr.startswith("lmcsn: error: --scheduler = 'tcp://127.0.0.1:1'"), r.stderr
    assert r.stderr.count("\n") == 1 and "no connection within 2 s" in r.stderr and r.stdout == ""
    assert wall < 15.0


def _records(out: Path, n: int) -> dict:
    got = {}
    for name, cls in (("round_robin", kpi.SnapshotRecord), ("nearest", mobility.CpRecord),
                      ("ssb_plan_nearest", mobility.CpRecord)):
        for k in range(n):
            rec, extra = RunDir(out).read_record("ue100", name, k, cls)
            assert rec is not None, (out, name, k, extra)
            got[name, k] = (rec, extra)
    return got


def _kpis_csv(out: Path, study, n: dict) -> str:
    rows = [r for res in runner.load_results(out, study, ["ue100"], ["round_robin"], n) for r in runner.kpi_rows(res)]
    return tables.kpis_csv(rows)


def test_killed_worker_task_is_rerun_with_the_same_records(tmp_path):
    study_path = _small_study(tmp_path)
    study = config.load_study(study_path)
    n = {"ue100": N}
    ref, out = tmp_path / "ref", tmp_path / "dask"
    ref.mkdir()
    out.mkdir()
    box: dict = {}

    def gather(client, into):
        try:  # 2 workers > 1 scenario: one task for round_robin, one for the control-plane schemes
            box["done"] = runner.dask_gather(client, study, ["ue100"], ["round_robin"], n, str(into), False, 2, True, 2)
        except BaseException as exc:
            box["error"] = exc

    with runner.dask_local_client(2) as client:
        # the reference: the same run without a kill, in worker processes too (their environment,
        # DASK_WORKER_ENV, e.g. one BLAS thread, decides the last bits; run_local in this process can
        # differ there), through run_dask as with --scheduler (probe, Client, 2 threads: 2 tasks)
        ref_done = runner.run_dask(study, ["ue100"], ["round_robin"], n, str(ref), False, 2, True,
                                   client.scheduler.address, 1, connect_timeout_s=10.0)
        assert len(ref_done) == 2 and all(d["start"] == 0 for d in ref_done)
        pids = client.run(os.getpid)
        th = threading.Thread(target=gather, args=(client, out))
        th.start()
        rec_dir = out / "records" / "ue100" / "round_robin"
        t0 = time.time()
        while time.time() - t0 < 60 and len(list(rec_dir.glob("*.npz"))) < 3 and th.is_alive():
            time.sleep(0.02)
        busy = [a for a, keys in client.processing().items() if any("ue100/round_robin-" in str(k) for k in keys)]
        written = len(list(rec_dir.glob("*.npz")))
        assert len(busy) == 1 and 3 <= written < N, (busy, written)  # its task is running on that worker
        os.kill(pids[busy[0]], signal.SIGKILL)
        th.join(120)
        assert not th.is_alive() and "error" not in box, box.get("error")
        client.wait_for_workers(2, timeout=30)  # the nanny restarted the killed worker
        assert pids[busy[0]] not in client.run(os.getpid).values()

    done = {d["chain"]: d for d in box["done"]}
    assert sorted(done) == ["ue100/nearest+ssb_plan_nearest", "ue100/round_robin"]
    # the rerun resumed from the lost attempt's newest checkpoint (every 2 snapshots, 3 or more records)
    start = done["ue100/round_robin"]["start"]
    assert 2 <= start < N
    starts = [ln for ln in (out / "run.log").read_text().splitlines() if "ue100/round_robin: snapshots" in ln]
    assert len(starts) == 2 and " snapshots 0.." in starts[0] and f" snapshots {start}.." in starts[1], starts
    assert not (out / "state" / ".dask-attempts").exists()

    a, b = _records(ref, N), _records(out, N)
    for key, (ra, ea) in a.items():
        rb, eb = b[key]
        assert ea == eb, key
        for f in dataclasses.fields(ra):
            u, v = np.asarray(getattr(ra, f.name)), np.asarray(getattr(rb, f.name))
            assert u.dtype == v.dtype and u.shape == v.shape and np.array_equal(u, v, equal_nan=u.dtype.kind in "fc"), \
                (key, f.name)
    assert _kpis_csv(out, study, n) == _kpis_csv(ref, study, n)


def test_a_rerun_resumes_only_over_what_this_run_wrote(tmp_path, monkeypatch):
    calls = []
    monkeypatch.setattr(runner, "run_chain", lambda *a: calls.append(a[5]) or {})
    job = (config.load_study(PAPER).scenario("ue100"), ["round_robin"], [], 4, str(tmp_path), False, 2, True)
    mark = tmp_path / "state" / ".dask-attempts" / "t" / "0"
    runner.dask_chain(str(mark), *job)  # first attempt, nothing stored: a rerun may resume
    runner.dask_chain(str(mark), *job)  # the rerun after a lost worker
    assert calls == [False, True] and mark.read_text() == "resume"
    calls.clear()
    stale = mobility.CpRecord(**{f.name: np.zeros(1) for f in dataclasses.fields(mobility.CpRecord)})
    RunDir(tmp_path).write_record("ue100", "round_robin", 3, stale)
    mark = mark.with_name("1")  # another task: its scheme holds an earlier run's record
    runner.dask_chain(str(mark), *job)
    runner.dask_chain(str(mark), *job)
    assert calls == [False, False] and mark.read_text() == "restart"  # that record is never trusted
    calls.clear()
    runner.dask_chain(str(mark.with_name("2")), *job[:5], True, *job[6:])  # --resume: the caller trusts the store
    assert calls == [True]



@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130)])
def test_ctrl_c_under_dask_is_one_line_and_the_run_resumes(tmp_path, sig, code):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) under --backend dask: one line with
    the resume hint, as under the local backend (the workers' cancellation warnings are not printed), then
    --resume completes the run."""
    study = _small_study(tmp_path)
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "lmcsn_opt.cli", "run", str(study), "--scenario", "ue100", "--snapshots", "20",
           "--schemes", "round_robin", "--workers", "2", "--backend", "dask", "--quiet", "--no-figures",
           "--checkpoint-every", "5", "--out", str(out)]
    p = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         start_new_session=True)
    rec = out / "records" / "ue100" / "round_robin"
    t0 = time.time()
    while time.time() - t0 < 120 and p.poll() is None and len(list(rec.glob("*.npz"))) < 2:
        time.sleep(0.05)
    assert p.poll() is None, p.communicate()[1]
    os.killpg(p.pid, sig)  # the terminal's Ctrl-C reaches every process of the group
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert err.count("\n") == 1 and "stopped by SIGINT" in err and "--resume" in err and "Traceback" not in err, err
    r = subprocess.run(cmd + ["--resume"], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    assert len(list(rec.glob("*.npz"))) == 20
