"""The control-plane table of docs/MODEL.md ("Control plane: SSB, access and handover") from a run of the
reference study: per scenario and control-plane scheme, access success and access capacity (kpis.csv), the
interruption, the handover failures (of all handovers, in the hotspots and elsewhere, on A4 and on random
access) and the share of handovers executed before the snapshot start, from the stored control-plane records.

    lmcsn run studies/paper.toml && python benchmarks/control_plane_table.py runs/paper
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from lmcsn_opt import open_run  # noqa: E402


def rows(run_path: Path) -> list[str]:
    run = open_run(run_path)
    kp = run.kpis
    out = ["| scenario / scheme | access success (mean) | access capacity p5/p50/p95 (mean), UEs/cell/snapshot"
           " | interruption p5/p50/p95 (max), ms | handover failure (of all handovers) | failure rate, hotspots /"
           " other cells | failed on A4 / on random access | executed before the snapshot start |",
           "|---|---|---|---|---|---|---|---|"]
    for sc in run.scenarios:
        hot = np.zeros(run.scene(sc).n_cells, dtype=bool)
        hot[run.scene(sc).hotspots] = True
        for scheme in run.control_plane_schemes(sc):
            recs = run.records(sc, scheme)

            def kpi(name, col, sc=sc, scheme=scheme):
                r = kp[(kp["scenario"] == sc) & (kp["scheme"] == scheme) & (kp["kpi"] == name)]
                return float(r[col].iloc[0])

            tot = np.sum([r.ho_total for r in recs], axis=0)
            fail = np.sum([r.ho_failed for r in recs], axis=0)
            a4 = float(np.sum([r.ho_failed_a4.sum() for r in recs]))
            intr = np.concatenate([r.interruption_s for r in recs]) * 1e3
            # successful handovers (event code 3) and their start after the snapshot's start
            code = np.concatenate([r.event_code for r in recs])
            ex = np.concatenate([r.event_offset_s for r in recs])[code == 3]
            p = np.percentile(intr, [5, 50, 95]) if intr.size else [np.nan] * 3
            rate = [fail[m].sum() / max(tot[m].sum(), 1) for m in (hot, ~hot)]
            out.append(f"| {sc} / {scheme} | {kpi('access_success_probability', 'mean'):.4f} | "
                       f"{kpi('access_capacity', 'p5'):.0f} / {kpi('access_capacity', 'p50'):.0f} / "
                       f"{kpi('access_capacity', 'p95'):.0f} ({kpi('access_capacity', 'mean'):.2f}) | "
                       f"{p[0]:.0f} / {p[1]:.0f} / {p[2]:.0f} ({intr.max() if intr.size else np.nan:.0f}) | "
                       f"{100 * fail.sum() / max(tot.sum(), 1):.1f} % | {rate[0]:.2f} / {rate[1]:.3f} | "
                       f"{a4:.0f} / {fail.sum() - a4:.0f} | "
                       f"{100 * np.mean(ex < 0) if ex.size else 0:.1f} % |")
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run", nargs="?", default=str(ROOT / "runs" / "paper"))
    print("\n".join(rows(Path(ap.parse_args().run))))


if __name__ == "__main__":
    main()
