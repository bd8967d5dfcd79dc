"""A run's tables (lmcsn_opt.results.open_run) and `lmcsn export`: the tables reproduce kpis.csv and the
KPI functions on the stored records; CSV and Parquet round-trip; old records, missing extras and bad run
directories."""

import dataclasses
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pd = pytest.importorskip("pandas")

from lmcsn_opt import kpi, mobility, results, runner  # noqa: E402
from lmcsn_opt.cli import main  # noqa: E402
from lmcsn_opt.rundir import RunDir  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
SCHEMES = ["round_robin", "greedy"]


def cli(*args, pre: str = ""):
    """`lmcsn ARGS` in a fresh interpreter; ``pre``: Python run first (e.g. hiding a module)."""
    code = f"import sys\n{pre}\nfrom lmcsn_opt.cli import main\nsys.exit(main(sys.argv[1:]))"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, cwd=ROOT)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "run"
    proc = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", "tests/small_paper.toml", "--scenario",
                           "ue100", "--snapshots", "2", "--schemes", ",".join(SCHEMES), "--out", str(out), "--quiet",
                           "--no-figures"],
                          capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.fixture(scope="module")
def run(run_dir):
    return results.open_run(run_dir)


def kpi_row(run, scheme, k):
    t = run.kpis
    (i,) = np.flatnonzero((t.scenario == "ue100").to_numpy() & (t.scheme == scheme).to_numpy()
                          & (t.kpi == k).to_numpy())
    return t.iloc[i]


def as_csv(x: float) -> float:
    """A statistic as kpis.csv holds it (6 significant digits)."""
    return float(f"{x:.6g}") if np.isfinite(x) else np.nan


def check(run, scheme, k, samples, from_records):
    """Statistics of ``samples`` (from a table) equal the KPI's on the records to 1e-9 and kpis.csv's."""
    got, want = kpi.summarise(np.asarray(samples, dtype=float)), kpi.summarise(from_records)
    row = kpi_row(run, scheme, k)
    for s in ("p5", "p50", "p95", "mean"):
        assert got[s] == pytest.approx(want[s], rel=1e-9, abs=1e-12, nan_ok=True), (scheme, k, s)
        assert as_csv(got[s]) == pytest.approx(row[s], rel=0, abs=0, nan_ok=True), (scheme, k, s)
    assert got["n"] == want["n"] == row["n"]


@pytest.mark.parametrize("scheme", SCHEMES)
def test_cells_reproduce_the_kpis(run, scheme):
    c = run.cells[(run.cells.scheme == scheme).to_numpy()]
    recs = run.records("ue100", scheme)
    area = run.scene("ue100").target_area_m2
    assert len(c) == len(recs) * run.scene("ue100").n_cells
    per = c.groupby("snapshot", sort=True)
    atc = per.capacity_bps.sum() / 1e3 / (per.area_m2.sum() / 1e6)  # kbit/s/km^2 from the cells' own areas
    check(run, scheme, "area_traffic_capacity", atc, kpi.area_traffic_capacity(recs, area))
    std = per.offered_bps.sum() / 1e3 / (per.area_m2.sum() / 1e6)
    check(run, scheme, "served_traffic_density", std, kpi.served_traffic_density(recs, area))
    check(run, scheme, "service_availability", c.lit_share, kpi.service_availability(recs))
    check(run, scheme, "n_asset_coverage", c.n_asset, kpi.n_asset_coverage(recs))
    unmet = per.unmet_bps.sum() / 1e6
    check(run, scheme, "unmet_capacity_total", unmet, kpi.unmet_capacity_total(recs))
    check(run, scheme, "unmet_capacity", c.unmet_bps / 1e6, kpi.unmet_capacity(recs))
    by_cell = c.groupby("cell", sort=True)
    arrived = by_cell.required_bps.sum() * 10.0  # bits: rate x snapshot length
    dropped = (by_cell.dropped_bits.sum() / arrived)[arrived > 0]
    check(run, scheme, "dropped_traffic_ratio", dropped, kpi.dropped_traffic_ratio(recs, 10.0))
    assert (c.queued_bits >= 0).all() and (c.dropped_bits >= 0).all()
    se = per.capacity_bps.sum() / (30e6 * per.lit_share.sum())
    check(run, scheme, "spectral_efficiency", se, kpi.spectral_efficiency(recs, 30e6))
    # the scene's columns
    sc = run.scene("ue100")
    first = c[(c.snapshot == 0).to_numpy()]
    assert first.h3.tolist() == list(sc.cells) and np.array_equal(first.lat_deg, sc.cell_lat_deg)
    assert np.flatnonzero(first.hotspot).tolist() == sorted(sc.hotspots.tolist())
    # serving satellite: exactly the lit cells have one
    assert np.array_equal(c.serving_sat >= 0, c.lit_share > 0)


