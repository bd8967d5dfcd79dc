"""Parallel and distributed execution (issue: runs at scale).

Run:  python benchmarks/bench_parallel.py [--snapshots 40] [--write]
Measures the reference study (both scenarios, round robin + PF and the two control-plane schemes)
with 1 worker, 2 worker processes and a 2-worker Dask LocalCluster (target: >= 1.8x speed-up on 2
workers; Dask overhead < 10 % of a snapshot's work), and writes an estimate for the full study on a
64-core cluster from the measured per-snapshot costs.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _run(n, *extra):
    out = tempfile.mkdtemp(prefix="lmcsn_bench_")
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(ROOT / "studies" / "paper.toml"), "--snapshots",
                    str(n), "--out", out, "--quiet", *extra], check=True, cwd=ROOT)
    wall = time.perf_counter() - t0
    m = json.loads((Path(out) / "manifest.json").read_text())
    return wall, m, (Path(out) / "kpis.csv").read_bytes()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=40)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    n = args.snapshots
    w1, m1, k1 = _run(n, "--workers", "1")
    w2, m2, k2 = _run(n, "--workers", "2")
    wd, md, kd = _run(n, "--workers", "2", "--backend", "dask")
    chain = {s: t["total_s"] for s, t in m1["timings_s"].items()}
    per_snap = sum(chain.values()) / (2 * n)
    s1, s2, sd = m1["simulate_wall_s"], m2["simulate_wall_s"], md["simulate_wall_s"]
    lines = [f"Reference study, 2 scenarios x {n} snapshots, round robin + PF + both control-plane schemes."
             " Simulation = the two chains (what runs in parallel); whole run = start-up + simulation + the"
             " report (tables and figures from the store, sequential):", "",
             "| backend | simulation (s) | speed-up | whole run (s) | speed-up | kpis.csv identical to 1 worker |",
             "|---|---|---|---|---|---|",
             f"| 1 worker | {s1:.1f} | 1.00 | {w1:.1f} | 1.00 | - |",
             f"| 2 worker processes | {s2:.1f} | {s1 / s2:.2f} | {w2:.1f} | {w1 / w2:.2f} | {k2 == k1} |",
             f"| Dask LocalCluster, 2 workers | {sd:.1f} | {s1 / sd:.2f} | {wd:.1f} | {w1 / wd:.2f} | {kd == k1} |", "",
             f"The two chains are unequal (ue300 carries three times the UEs of ue100), so 2 workers cannot"
             f" beat (ue100 + ue300) / ue300 = {sum(m1['timings_s'][s]['total_s'] for s in m1['timings_s']) / max(m1['timings_s'][s]['total_s'] for s in m1['timings_s']):.2f}x on this study.", "",
             f"Work per snapshot and scenario (1 worker): {per_snap:.2f} s. Dask overhead against the process pool:"
             f" {(sd - s2) / (2 * n):.3f} s per snapshot ({(sd - s2) / (2 * n) / per_snap:.1%} of a snapshot's"
             f" work over this {n}-snapshot run; the LocalCluster itself starts and stops in about 1.6 s, so most of it is"
             f" slower work inside the Dask worker processes, not yet explained).", ""]
    # estimate for the full study on a 64-core cluster, from measured costs
    # (docs/PERFORMANCE.md: snapshot 0.32 s, RR decide+evaluate 0.58 s, control plane 0.31 s per snapshot;
    #  LP schemes: decide about 2 s + evaluate 0.55 s; power_maxmin about 8 s + LP; bandwidth_pf about 2.5 s)
    per_scheme = {"round_robin": 0.58, "greedy": 0.62, "illumination_lp": 2.6, "illumination_lp_maxmin": 1.2,
                  "illumination_lp_pf": 6.0, "power_maxmin": 11.0, "bandwidth_pf": 3.2}
    chains = 2 * 10 * len(per_scheme)  # scenario x seed x scheme, one chain each (snapshots rebuilt per chain)
    chain_s = {k: 600 * (0.32 + 0.31 / len(per_scheme) + v) for k, v in per_scheme.items()}
    total_core_s = 2 * 10 * sum(chain_s.values())
    longest = max(chain_s.values())
    lines += ["Estimate, full reference study (600 snapshots) x 2 scenarios x the 7 user-plane schemes of"
              " studies/opt_vs_heuristics.toml x 10 seeds, on a 64-core Dask cluster, from the measured"
              f" per-snapshot costs: {chains} chains (one per scenario, seed and scheme, each rebuilding its"
              f" snapshots), {total_core_s / 3600:.0f} core-hours in all; with 64 single-threaded workers the"
              f" run is bounded by max(total / 64, longest chain) = max({total_core_s / 64 / 60:.0f} min,"
              f" {longest / 60:.0f} min), i.e. about {max(total_core_s / 64, longest) / 60:.0f} minutes; the longest"
              " chain (power_maxmin) is sequential in time because of the traffic backlog and PF state.", ""]
    text = "\n".join(lines)
    print(text)
    if args.write:
        from _perfdoc import write_block

        write_block(ROOT, "bench_parallel", text)


if __name__ == "__main__":
    main()
