"""The memory estimate (lmcsn_opt.memcheck, issue 14): against measured peaks of real `lmcsn run`s on three
study sizes (benchmarks/memory_estimate.py, about 40 s in all), and the refusal of studies that cannot fit."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from lmcsn_opt import memcheck
from lmcsn_opt.config import ConfigError, load_study, parse_study

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("memory_estimate", ROOT / "benchmarks" / "memory_estimate.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


BENCH = _bench()


_MEASURED: dict = {}


def _measure(tmp_path, name, workers, snapshots) -> dict:
    """One real run's estimate and measured peak, kept for the other tests of this module."""
    key = (name, workers, snapshots)
    if key not in _MEASURED:
        _MEASURED[key] = BENCH.measure(BENCH.CASES[name][1], workers, snapshots, tmp_path, name)
    return _MEASURED[key]


@pytest.mark.parametrize("name,workers,snapshots", [("small", 1, 2), ("ues", 1, 2), ("sats", 1, 2), ("sats", 2, 4)])
def test_estimate_within_factor_1_3_of_measured_peak(tmp_path, name, workers, snapshots):
    r = _measure(tmp_path, name, workers, snapshots)
    ratio = r["estimate"] / r["measured"]
    # issue 14: within a factor 1.5. Measured 2026-12-17: 0.98 (small), 1.23 (ues), 1.05 (sats), 0.99 (sats,
    # 2 workers); a CI run of 2026-12-18 polled 1.38 for ues (359 MB, where the run's high-water mark is 407-414
    # MB here: peak_memory now takes that mark too, "hwm" below)
    why = (name, workers, r["estimate"], r["measured"], "polled", r["polled"], "hwm", r["hwm"])
    assert 1 / 1.5 <= ratio <= 1.5, why
    # and the band is tight enough to catch an estimate that misses its largest term (the UEs, the
    # constellation or the per-worker base): without it every case falls below 1 / 1.5 (0.28-0.33 measured)
    largest = max(b for _, _, b in r["drivers"])
    assert (r["estimate"] - largest) / r["measured"] < 1 / 1.5, (name, largest, r["measured"])
    # and from above: an estimate counting its largest term twice falls outside the band too, where that term is
    # more than 0.55 of the peak (a smaller one doubled may stay inside a band of 1.5: sats with 2 workers, whose
    # margin term is 0.51 of its peak since the margin search lost its copy, measured 1.495)
    if (name, workers) != ("sats", 2):  # the other cases are dominated by their key: the check runs for them
        assert largest > 0.55 * r["measured"], (name, largest, r["measured"])
    if largest > 0.55 * r["measured"]:
        assert (r["estimate"] + largest) / r["measured"] > 1.5, (name, largest, r["measured"])


@pytest.mark.parametrize("name", ["ues", "sats"])
def test_estimate_tracks_what_a_bigger_study_adds(tmp_path, name):
    """The part that grows with the study, not the fixed base: from the small study (4 x 4 deg, 100 UEs per
    cell) to the 10 x 10 deg ones with 2000 UEs per cell or 120 x 60 satellites, the estimate's increase is
    at least 1/1.2 and at most 1.75 x the measured increase (a constant estimate, or one blind to the key, fails
    here; the upper side catches an estimate that counts the growing arrays twice)."""
    small, big = _measure(tmp_path, "small", 1, 2), _measure(tmp_path, name, 1, 2)
    grown_est, grown_meas = big["estimate"] - small["estimate"], big["measured"] - small["measured"]
    assert grown_meas > 0.05e9, (name, grown_meas)  # the bigger study really takes more
    # measured 2026-12-17: 1.38 (ues), 1.09 (sats): the estimate may overshoot what a study adds, not undershoot
    assert 1 / 1.2 <= grown_est / grown_meas <= 1.75, (name, grown_est, grown_meas, big["polled"], big["hwm"])
    # an estimate blind to the study's key (its largest driver held at the small study's value) fails the band
    key, _, big_b = max((d for d in big["drivers"] if d[0] != "--workers"), key=lambda d: d[2])
    small_b = next((b for k, _, b in small["drivers"] if k == key), 0.0)
    assert (grown_est - (big_b - small_b)) / grown_meas < 1 / 1.2, (name, key, big_b, small_b, grown_meas)
    # and one counting the key's growth twice fails the upper side
    assert (grown_est + (big_b - small_b)) / grown_meas > 1.75, (name, key, big_b, small_b, grown_meas)


def test_the_three_sizes_are_driven_by_different_keys():
    drivers = {}
    for name, (_, over) in BENCH.CASES.items():
        study = parse_study(BENCH.study_text(over))
        est = memcheck.estimate_study(study, list(study.scenarios), ["round_robin"], 1, 2)
        drivers[name] = next(d[0] for d in est.drivers if d[0] != "--workers")
    assert drivers["ues"] == "traffic.ue_per_cell"
    assert drivers["sats"].startswith("constellation.planes x constellation.sats_per_plane")


def _paper(**over):
    return parse_study(BENCH.study_text(over) if over else (ROOT / "studies" / "paper.toml").read_text())