@pytest.mark.parametrize("scheme", SCHEMES)
def test_ues_reproduce_the_user_experienced_rate(run, scheme):
    u = run.ues[(run.ues.scheme == scheme).to_numpy()]
    recs = run.records("ue100", scheme)
    check(run, scheme, "user_experienced_data_rate", u.rate_bps.to_numpy(dtype=float) / 1e6,
          kpi.user_experienced_data_rate(recs))
    drop = run.ue_drop("ue100")
    assert np.array_equal(u.cell, drop.cell[u.ue]) and (np.diff(u.ue.to_numpy())[np.diff(u.snapshot) == 0] > 0).all()
    # served bits per cell over the snapshot length: the cells' offered rate (float32 bits)
    c = run.cells[(run.cells.scheme == scheme).to_numpy()].set_index(["snapshot", "cell"])
    served = u.groupby(["snapshot", "cell"]).served_bits.sum().astype(float) / 10.0
    np.testing.assert_allclose(served, c.offered_bps.loc[served.index], rtol=1e-5)
    assert c.offered_bps.drop(served.index).eq(0).all()  # no UE with data, nothing offered
    n = u.groupby(["snapshot", "cell"]).size()
    assert np.array_equal(n, c.ues_with_data.loc[n.index]) and c.ues_with_data.drop(n.index).eq(0).all()
    assert (u.served_bits > 0).any() and (u.served_bits <= u.rate_bps * 10.0 * (1 + 1e-6)).all()


@pytest.mark.parametrize("scheme", ["nearest", "ssb_plan_nearest"])
def test_control_plane_events_add_up_to_the_records(run, scheme):
    cp = run.control_plane[(run.control_plane.scheme == scheme).to_numpy()]
    recs = run.records("ue100", scheme)
    nc = run.scene("ue100").n_cells
    assert len(cp) > 0
    for k, r in enumerate(recs):
        e = cp[(cp.snapshot == k).to_numpy()]
        ho, ia, ok = (e.procedure == "handover").to_numpy(), (e.procedure == "initial_access").to_numpy(), \
            (e.outcome == "success").to_numpy()
        ra = ia | (ho & e.outcome.isin(["success", "ra_failed"]).to_numpy())  # procedures with random access

        def per_cell(mask):
            return np.bincount(e.cell.to_numpy()[mask], minlength=nc)

        assert np.array_equal(per_cell(ho), r.ho_total), k
        assert np.array_equal(per_cell(ho & ~ok), r.ho_failed), k
        assert np.array_equal(per_cell((e.outcome == "a4_not_met").to_numpy()), r.ho_failed_a4), k
        assert np.array_equal(per_cell(ra), r.ra_attempts), k
        assert np.array_equal(per_cell(ok), r.ra_success), k
        assert np.array_equal(e.interruption_s.to_numpy()[ho & ok], r.interruption_s)
        assert np.array_equal(e.start_s.to_numpy()[ho & ok], r.ho_exec_s)
        assert np.array_equal(e.access_latency_s.to_numpy()[ia & ok], r.access_latency_s)
        assert e.interruption_s[~(ho & ok)].isna().all() and e.access_latency_s[~(ia & ok)].isna().all()
    check(run, scheme, "mobility_interruption_time", cp.interruption_s.dropna() * 1e3,
          kpi.mobility_interruption_time(recs))
    assert (cp.outcome == "success").sum() == sum(r.ra_success.sum() for r in recs)
    assert (cp.procedure == "handover").sum() == sum(r.ho_total.sum() for r in recs)


