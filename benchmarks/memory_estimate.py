"""The memory estimate (lmcsn_opt.memcheck) against measured peaks of `lmcsn run`.

Study sizes: reduced-area copies of studies/paper.toml (one scenario) grown along the three directions that
drive memory: UEs (traffic.ue_per_cell), satellites (constellation.planes x sats_per_plane) and the area,
plus a 1 x 1 deg study with one UE per cell and no margin, on which the fixed bases of memcheck are measured.
Each is run with `lmcsn run --quiet --snapshots N --workers W` (2 snapshots; with 2 workers also 4, see
below) into a temporary --out, and the whole process tree is polled every 50 ms (memcheck.peak_memory):
the peak of its summed anonymous PSS (heap and shared-memory pages, each shared page split among the
processes that map it, so the shared snapshot slots and the copy-on-write pages of the forked workers count
once) is the measured peak, or the run's own high-water mark where a poll missed a short peak (its VmHWM,
the peak RSS of the program, less the largest file-backed RSS seen: the whole peak with one worker); the
tree's summed PSS and RSS (library pages included; RSS counts shared pages in every process) are shown
beside it.

    python benchmarks/memory_estimate.py            # print the table
    python benchmarks/memory_estimate.py --write    # and record it in docs/PERFORMANCE.md
"""

from __future__ import annotations

import argparse
import platform
import sys
import tempfile
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

A1 = {"area.lat_min_deg": 30.0, "area.lat_max_deg": 31.0, "area.lon_min_deg": 95.0, "area.lon_max_deg": 96.0}
A4 = {"area.lat_min_deg": 30.0, "area.lat_max_deg": 34.0, "area.lon_min_deg": 95.0, "area.lon_max_deg": 99.0}
A10 = {"area.lat_min_deg": 30.0, "area.lat_max_deg": 40.0, "area.lon_min_deg": 95.0, "area.lon_max_deg": 105.0}

# name -> (what, overrides of studies/paper.toml)
BASE_CASE = ("base (calibrates memcheck's fixed bases): 1 x 1 deg, 1 UE per cell, no margin",
             {**A1, "traffic.ue_per_cell": 1, "cells.n_hotspots": 0, "area.interference_margin_km": 0.0})
CASES = {
    "small": ("4 x 4 deg, 100 UEs per cell, 60 x 30 satellites", A4),
    "ues": ("10 x 10 deg, 2000 UEs per cell", {**A10, "traffic.ue_per_cell": 2000}),
    "sats": ("10 x 10 deg, 120 x 60 satellites",
             {**A10, "constellation.planes": 120, "constellation.sats_per_plane": 60}),
}
EXTRA_CASES = {"paper": ("the reference area (20 x 20 deg), 100 UEs per cell", {})}


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


def _dump(d: dict, prefix: str = "") -> list[str]:
    out = []
    scalars = {k: v for k, v in d.items() if not isinstance(v, dict)}
    if prefix and scalars:
        out.append(f"[{prefix}]")
    out += [f"{k} = {_toml_value(v)}" for k, v in scalars.items()]
    if scalars:
        out.append("")
    for k, v in d.items():
        if isinstance(v, dict):
            out += _dump(v, f"{prefix}.{k}" if prefix else k)
    return out


def study_text(overrides: dict, base: Path = ROOT / "studies" / "paper.toml") -> str:
    """The reference study with ``overrides`` ("section.key": value) and its scenarios removed (one
    scenario, "default", with the base's traffic)."""
    d = tomllib.loads(base.read_text())
    d.pop("scenarios", None)
    for key, v in overrides.items():
        sec, _, k = key.partition(".")
        d.setdefault(sec, {})[k] = v
    return "\n".join(_dump(d)) + "\n"


