"""The full reference study against its wall-clock targets (issue: the full study in minutes).

Run:  python benchmarks/bench_study.py [--snapshots 600] [--write]
Runs, one after the other, through the CLI as a user would (`lmcsn run ... --quiet`):
1. studies/paper.toml --scenario ue100, --workers 2   (target: at most 5 min)
2. the same with --workers 1                           (target: at most 8 min; kpis.csv identical to 1.)
3. the same with full-buffer traffic, --workers 2      (target: at most 10 min)
4. studies/paper.toml, both scenarios, default workers (target: at most 10 min, report included)
and records the wall-clock time of each and the peak RSS of its largest process. With --write the
results replace the block between the BEGIN/END markers in docs/PERFORMANCE.md.
"""

from __future__ import annotations

import argparse
import filecmp
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))


def _run(args: list[str]) -> tuple[float, float]:
    """(wall seconds, peak RSS GiB of the largest process) of one `lmcsn run`, in a fresh process tree."""
    code = ("import resource, subprocess, sys, time; t = time.perf_counter();"
            " r = subprocess.run(sys.argv[1:]); dt = time.perf_counter() - t;"
            " print(dt, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20); sys.exit(r.returncode)")
    out = subprocess.run([sys.executable, "-c", code, sys.executable, "-m", "lmcsn_opt.cli", *args],
                         capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"lmcsn {' '.join(args)} failed:\n{out.stderr[-2000:]}")
    wall, rss = map(float, out.stdout.strip().splitlines()[-1].split())
    return wall, rss


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--snapshots", type=int, default=600)
    ap.add_argument("--write", action="store_true")
    args = ap.parse_args()
    n = str(args.snapshots)
    tmp = Path(tempfile.mkdtemp(prefix="bench_study_"))
    paper = ROOT / "studies" / "paper.toml"
    fb = tmp / "paper_full_buffer.toml"
    text = paper.read_text()
    assert 'model = "poisson_sessions"' in text
    fb.write_text(text.replace('model = "poisson_sessions"', 'model = "full_buffer"'))
    cases = [
        ("ue100, round robin + PF + both control-plane schemes, `--workers 2`", 300,
         ["run", str(paper), "--scenario", "ue100", "--snapshots", n, "--workers", "2", "--quiet", "--out",
          str(tmp / "w2")]),
        ("the same, `--workers 1`", 480,
         ["run", str(paper), "--scenario", "ue100", "--snapshots", n, "--workers", "1", "--quiet", "--out",
          str(tmp / "w1")]),
        ("the same with full-buffer traffic, `--workers 2`", 600,
         ["run", str(fb), "--scenario", "ue100", "--snapshots", n, "--workers", "2", "--quiet", "--out",
          str(tmp / "fb")]),
        ("both scenarios (`lmcsn run studies/paper.toml --snapshots 600`), report included", 600,
         ["run", str(paper), "--snapshots", n, "--quiet", "--out", str(tmp / "both")]),
    ]
    lines = [f"Measured {time.strftime('%Y-%m-%d')} on this 2-core machine, {n} snapshots, one run after the other"
             " (`python benchmarks/bench_study.py --write`); wall-clock time of the whole command (start-up,"
             " simulation, report), peak RSS of its largest process.", "",
             "| run | wall (m:s) | target | peak RSS (GiB) |", "|---|---|---|---|"]
    for name, target, a in cases:
        wall, rss = _run(a)
        ok = "met" if wall <= target * int(n) / 600 else "MISSED"
        lines.append(f"| {name} | {int(wall // 60)}:{wall % 60:04.1f} | {target // 60} min ({ok}) | {rss:.2f} |")
        print(lines[-1], flush=True)
    same = filecmp.cmp(tmp / "w1" / "kpis.csv", tmp / "w2" / "kpis.csv", shallow=False)
    lines += ["", f"kpis.csv of the 1-worker and 2-worker runs identical: {same}."]
    text = "\n".join(lines)
    print(text)
    if args.write:
        from _perfdoc import write_block

        write_block(ROOT, "bench_study", text)


if __name__ == "__main__":
    main()
