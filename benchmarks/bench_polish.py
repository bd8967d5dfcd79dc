"""The frame polish of illumination_sca_pf_assoc (formulations/sca.py, polish_frame) on snapshot 0 of
`full_buffer` (study seed): the screened search (exact_floor = 0.01, the default) against the exact one
(exact_floor = 0, every victim in every slot), 3 passes each from the same rounded frame, then the screened
search until a pass changes nothing. The frame is the rounded best_start (no MM rounds, which take about
15 min): a worse frame than the scheme's, so the polish has more to do (docs/MODEL.md, "Letting cells change
satellite, and polishing the frame").

    python benchmarks/bench_polish.py [--write]
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

from lmcsn_opt.formulations import sca
from lmcsn_opt.formulations.illumination import frame_slots

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _snapshot0 import first_snapshot  # noqa: E402

SCENARIO = "full_buffer__seed=20241212"
ALPHA = 0.5  # the study's fairness_alpha for illumination_sca_pf_assoc


def main(write: bool) -> None:
    warnings.filterwarnings("ignore")
    t_all = time.perf_counter()
    cfg, snap = first_snapshot(SCENARIO)
    inst, links = sca.sinr_instance(snap, cfg, 2, "points", 3)
    x = sca.best_start(inst, 3, alpha=ALPHA, spread=0.2)
    S = -(-frame_slots(snap, cfg, links[inst.primary]) // 3)
    frame = sca.round_types(inst, x, S)
    start = sca.fair_value(inst, frame.T, ALPHA)
    rows = []
    for label, floor, passes in (("screened (exact_floor = 0.01)", 0.01, 3), ("exact (exact_floor = 0)", 0.0, 3),
                                 ("screened, until a pass changes nothing", 0.01, 500)):
        t0 = time.perf_counter()
        A, changes = sca.polish_frame(inst, frame, ALPHA, passes=passes, exact_floor=floor)
        wall = time.perf_counter() - t0
        v = sca.fair_value(inst, A.T, ALPHA)
        rows.append(f"| {label} | {passes if passes < 500 else 'to convergence'} | {changes} | {wall:.1f} |"
                    f" {v:.1f} | {100 * (v - start) / abs(start):+.2f} % |")
        print(rows[-1], flush=True)
    text = "\n".join([
        f"{SCENARIO}, snapshot 0: {inst.n} links of {inst.n_cells} cells, a {frame.shape[0]}-slot frame, "
        f"fairness_alpha = {ALPHA}; the rounded best_start (fair value {start:.1f}). "
        f"{time.perf_counter() - t_all:.0f} s in all.", "",
        "| search | passes | changes | wall s | fair value | gain |", "|---|---|---|---|---|---|", *rows])
    print(text)
    if write:
        from _perfdoc import write_block

        write_block(ROOT, "bench_polish", text)


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--write", action="store_true", help="record the result in docs/PERFORMANCE.md")
    main(ap.parse_args().write)
