"""The main job of the README, `lmcsn run studies/paper.toml`, from a clean clone (issue 29: at most 30 s wall).

Run:  python benchmarks/bench_main_job.py [--repeats 2] [--clones 1] [--write]
Clones this repository's HEAD into a temporary directory, installs it there without dependencies into a virtual
environment that sees this interpreter's packages (so the numba loops are compiled afresh, as after a user's
install), and runs the main job ``--repeats`` times: the first from the clean clone, the later ones with the
compiled loops cached. For each run: the wall and CPU time of the command (its process tree), the simulation's
and the report's wall time and each simulation process's CPU (manifest.json), and the disk the run takes. With
--write the table replaces the block between the BEGIN/END markers in docs/PERFORMANCE.md.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _perfdoc import write_block  # noqa: E402


def machine() -> str:
    """This machine in a few words: CPU model, cores, memory."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem_gb = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30
    return f"{os.cpu_count()} cores of {model}, {mem_gb:.0f} GB"


def disk_mb(path: Path) -> float:
    """Megabytes of the files under path."""
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6


def timed(cmd: list, cwd: Path) -> tuple[float, float]:
    """(wall s, CPU s of the process tree) of a command that must succeed."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(map(str, cmd))} failed:\n{r.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bench_clone(repeats: int) -> list[dict]:
    """The main job ``repeats`` times in a fresh clone of HEAD and a fresh virtual environment: the first run
    from the clean clone, the later ones with the compiled loops cached."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        clone, venv = Path(tmp) / "clone", Path(tmp) / "venv"
        subprocess.run(["git", "clone", "-q", str(ROOT), str(clone)], check=True)
        subprocess.run([sys.executable, "-m", "venv", "--system-site-packages", str(venv)], check=True)
        subprocess.run([str(venv / "bin" / "pip"), "install", "-q", "--no-deps", "-e", str(clone)], check=True,
                       capture_output=True)
        for k in range(repeats):
            cmd = [str(venv / "bin" / "lmcsn"), "run", "studies/paper.toml", "--quiet"] + (["--overwrite"] if k else [])
            wall, cpu = timed(cmd, clone)
            m = json.loads((clone / "runs" / "paper" / "manifest.json").read_text())
            procs: dict = {}  # chains that share a process (its "process" id) are one entry: that process's CPU
            for name, t in m["timings_s"].items():
                key = t.get("process", name)
                label = procs.get(key, ("", 0.0))[0]
                procs[key] = ((label + " + " if label else "") + name,
                              t.get("cpu_user_s", 0.0) + t.get("cpu_sys_s", 0.0))
            procs = dict(procs.values())
            rows.append({"run": "from the clean clone" if k == 0 else "again (compiled loops cached)", "wall": wall,
                         "cpu": cpu, "sim": m["simulate_wall_s"], "report": m["report_wall_s"], "procs": procs,
                         "disk": disk_mb(clone / "runs" / "paper")})
            print(f"{rows[-1]['run']}: {wall:.1f} s wall, {cpu:.1f} CPU-s", file=sys.stderr)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2, help="runs of the main job per clone (the first from the clean"
                    " clone)")
    ap.add_argument("--clones", type=int, default=1, help="fresh clones, one after the other (the machine's speed"
                    " varies: each adds a clean-clone run to the table)")
    ap.add_argument("--write", action="store_true", help="write the table into docs/PERFORMANCE.md")
    args = ap.parse_args()
    head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True,
                          text=True).stdout.strip()
    rows = [r for _ in range(args.clones) for r in bench_clone(args.repeats)]
    lines = [f"`lmcsn run studies/paper.toml` (both scenarios, round robin, both control-plane schemes, 30 snapshots"
             f" after 6 warm-up snapshots, default workers) at {head}, on {machine()}, {args.clones} clean clone(s)"
             f" one after the other, `python benchmarks/bench_main_job.py --clones {args.clones} --write`:", "",
             "| run | wall s | CPU s | simulate wall s | report wall s | disk MB |", "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['run']} | {r['wall']:.1f} | {r['cpu']:.1f} | {r['sim']:.1f} | {r['report']:.1f} |"
                     f" {r['disk']:.0f} |")
    clean = [r["wall"] for r in rows if r["run"].startswith("from")]
    cached = [r["wall"] for r in rows if not r["run"].startswith("from")]
    lines += ["", f"From a clean clone {min(clean):.1f} to {max(clean):.1f} s"
              + (f"; with the loops cached {min(cached):.1f} to {max(cached):.1f} s" if cached else "") + ".",
              "", "CPU seconds of each simulation process (manifest `timings_s`, the last run): "
              + "; ".join(f"{name} {cpu:.1f}" for name, cpu in rows[-1]["procs"].items()) + "."]
    text = "\n".join(lines)
    print(text)
    if args.write:
        write_block(ROOT, "bench_main_job", text)


if __name__ == "__main__":
    main()