def test_serving_satellite_is_the_one_of_most_slots():
    from types import SimpleNamespace

    snap = SimpleNamespace(link_sat=np.array([7, 3, 9, 5]))
    serve = np.array([[0, 2, -1, 1], [1, 2, -1, 3], [1, 0, -1, 3], [-1, 0, -1, 1]])  # [slot, cell]: links
    # cell 0: sats 7, 3, 3; cell 1: 9, 9, 7, 7 (tie: the lower id); cell 2: unlit; cell 3: 3, 5, 5, 3 (tie)
    assert runner.serving_satellite(snap, serve).tolist() == [3, 7, -1, 3]
    assert runner.serving_satellite(snap, np.full((2, 3), -1)).tolist() == [-1, -1, -1]


def test_export_csv_round_trips(run, run_dir, tmp_path):
    assert main(["export", str(run_dir), "--out", str(tmp_path / "csv"), "--quiet"]) == 0
    back = results.read_export(tmp_path / "csv")
    for name, df in run.tables().items():
        pd.testing.assert_frame_equal(back[name], df, check_exact=True, obj=name)
        plain = pd.read_csv(tmp_path / "csv" / f"{name}.csv")  # any CSV reader: the same values
        assert list(plain.columns) == list(df.columns) and len(plain) == len(df)
    assert (run_dir / "export").exists() is False
    proc = cli("export", str(run_dir))
    assert proc.returncode == 0 and "kpis.csv, cells.csv, ues.csv, control_plane.csv, decisions.csv" in proc.stdout
    assert sorted(p.name for p in (run_dir / "export").iterdir()) == sorted(f"{t}.csv" for t in results.TABLES)


def test_export_parquet_round_trips(run, run_dir, tmp_path):
    pytest.importorskip("pyarrow")
    assert main(["export", str(run_dir), "--format", "parquet", "--out", str(tmp_path), "--quiet"]) == 0
    back = results.read_export(tmp_path, "parquet")
    for name, df in run.tables().items():
        pd.testing.assert_frame_equal(back[name], df, check_exact=True, obj=name)


def test_export_without_the_extras_is_one_line_naming_them(run_dir, tmp_path):
    proc = cli("export", str(run_dir), "--out", str(tmp_path), pre="sys.modules['pandas'] = None")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "pip install 'lmcsn-opt[results]'" in proc.stderr and "Traceback" not in proc.stderr
    proc = cli("export", str(run_dir), "--format", "parquet", "--out", str(tmp_path),
               pre="sys.modules['pyarrow'] = None")
    assert proc.returncode == 2 and proc.stderr.count("\n") == 1, proc.stderr
    assert "pip install 'lmcsn-opt[parquet]'" in proc.stderr
    assert not any(tmp_path.iterdir())


def test_bad_run_directories_are_one_line(run_dir, tmp_path):
    proc = cli("export", str(tmp_path / "nothing"))
    assert proc.returncode == 2 and proc.stderr.startswith("lmcsn: error: RUN_DIR = ") and \
        proc.stderr.count("\n") == 1
    broken = tmp_path / "broken"
    shutil.copytree(run_dir, broken, ignore=shutil.ignore_patterns("state", "figures", "export"))
    (broken / "records" / "ue100" / "greedy" / "00001.npz").unlink()
    proc = cli("export", str(broken))
    assert proc.returncode == 2 and "00001.npz: missing" in proc.stderr and proc.stderr.count("\n") == 1
    assert "--resume" in proc.stderr and not (broken / "export").exists()
    proc = cli("export", str(run_dir), "--out", str(run_dir / "kpis.csv"))
    assert proc.returncode == 2 and "--out" in proc.stderr