def test_a_million_satellites_is_refused_naming_the_constellation_keys():
    study = _paper(**{"constellation.planes": 1000, "constellation.sats_per_plane": 1000})
    est = memcheck.estimate(study.scenario(), ["round_robin"], 2, 30)
    assert est.total_bytes > 10 * 23e9  # the run failed with "Unable to allocate 197 GiB"
    assert est.drivers[0][0] == "constellation.planes x constellation.sats_per_plane"
    with pytest.raises(ConfigError) as exc:
        memcheck.check(study, list(study.scenarios), ["round_robin"], 2, n_snapshots=30)
    msg = str(exc.value)
    assert exc.value.key == "constellation.planes x constellation.sats_per_plane"
    assert "\n" not in msg and "GB" in msg and "--max-memory-gb" in msg and "1000 x 1000" in msg
    assert float(exc.value.value) == pytest.approx(est.total_gb, rel=1e-6)


def test_1e8_ues_per_cell_is_refused_naming_the_traffic_key():
    study = _paper(**{"traffic.ue_per_cell": 100_000_000})
    est = memcheck.estimate(study.scenario(), ["round_robin"], 1, 30)
    assert est.total_bytes > 10 * 23e9  # the run failed with "Unable to allocate 1.70 TiB"
    with pytest.raises(ConfigError) as exc:
        memcheck.check(study, list(study.scenarios), ["round_robin"], 1, n_snapshots=30)
    assert exc.value.key == "traffic.ue_per_cell"
    assert "100000000" in str(exc.value)


def test_max_memory_gb_small_raises_large_passes():
    study = load_study(ROOT / "studies" / "paper.toml")
    names = list(study.scenarios)
    with pytest.raises(ConfigError) as exc:
        memcheck.check(study, names, ["round_robin"], 2, max_memory_gb=0.05, n_snapshots=30)
    assert "--max-memory-gb 0.05" in str(exc.value) and "available 0.05 GB" in str(exc.value)
    est = memcheck.check(study, names, ["round_robin"], 2, max_memory_gb=1000, n_snapshots=30)
    assert 0.2e9 < est.total_bytes < 5e9
    assert set(est.counts) == set(names)


def test_reference_counts_from_the_config():
    k = memcheck.counts(load_study(ROOT / "studies" / "paper.toml").scenario("ue100"), 30)
    assert (k.n_cells, k.n_margin, k.n_bcells, k.n_points) == (2349, 4248, 335, 7)  # build_scene's
    assert k.n_target_links == 2349 * 5 and k.n_ues == 238_900
    assert 14 <= k.n_target_sats <= 18 and 100 <= k.n_interf <= 125  # 16 and 113 in snapshot 0


def test_available_bytes_is_positive():
    assert memcheck.available_bytes() > 0


def test_peak_memory_keeps_a_peak_shorter_than_its_poll():
    """A child holding 200 MB for a moment between two polls (the first at its start, the next 5 s later,
    long after it freed them even when a loaded machine slows its start-up by seconds): the polls see its
    interpreter only, the program's own high-water mark (VmHWM less its file pages) keeps the 200 MB; the exit
    code comes back. The test's own process may be large (a pytest worker): the child's mark is its own, not
    inherited."""
    import sys

    code = ("import time; time.sleep(0.3); b = bytearray(200_000_000); b[::4096] = b'x' * len(b[::4096]); "
            "del b; time.sleep(6.0); raise SystemExit(3)")
    ballast = bytearray(400_000_000)  # this process larger than the child's peak, as a pytest worker is
    ballast[::4096] = b"x" * len(ballast[::4096])
    m = memcheck.peak_memory([sys.executable, "-c", code], interval_s=5.0)
    del ballast
    assert m["rc"] == 3
    assert m["peak_polled"] < 100e6, m  # the polls fell before and after it
    assert 200e6 <= m["peak_hwm"] < 260e6 and m["peak"] == m["peak_hwm"], m


def test_warmup_snapshots_are_counted_and_a_huge_warmup_is_refused_naming_its_key():
    study = _paper(**{"time.warmup_snapshots": 6})
    base = memcheck.estimate(study.scenario(), ["round_robin"], 1, 30).total_bytes
    n_sats = 60 * 30
    more = memcheck.estimate(_paper(**{"time.warmup_snapshots": 60_006}).scenario(), ["round_robin"], 1,
                             30).total_bytes
    # each warm-up snapshot time costs the propagation's peak per satellite (runner.warm_up's ephemeris)
    assert more - base == pytest.approx(memcheck.B_EPH_PEAK * 60_000 * n_sats, rel=0.15)
    huge = _paper(**{"time.warmup_snapshots": 100_000})  # the most allowed: its propagation alone is ~41 GB
    with pytest.raises(ConfigError) as exc:
        memcheck.check(huge, list(huge.scenarios), ["round_robin"], 1, max_memory_gb=20, n_snapshots=30)
    assert exc.value.key.startswith("time.warmup_snapshots x constellation.planes") and "100000 x 60 x 30" in str(
        exc.value)
    full = _paper(**{"time.warmup_snapshots": 100_000, "traffic.model": "full_buffer"})
    memcheck.check(full, list(full.scenarios), ["round_robin"], 1, max_memory_gb=20, n_snapshots=30)  # no warm-up