def measure(overrides: dict, workers: int, snapshots: int, tmp: Path, name: str) -> dict:
    """Estimate and measured peak of one `lmcsn run` of the study with ``overrides``."""
    from lmcsn_opt import memcheck, runner
    from lmcsn_opt.config import parse_study

    path = tmp / f"{name}.toml"
    path.write_text(study_text(overrides))
    study = parse_study(path.read_text(), str(path))
    names = list(study.scenarios)
    schemes = runner.study_schemes(study, names)
    est = memcheck.estimate_study(study, names, schemes, workers, snapshots)
    cmd = [sys.executable, "-m", "lmcsn_opt.cli", "run", str(path), "--quiet", "--workers", str(workers),
           "--snapshots", str(snapshots), "--out", str(tmp / f"run_{name}_{workers}_{snapshots}")]
    log = tmp / f"{name}_{workers}_{snapshots}.log"
    with open(log, "wb") as f:
        m = memcheck.peak_memory(cmd, interval_s=0.05, stdout=f, stderr=f)
    if m["rc"] != 0:
        raise RuntimeError(f"{' '.join(cmd)} exited with {m['rc']}: {log.read_text()[-2000:]}")
    k = est.counts[names[0]]
    return {"name": name, "workers": workers, "snapshots": snapshots, "estimate": est.total_bytes,
            "measured": m["peak"], "polled": m["peak_polled"], "hwm": m["peak_hwm"], "pss": m["peak_pss"],
            "rss": m["peak_rss"], "wall_s": m["wall_s"],
            "processes": m["processes"], "cells": k.n_cells, "ues": k.n_ues, "sats": k.n_sats,
            "drivers": est.drivers, "phase": est.phase}


def run_all(runs=((1, 2), (2, 2), (2, 4)), cases: dict | None = None, with_base: bool = True) -> list[dict]:
    cases = dict({**CASES, **EXTRA_CASES} if cases is None else cases)
    if with_base:
        cases = {"base": BASE_CASE, **cases}
    rows = []
    with tempfile.TemporaryDirectory(prefix="lmcsn-mem-") as d:
        for name, (_, over) in cases.items():
            for w, n in runs:
                r = measure(over, w, n, Path(d), name)
                print(f"{name} w{w} n{n}: estimate {r['estimate'] / 1e6:.0f} MB, measured {r['measured'] / 1e6:.0f} MB"
                      f" (ratio {r['estimate'] / r['measured']:.2f}), {r['wall_s']:.1f} s", file=sys.stderr)
                rows.append(r)
    return rows


def table(rows: list[dict]) -> str:
    what = {"base": BASE_CASE[0], **{k: v[0] for k, v in {**CASES, **EXTRA_CASES}.items()}}
    out = [f"Measured {time.strftime('%Y-%m-%d')} on this {platform.machine()} machine (2 cores, 24 GiB), Python"
           f" {platform.python_version()} (`python benchmarks/memory_estimate.py --write`); MB = 10^6 bytes.", "",
           "| study | cells | UEs | satellites | workers | snapshots | estimate (MB) | measured peak (MB) |"
           " estimate / measured | tree PSS (MB) | tree RSS (MB) | largest driver |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        top = next((d for d in r["drivers"] if d[0] != "--workers"), r["drivers"][0])
        out.append(f"| {what[r['name']]} | {r['cells']} | {r['ues']} | {r['sats']} | {r['workers']}"
                   f" | {r['snapshots']} |"
                   f" {r['estimate'] / 1e6:.0f} | {r['measured'] / 1e6:.0f} | {r['estimate'] / r['measured']:.2f} |"
                   f" {r['pss'] / 1e6:.0f} | {r['rss'] / 1e6:.0f} | `{top[0]}` {top[2] / 1e6:.0f} MB |")
    ratios = [r["estimate"] / r["measured"] for r in rows if r["name"] in CASES]
    out += ["", f"Estimate / measured over the three study sizes (small, 2000 UEs per cell, 120 x 60 satellites):"
            f" {min(ratios):.2f} to {max(ratios):.2f}; tests/test_memcheck.py holds them within the factor 1.5"
            " of issue 14."]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--write", action="store_true", help="record the table in docs/PERFORMANCE.md")
    args = ap.parse_args(argv)
    text = table(run_all())
    print(text)
    if args.write:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from _perfdoc import write_block

        write_block(ROOT, "memory_estimate", text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