def test_records_written_before_the_new_fields_still_load(run, run_dir, tmp_path):
    old = tmp_path / "old"
    shutil.copytree(run_dir, old, ignore=shutil.ignore_patterns("state", "figures", "export"))
    for scheme, cls, drop in [(s, kpi.SnapshotRecord, ("serving_sat", "ue_data_mask", "ue_served_bits"))
                              for s in SCHEMES] + \
            [(s, mobility.CpRecord, ("event_code", "event_cell", "event_offset_s")) for s in ("nearest",
                                                                                              "ssb_plan_nearest")]:
        rd = RunDir(old)
        for k in range(2):
            p = rd.record_path("ue100", scheme, k)
            rec, extra = rd.read_record("ue100", scheme, k, cls)
            rd.write_record("ue100", scheme, k, dataclasses.replace(rec, **{f: None for f in drop}), extra)
            with np.load(p) as z:
                assert not set(drop) & set(z.files)  # as a record written before the fields existed
            again, _ = rd.read_record("ue100", scheme, k, cls)
            assert again is not None and all(getattr(again, f) is None for f in drop)
    o = results.open_run(old)
    assert (o.cells.serving_sat == -1).all() and (o.cells.ues_with_data == -1).all()
    assert (o.ues.ue == -1).all() and (o.ues.cell == -1).all() and o.ues.served_bits.isna().all()
    assert np.array_equal(o.ues.rate_bps, run.ues.rate_bps)
    cp = o.control_plane
    assert (cp.outcome == "success").all() and (cp.cell == -1).all()
    assert len(cp) == (run.control_plane.outcome == "success").sum()
    new = run.control_plane[(run.control_plane.outcome == "success").to_numpy()]
    assert np.allclose(np.sort(cp.interruption_s.dropna()), np.sort(new.interruption_s.dropna()), rtol=0, atol=0)
    pd.testing.assert_frame_equal(o.cells.drop(columns=["serving_sat", "ues_with_data"]),
                                  run.cells.drop(columns=["serving_sat", "ues_with_data"]))
    rep = cli("report", str(old), "--quiet")  # the report reads them too
    assert rep.returncode == 0, rep.stderr


def test_the_report_reads_the_kpi_fields_only(run, run_dir):
    from lmcsn_opt.config import load_study

    (res,) = runner.load_results(run_dir, load_study(run_dir / "study.toml"), ["ue100"], SCHEMES, {"ue100": 2})
    for r in [x for s in res.runs for x in s.records]:  # the memory check's report estimate holds
        assert all(getattr(r, f) is None for f in kpi.SnapshotRecord.TABLE_FIELDS)
    for r in [x for c in res.cp_runs for x in c.records]:
        assert all(getattr(r, f) is None for f in mobility.CpRecord.TABLE_FIELDS)
    full = run.records("ue100", "greedy")
    assert full[0].ue_served_bits.dtype == np.float32 and full[0].serving_sat.dtype == np.int32


def test_selection_and_unknown_names(run_dir):
    from lmcsn_opt.config import ConfigError

    r = results.open_run(run_dir, schemes=["greedy"])
    assert set(r.cells.scheme) == {"greedy"} and set(r.ues.scheme) == {"greedy"}
    with pytest.raises(ConfigError, match="schemes = 'nope'"):
        results.open_run(run_dir, schemes=["nope"])


def test_every_column_is_documented():
    text = (ROOT / "docs" / "KPIS.md").read_text()
    section = text[text.index("## Run tables"):]
    for name, cols in results.COLUMNS.items():
        table = section[section.index(f"### `{name}`"):]
        table = table[:table.index("\n### ")] if "\n### " in table else table
        for col, dtype, _ in cols:
            assert f"| `{col}` | {dtype} |" in table, (name, col)
        assert table.count("\n| `") == len(cols), name  # no column documented that the table lacks
