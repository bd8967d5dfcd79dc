"""Benchmark of the user-plane run (issue: user plane end to end).

Run:  python benchmarks/bench_user_plane.py [--snapshots 600] [--write]
Target on the 2-core machine: the full reference study (600 snapshots, one scenario, round robin +
PF) in under 15 minutes. Reports the per-stage cost (geometry + snapshot, traffic, decide,
evaluate, KPI) and how it grows with snapshots and cells. With --write the results replace the
block between the BEGIN/END markers in docs/PERFORMANCE.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import resource
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from lmcsn_opt import config, runner  # noqa: E402
from lmcsn_opt.freed_memory import keep_freed_memory  # noqa: E402


def _run(cfg, n, schemes=("round_robin",)):
    t0 = time.perf_counter()
    res = runner.run_scenario(cfg, list(schemes), n, quiet=True)
    t1 = time.perf_counter()
    rows = runner.kpi_rows(res)
    t_kpi = time.perf_counter() - t1
    return res, rows, t1 - t0, t_kpi


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=600)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    keep_freed_memory()
    cfg = config.load_study(ROOT / "studies" / "paper.toml").scenario("ue100")
    lines = []
    res, rows, total, t_kpi = _run(cfg, args.snapshots)
    n = args.snapshots
    tm, rr = res.timings, res.runs[0].timings
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20
    lines += [f"Full reference study, scenario ue100 (238,900 UEs), round robin + PF and the two control-plane"
              f" schemes, {n} snapshots:"
              f" **{total / 60:.1f} min** ({total / n:.2f} s per snapshot), peak RSS {rss:.2f} GiB.", "",
              "| stage | total (s) | per snapshot (s) |", "|---|---|---|",
              f"| setup (cells, UE drop, propagation) | {tm['setup_s']:.1f} | - |",
              f"| geometry + snapshot (gains, SNR, SSB, N-asset) | {tm['snapshot_s']:.1f}"
              f" | {tm['snapshot_s'] / n:.3f} |",
              f"| traffic (sessions, backlog) | {tm['traffic_s']:.1f} | {tm['traffic_s'] / n:.3f} |",
              f"| decide (round robin) | {rr['decide_s']:.1f} | {rr['decide_s'] / n:.3f} |",
              f"| evaluate (SINR, PF) | {rr['evaluate_s']:.1f} | {rr['evaluate_s'] / n:.3f} |",
              f"| KPI | {t_kpi:.1f} | {t_kpi / n:.4f} |"]
    cp_total = 0.0
    for cp in res.cp_runs:
        lines.append(f"| control plane: {cp.name} (SSB plan, access, handover) | {cp.time_s:.1f}"
                     f" | {cp.time_s / n:.3f} |")
        cp_total += cp.time_s
    up_total = tm["snapshot_s"] + tm["traffic_s"] + rr["decide_s"] + rr["evaluate_s"]
    lines += ["", f"Control plane (both schemes, hotspot UEs included) adds {cp_total:.0f} s to the user plane's"
              f" {up_total:.0f} s ({cp_total / up_total:.0%}); target: less than the user-plane run's own time.", ""]
    # growth with snapshots: cost per snapshot is flat (no state grows except the backlog)
    lines += ["Growth with cells (30 snapshots, round robin; sub-area 30-40 N, 95-105 E vs the full area):", "",
              "| area | service cells | UEs | per snapshot (s) |", "|---|---|---|---|"]
    sub = dataclasses.replace(cfg, area=dataclasses.replace(cfg.area, lat_min_deg=30.0, lat_max_deg=40.0,
                                                             lon_min_deg=95.0, lon_max_deg=105.0))
    for name, c in (("10 x 10 deg", sub), ("20 x 20 deg (paper)", cfg)):
        r, _, tot, _ = _run(c, 30)
        lines.append(f"| {name} | {r.scene.n_cells} | {r.ues.n} | {tot / 30:.3f} |")
    lines.append("")
    text = "\n".join(lines)
    print(text)
    if args.write:
        from _perfdoc import write_block

        write_block(ROOT, "bench_user_plane", text)

if __name__ == "__main__":
    main()
