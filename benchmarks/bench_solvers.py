"""Solver comparison on the paper study (issue: formulations): every formulation on every installed
solver on the same snapshots; the summary table goes to docs/PERFORMANCE.md with --write.

Run:  python benchmarks/bench_solvers.py [--snapshots 3] [--write]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from lmcsn_opt import compare, config  # noqa: E402
from lmcsn_opt.freed_memory import keep_freed_memory  # noqa: E402
from lmcsn_opt.solvers import installed_solvers  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=3)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    keep_freed_memory()
    cfg = config.load_study(ROOT / "studies" / "paper.toml").scenario("ue100")
    t0 = time.perf_counter()
    rows = compare.compare(cfg, compare.formulations(), installed_solvers(), args.snapshots)
    total = time.perf_counter() - t0
    compile_s = [r["compile_s"] for r in rows if r["status"] == "optimal"]
    text = (f"Paper study, scenario ue100, {args.snapshots} snapshots (7047 target links, 4503 clique rows per"
            f" snapshot; the MILP on a 150-cell sub-instance), {total:.0f} s in all. Median compile time of an"
            f" optimal solve (cvxpy build + canonicalisation; rebuilt each snapshot because the visible links"
            f" change): {sorted(compile_s)[len(compile_s) // 2]:.2f} s.\n\n" + compare.solvers_markdown(rows)
            .split("\n", 4)[4])
    print(text)
    if args.write:
        from _perfdoc import write_block

        write_block(ROOT, "bench_solvers", text)


if __name__ == "__main__":
    main()
