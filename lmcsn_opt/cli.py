"""`lmcsn` command line. Output formats are a contract: see README.md and docs/CONFIG.md.

Every bad input ends with one line "lmcsn: error: KEY = VALUE: ALLOWED" and exit code 2.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

# One BLAS/OpenMP thread per process unless the caller says otherwise, set before numpy loads: the work
# is elementwise and sparse, where BLAS threads only spin (measured: docs/PERFORMANCE.md), and worker
# processes would oversubscribe the cores.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

from .config import ConfigError, load_study
from ._memory import return_freed_memory  # noqa: E402


class Interrupted(BaseException):
    """SIGINT or SIGTERM during a run: every child process has been stopped; exit 128 + signal number."""

    def __init__(self, signum: int):
        import signal

        self.signum, self.name, self.hint = signum, signal.Signals(signum).name, ""
        super().__init__(self.name)


class _stop_on_signals:
    """Within the block (every command), SIGINT and SIGTERM raise Interrupted in the main thread, so that
    the pools' finally clauses stop their child processes (pipeline.run_group); the previous handlers are
    restored after."""

    def __enter__(self):
        import signal

        def handler(signum, frame):
            raise Interrupted(signum)

        self.old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
        return self

    def __exit__(self, *exc):
        import signal

        for s, h in self.old.items():
            signal.signal(s, h)
        return False


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2, no usage dump
        self.exit(2, f"lmcsn: error: {message}\n")


def _percentiles(x) -> dict[str, float]:
    p5, p50, p95 = np.percentile(np.asarray(x, dtype=float), [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}


def _note_short_study(study, names, n: dict, quiet: bool) -> None:
    """A study shorter than one period of the constellation's pattern over the area samples only part of its
    geometry: geometry-driven KPIs (unmet capacity, service availability) then depend on its length, unless
    time.drops spreads its snapshots over the period. One note on stderr (docs/MODEL.md, "Stationarity")."""
    from . import orbits, traffic

    short = []
    for name in names:
        cfg = study.scenario(name)
        period = orbits.pattern_period_s(cfg)
        if n[name] * cfg.time.snapshot_s < period and cfg.time.drops == 1:
            # drops suggested: no more warm-up snapshots than measured ones (docs/MODEL.md, "Drops")
            drops = min(n[name], max(2, n[name] // max(traffic.warmup_snapshots(cfg), 1)))
            short.append((name, n[name], n[name] * cfg.time.snapshot_s, period, int(np.ceil(period / cfg.time.snapshot_s)),
                          drops))
    if short and not quiet:
        name, k, dur, period, need, drops = short[0]
        more = f" (and {len(short) - 1} more scenarios)" if len(short) > 1 else ""
        print(f"lmcsn: note: scenario {name}{more}: {k} snapshots ({dur:g} s) cover less than one period of the"
              f" constellation's pattern over the area ({period:.0f} s = orbital period / satellites per plane);"
              f" geometry-driven KPIs such as unmet capacity sample part of it (--snapshots {need} or more covers"
              f" one{f'; time.drops = {drops} spreads the {k} snapshots over it' if k >= 2 else ''})", file=sys.stderr)


def _default_n(cfg, most: int) -> int:
    """A command's default snapshot count: at most ``most``, at least one per drop (time.drops)."""
    return max(cfg.time.drops, min(most, cfg.time.n_snapshots))


def _n_snapshots(arg, cfg) -> int:
    n = cfg.time.n_snapshots if arg is None else arg
    if not 1 <= n <= cfg.time.n_snapshots:
        raise ConfigError("--snapshots", n, f"an integer from 1 to time.n_snapshots ({cfg.time.n_snapshots})")
    if n < cfg.time.drops:
        raise ConfigError("--snapshots", n, f"an integer from time.drops ({cfg.time.drops}) to time.n_snapshots"
                          f" ({cfg.time.n_snapshots})")
    return n


def cmd_geometry(args) -> int:
    from . import orbits, snapshot

    cfg = load_study(args.study).scenario(args.scenario)
    n = _n_snapshots(args.snapshots, cfg)
    scene = snapshot.build_scene(cfg)
    eph = orbits.ephemeris_from_config(cfg, n)
    rows = []
    for i in range(n):
        sets, n_asset = snapshot.coverage_only(scene, eph, i)
        if not sets.ring_complete:
            print(f"lmcsn: warning: snapshot {i}: {sets.ring_missing.size} ring neighbours of the target satellites"
                  f" are not interfering satellites (ids {sets.ring_missing.tolist()[:10]})", file=sys.stderr)
        rows.append({"time_s": float(eph.times_s[i]), "target_satellites": int(sets.target.size),
                     "interfering_satellites": int(sets.interfering.size), "n_asset_coverage": _percentiles(n_asset)})
    cells = {"service": int(scene.n_cells), "broadcast": int(scene.bcells.size)}
    if args.json:
        json.dump({"cells": cells, "snapshots": rows}, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"scenario {cfg.scenario}: {cells['service']} service cells (H3 res {cfg.service_beams.h3_resolution}),"
          f" {cells['broadcast']} broadcast cells (H3 res {cfg.broadcast_beams.h3_resolution}),"
          f" propagator {cfg.constellation.propagator}")
    print(f"{'time_s':>8} {'target_satellites':>17} {'interfering_satellites':>22} "
          f"{'n_asset_p5':>10} {'n_asset_p50':>11} {'n_asset_p95':>11}")
    for r in rows:
        c = r["n_asset_coverage"]
        print(f"{r['time_s']:8.1f} {r['target_satellites']:17d} {r['interfering_satellites']:22d} "
              f"{c['p5']:10.1f} {c['p50']:11.1f} {c['p95']:11.1f}")
    return 0


def cmd_link_budget(args) -> int:
    from .link_budget import FIELDS, link_budget

    cfg = load_study(args.study).scenario(args.scenario)
    if not 0.0 < args.elevation_deg <= 90.0:
        raise ConfigError("--elevation-deg", args.elevation_deg, "a number > 0 and <= 90")
    lb = link_budget(cfg, args.elevation_deg, args.beam)
    if args.json:
        json.dump(lb, sys.stdout)
        sys.stdout.write("\n")
        return 0
    print(f"link budget: {args.beam} beam, elevation {args.elevation_deg:g} deg, altitude "
          f"{cfg.constellation.altitude_km:g} km, {cfg.radio.carrier_ghz:g} GHz")
    for k in FIELDS:
        print(f"{k:28s} {lb[k]:14.2f}")
    return 0


def _prepare_run_dir(out, study, names, schemes, n, args) -> dict | None:
    """Check the run directory before anything is written (ConfigError otherwise) and create it: a new or
    empty directory, a run of the same study (resumed with --resume, replaced without), or anything with
    --overwrite. Returns the manifest of the run found there, if any."""
    import shutil

    from .runner import all_schemes

    if args.overwrite and args.resume:
        raise ConfigError("--overwrite", True, "not together with --resume (resume keeps a run; overwrite replaces it)")
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "a directory (this path is an existing file)")
    old = None
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            old = json.loads(mpath.read_text())
        except (OSError, ValueError):
            old = {}
    if args.resume:
        if old is None:
            raise ConfigError("--resume", str(out), "a run directory with a manifest.json (start the run without --resume)")
        if not old:
            raise ConfigError("--resume", str(out), "a run directory with a readable manifest.json")
        if old.get("study_sha256") != study.sha256:
            raise ConfigError("--resume", str(out), "a run of the same study: the study file changed since the run began")
        same = (old.get("schemes") == all_schemes(schemes) and old.get("schemes_by_scenario") == (
            schemes if isinstance(schemes, dict) else None))
        if not same or old.get("scenarios") != names or old.get("snapshots_requested") != n:
            raise ConfigError("--resume", str(out), f"the same scenarios, schemes and snapshots as the run "
                              f"({old.get('scenarios')}, {old.get('schemes_by_scenario') or old.get('schemes')},"
                              f" {old.get('snapshots_requested')})")
    elif not args.overwrite and out.is_dir():
        if old is None and any(out.iterdir()):
            raise ConfigError("--out", str(out), "a new or empty directory, or a run directory of this study (it holds"
                              " other files and no manifest.json; --overwrite replaces its contents)")
        if old is not None and old.get("study_sha256") != study.sha256:
            what = f"study {old.get('study_file')!r}" if old.get("study_file") else "another study"
            raise ConfigError("--out", str(out), f"a new directory or a run of this study (it holds a run of {what};"
                              " --overwrite replaces it)")
    if args.overwrite and out.is_dir() and (old is None or old.get("study_sha256") != study.sha256):
        for child in out.iterdir():  # another study's run (or other files), replaced as asked
            shutil.rmtree(child) if child.is_dir() and not child.is_symlink() else child.unlink()
    try:
        out.mkdir(parents=True, exist_ok=True)
        probe = out / ".lmcsn-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a writable directory ({exc.strerror})") from None
    return old if old else None


def cmd_run(args) -> int:
    import datetime as dt
    import json
    import os
    import shutil
    from pathlib import Path

    from . import __version__, memcheck, report, runner, snapshot, store
    from .runner import all_schemes
    from .scheme import scheme_names

    study = load_study(args.study)
    names = list(study.scenarios) if args.scenario is None else study.select(args.scenario)
    first = study.scenario(names[0])
    if args.schemes is None:  # each scenario's own schemes.user_plane (a scenario may set its own)
        schemes = runner.study_schemes(study, names)
    else:
        schemes = [x.strip() for x in args.schemes.split(",") if x.strip()]
        known = scheme_names()
        for x in schemes:
            if x not in known:
                raise ConfigError("--schemes", x, "a comma-separated list of " + ", ".join(known))
        if not schemes or len(set(schemes)) != len(schemes):
            raise ConfigError("--schemes", args.schemes, "a non-empty comma-separated list without repeats")
    n = {name: _n_snapshots(args.snapshots if args.snapshots is not None else _default_n(study.scenario(name), 30),
                            study.scenario(name)) for name in names}
    workers = (os.cpu_count() or 1) if args.workers is None else args.workers
    if workers < 1:
        raise ConfigError("--workers", workers, "an integer >= 1")
    if args.backend == "dask":
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ConfigError("--backend", "dask", "an installed Dask: pip install 'lmcsn-opt[dask]'") from None
    elif args.scheduler is not None:
        raise ConfigError("--scheduler", args.scheduler, "only with --backend dask")
    if args.checkpoint_every < 1:
        raise ConfigError("--checkpoint-every", args.checkpoint_every, "an integer >= 1")
    if not 0 < args.connect_timeout < float("inf"):
        raise ConfigError("--connect-timeout", args.connect_timeout, "a finite number of seconds > 0")
    if args.max_memory_gb is not None and not args.max_memory_gb > 0:
        raise ConfigError("--max-memory-gb", args.max_memory_gb, "a number of GB > 0")
    for name in names:  # before any process starts or anything is written: cells exist, hotspots fit
        snapshot.target_cells(study.scenario(name))
    _note_short_study(study, names, n, args.quiet)
    if not (args.backend == "dask" and args.scheduler):  # an external cluster's workers use their own memory
        memcheck.check(study, names, schemes, workers, max_memory_gb=args.max_memory_gb, n_snapshots=n,
                       backend=args.backend)
    if args.backend == "dask" and args.scheduler:  # an unreachable scheduler: one line, before the run directory
        runner._dask_connect(args.scheduler, args.connect_timeout).close()
    out = Path(args.out if args.out else Path("runs") / first.study.name)
    old = _prepare_run_dir(out, study, names, schemes, n, args)
    out = out.resolve()  # workers (a Dask cluster too) may run elsewhere than the CLI's directory
    study_copy = out / "study.toml"
    if not args.resume:
        if old is not None:
            print(f"lmcsn: note: {out} holds {'a complete' if old.get('complete') else 'an incomplete'} run of this"
                  f" study ({', '.join(old.get('scenarios', []))}); starting afresh (--resume keeps its valid"
                  " records)", file=sys.stderr)
        store.write_manifest(out, {"study_sha256": study.sha256, "complete": False})  # before deleting anything
        for sub in ("records", "state", "figures", "export"):
            if (out / sub).is_dir():
                shutil.rmtree(out / sub)  # a fresh run: nothing of an earlier run may be read as data
        (out / "run.log").unlink(missing_ok=True)
    else:
        for tmp in out.rglob(".*.tmp"):  # a write cut short by a signal or a kill: never a record
            tmp.unlink(missing_ok=True)
    for old_f in ("kpis.csv", "kpis.md", "kpis.tex", "kpis_wide.tex", "decisions.csv", "summary.html"):
        (out / old_f).unlink(missing_ok=True)
    store.atomic_write_bytes(study_copy, Path(args.study).read_bytes())
    manifest = {"study_file": str(args.study), "study_sha256": study.sha256, "seed": first.study.seed,
                "scenarios": names, "schemes": all_schemes(schemes),
                "schemes_by_scenario": schemes if isinstance(schemes, dict) else None,
                "control_plane": list(first.schemes.control_plane), "snapshots_requested": n, "snapshots_done": {}, "workers": workers, "backend": args.backend,
                "package_version": __version__, "versions": store.versions(),
                "started_utc": dt.datetime.now(dt.timezone.utc).isoformat(), "complete": False, "files": []}
    store.write_manifest(out, manifest)
    t_sim = __import__("time").perf_counter()
    from .formulations.common import verbose_solvers

    try:
        with verbose_solvers(args.verbose):  # the solvers' own output (also in the workers): stdout or nowhere
            if args.backend == "dask":
                done = runner.run_dask(str(study_copy), names, schemes, n, str(out), bool(args.resume),
                                       args.checkpoint_every, args.quiet, args.scheduler, workers,
                                       connect_timeout_s=args.connect_timeout)
            else:
                done = runner.run_local(str(study_copy), names, schemes, n, str(out), bool(args.resume),
                                        args.checkpoint_every, args.quiet, workers)
    except Interrupted as exc:
        manifest.update(interrupted=exc.name, interrupted_utc=dt.datetime.now(dt.timezone.utc).isoformat())
        store.write_manifest(out, manifest)  # still "complete": false; the records written so far are valid
        exc.hint = f"the run in {out} is incomplete and resumable: rerun the same command with --resume"
        raise
    for d in done:
        manifest["snapshots_done"][d["scenario"]] = n[d["scenario"]]
    manifest["timings_s"] = {d["chain"]: d["timings"] for d in done}
    manifest["simulate_wall_s"] = __import__("time").perf_counter() - t_sim
    manifest["recomputed"] = [p for d in done for p in d["recomputed"]]
    store.write_manifest(out, manifest)
    t_rep = __import__("time").perf_counter()
    return_freed_memory()
    files, rows, extras = report.regenerate(out, study, names, schemes, n, results=args.results,
                                            command=" ".join(["lmcsn"] + __import__("sys").argv[1:]))
    manifest.update(files=files, complete=True, finished_utc=dt.datetime.now(dt.timezone.utc).isoformat(),
                    report_wall_s=__import__("time").perf_counter() - t_rep)
    store.write_manifest(out, manifest)
    if not args.quiet:
        print(report.kpis_markdown(rows, extras))
        print(f"wrote {out}/kpis.csv, kpis.md, kpis.tex, decisions.csv, manifest.json, run.log and"
              f" {sum(f.startswith('figures/') for f in files)} figures")
    return 0


def _results_command(args, manifest: dict) -> str:
    """The commands that regenerate a results page: the run's and this report's."""
    snaps = manifest.get("snapshots_requested") or {}
    n = sorted(set(snaps.values())) if isinstance(snaps, dict) else []
    pick = "" if manifest.get("schemes_by_scenario") else f" --schemes {','.join(manifest.get('schemes', []))}"
    run = (f"lmcsn run {manifest.get('study_file', 'STUDY')}{pick}"
           + (f" --snapshots {n[0]}" if len(n) == 1 else "") + f" --out {args.run_dir}")
    return f"{run}` then `lmcsn report {args.run_dir} --results {args.results}"


def cmd_report(args) -> int:
    import datetime as dt
    from pathlib import Path

    from . import report, results, store

    out = Path(args.run_dir)
    m, study = results.read_run_dir(out)
    try:
        return_freed_memory()
        files, rows, extras = report.regenerate(out, study, m["scenarios"], m.get("schemes_by_scenario") or m["schemes"],
                                                m["snapshots_requested"], results=args.results,
                                                command=_results_command(args, m))
    except FileNotFoundError as exc:
        raise ConfigError("RUN_DIR", str(out), f"a complete run store ({exc}); rerun with `lmcsn run ... --resume`") \
            from None
    m.update(files=files, complete=True, reported_utc=dt.datetime.now(dt.timezone.utc).isoformat())
    store.write_manifest(out, m)
    if not args.quiet:
        print(report.kpis_markdown(rows, extras))
    return 0


def cmd_export(args) -> int:
    from pathlib import Path

    from . import results

    try:  # before anything is read: pandas (and pyarrow for parquet), or one line naming the extra
        results.check_extras(args.format)
    except ImportError as exc:
        raise ConfigError("--format", args.format, str(exc)) from None
    run = results.open_run(args.run_dir)  # ConfigError (RUN_DIR) as `lmcsn report` for a bad run directory
    out = Path(args.out) if args.out else Path(args.run_dir) / "export"
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", str(out), "a directory (this path is an existing file)")
    try:
        files = results.export(run, out, args.format)
    except OSError as exc:
        raise ConfigError("--out", str(out), f"a writable directory ({exc.strerror})") from None
    if not args.quiet:
        print(f"wrote {out}/: " + ", ".join(Path(f).name for f in files))
    return 0


def cmd_solvers(args) -> int:
    from .compare import FORMULATIONS, LP_FORMULATIONS
    from .formulations.common import SOLVERS, installed_solvers
    from .formulations.illumination import SUITS

    have = installed_solvers()
    print(f"{'solver':10s} {'installed':9s} formulations")
    for s in SOLVERS:
        forms = [f for f in FORMULATIONS
                 if s in SUITS[LP_FORMULATIONS[f] if f in LP_FORMULATIONS else "milp"]]
        note = " (QP form: -eps ||x||^2 added)" if s == "osqp" else ""
        print(f"{s:10s} {'yes' if s in have else 'no':9s} {', '.join(forms)}{note}")
    return 0


def cmd_compare(args) -> int:
    import datetime as dt
    from pathlib import Path

    from . import __version__, compare, runner, store
    from .formulations.common import SOLVERS, installed_solvers

    study = load_study(args.study)
    cfg = study.scenario(args.scenario)
    forms = compare.FORMULATIONS if args.formulations is None else [x.strip() for x in args.formulations.split(",")]
    for f in forms:
        if f not in compare.FORMULATIONS:
            raise ConfigError("--formulations", f, "a comma-separated list of " + ", ".join(compare.FORMULATIONS))
    solvers = installed_solvers() if args.solvers is None else [x.strip() for x in args.solvers.split(",")]
    for s in solvers:
        if s not in SOLVERS:
            raise ConfigError("--solvers", s, "a comma-separated list of " + ", ".join(SOLVERS))
    n = _n_snapshots(args.snapshots if args.snapshots is not None else _default_n(cfg, 3), cfg)
    out = Path(args.out if args.out else Path("runs") / f"{cfg.study.name}_compare")
    out.mkdir(parents=True, exist_ok=True)
    for old in ("solvers.csv", "solvers.md", "solvers.tex"):
        (out / old).unlink(missing_ok=True)
    manifest = {"study_file": str(args.study), "study_sha256": study.sha256, "seed": cfg.study.seed,
                "scenario": cfg.scenario, "formulations": list(forms), "solvers": list(solvers),
                "snapshots_requested": n, "package_version": __version__, "versions": store.versions(),
                "started_utc": dt.datetime.now(dt.timezone.utc).isoformat(), "complete": False}
    store.write_manifest(out, manifest)
    rows = compare.compare(cfg, forms, solvers, n, progress=runner.Progress(n, f"{cfg.scenario} compare", args.quiet),
                           verbose=args.verbose)
    store.atomic_write_text(out / "solvers.csv", compare.solvers_csv(rows))
    store.atomic_write_text(out / "solvers.md", compare.solvers_markdown(rows))
    store.atomic_write_text(out / "solvers.tex", compare.solvers_latex(rows))
    manifest.update(complete=True, snapshots_done=n, files=["solvers.csv", "solvers.md", "solvers.tex"],
                    finished_utc=dt.datetime.now(dt.timezone.utc).isoformat())
    store.write_manifest(out, manifest)
    if not args.quiet:
        print(compare.solvers_markdown(rows))
    return 0


def cmd_calibrate(args) -> int:
    from pathlib import Path

    from . import calibration

    cfg = load_study(args.study).scenario(args.scenario)
    res = calibration.run(cfg)
    out = calibration.summary(cfg, res)
    fig = None
    if not args.no_figure:
        d = Path(args.out) if args.out else Path("runs") / f"{cfg.study.name}_calibrate"
        try:
            d.mkdir(parents=True, exist_ok=True)
            fig = d / "calibration_cdf.png"
            calibration.write_figure(cfg, res, fig)
        except ImportError:
            print("lmcsn: warning: matplotlib is not installed; figure skipped (pip install lmcsn-opt[plots])",
                  file=sys.stderr)
            fig = None
        except OSError as exc:
            raise ConfigError("--out", str(d), f"a writable directory ({exc.strerror})") from None
    if args.json:
        json.dump(out, sys.stdout)
        sys.stdout.write("\n")
        return 0
    c = cfg.calibration
    print(f"calibration {cfg.study.name}: {out['ues']} UEs, {out['beams']} beams ({c.serving_tiers} serving tiers,"
          f" reuse {c.frequency_reuse}), 3 dB beamwidth {out['hpbw_deg']:.3f} deg, beam spacing"
          f" {out['beam_spacing_deg']:.3f} deg")
    print(f"{'metric':<22}{'ours p5/p50/p95':>24}{'reference':>24}{'difference':>24}")
    for k, label in (("coupling_loss_db", "coupling loss (dB)"), ("sir_db", "geometry SIR (dB)"),
                     ("sinr_db", "geometry SINR (dB)")):
        ours = " / ".join(f"{out[k][q]:.1f}" for q in ("p5", "p50", "p95"))
        ref = out["reference"].get(k)
        r = " / ".join(f"{ref['reference'][q]:.1f}" for q in ("p5", "p50", "p95")) if ref else "-"
        dif = " / ".join(f"{ref['difference'][q]:+.1f}" for q in ("p5", "p50", "p95")) if ref else "-"
        print(f"{label:<22}{ours:>24}{r:>24}{dif:>24}")
    if out["source"]:
        print(f"reference: {out['source']}")
    if fig is not None:
        print(f"wrote {fig}")
    return 0


def cmd_validate(args) -> int:
    from . import validate

    if not 1 <= args.snapshots <= 600:
        raise ConfigError("--snapshots", args.snapshots, "an integer from 1 to 600 (the reference study's snapshots)")
    checks = validate.run_checks(args.snapshots, quiet=args.json)
    if args.json:
        json.dump({"snapshots": args.snapshots, "checks": validate.as_json(checks),
                   "all_passed": all(c.passed is not False for c in checks)}, sys.stdout)
        sys.stdout.write("\n")
    else:
        print(validate.markdown(checks))
    return 0 if all(c.passed is not False for c in checks) else 1


class _Help(argparse.RawDescriptionHelpFormatter):
    """Help text as written (the examples keep their lines)."""


def _sub(sub, name: str, help_: str, examples: list[str]):
    """A subcommand whose help ends with worked examples."""
    return sub.add_parser(name, help=help_, description=help_, formatter_class=_Help,
                          epilog="examples:\n" + "\n".join(f"  {e}" for e in examples))


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    p = _Parser(prog="lmcsn", description="LEO mega-constellation network toolkit: physical layer, beam illumination"
                " and scheduling schemes, KPI tables. `lmcsn command --help` for each command.",
                formatter_class=_Help, epilog="examples:\n  lmcsn run studies/paper.toml --scenario ue100 --snapshots 3\n"
                "  lmcsn validate")
    p.add_argument("--version", action="version", version=f"lmcsn {__version__}",
                   help="print the package version and exit")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser, metavar="command")
    study_help = "study TOML file (docs/CONFIG.md), e.g. studies/paper.toml"
    scen_help = "scenario of the study (default: its first)"

    g = _sub(sub, "geometry", "target/interfering satellites and N-asset coverage per snapshot",
             ["lmcsn geometry studies/paper.toml --snapshots 3", "lmcsn geometry studies/paper.toml --json"])
    g.add_argument("study", help=study_help)
    g.add_argument("--scenario", default=None, help=scen_help)
    g.add_argument("--snapshots", type=int, default=None, help="snapshots (default: all of time.n_snapshots)")
    g.add_argument("--json", action="store_true", help="machine-readable output on stdout (default: a text table)")
    g.set_defaults(func=cmd_geometry)

    lb = _sub(sub, "link-budget", "TR 38.821-style link budget at one elevation",
              ["lmcsn link-budget studies/paper.toml --elevation-deg 30",
               "lmcsn link-budget studies/paper.toml --beam broadcast --json"])
    lb.add_argument("study", help=study_help)
    lb.add_argument("--scenario", default=None, help=scen_help)
    lb.add_argument("--elevation-deg", type=float, default=90.0, help="elevation angle, degrees (default 90: nadir)")
    lb.add_argument("--beam", choices=("service", "broadcast"), default="service",
                    help="which beam's array and EIRP (default service)")
    lb.add_argument("--json", action="store_true", help="machine-readable output on stdout (default: a text table)")
    lb.set_defaults(func=cmd_link_budget)

    r = _sub(sub, "run", "simulate the user plane and write the KPI tables and figures",
             ["lmcsn run studies/paper.toml --scenario ue100 --snapshots 3 --out runs/paper",
              "lmcsn run studies/paper.toml --scenario ue100 --snapshots 3 --out runs/paper --resume",
              "lmcsn run studies/opt_vs_heuristics.toml --scenario full_buffer --schemes round_robin,illumination_sca_pf"])
    r.add_argument("study", help=study_help)
    r.add_argument("--scenario", default=None, help="one scenario, or every seed and grid point of a swept one"
                   " (default: all of the study)")
    r.add_argument("--schemes", default=None, help="comma-separated user-plane schemes, run in every scenario"
                   " (default: each scenario's schemes.user_plane)")
    r.add_argument("--snapshots", type=int, default=None, help="snapshots per scenario (default: 30, or fewer"
                   " when time.n_snapshots is smaller)")
    r.add_argument("--out", default=None, help="run directory (default runs/STUDY_NAME); it must be new, empty or"
                   " a run of the same study unless --overwrite")
    r.add_argument("--overwrite", action="store_true", help="replace whatever the run directory holds, e.g. a run"
                   " of another study (default: refuse)")
    r.add_argument("--resume", action="store_true", help="keep the valid stored snapshots of the run in --out and"
                   " compute the rest (default: start afresh)")
    r.add_argument("--quiet", action="store_true", help="no progress lines and no KPI table on stdout (default: both)")
    r.add_argument("--results", default=None, help="also write the results page to this markdown file, as `lmcsn"
                   " report --results` (default: none)")
    r.add_argument("--workers", type=int, default=None, help="consumer processes: chains of schemes sharing the"
                   " snapshots of one producer (default: all cores)")
    r.add_argument("--checkpoint-every", type=int, default=10, help="snapshots between state checkpoints (default 10)")
    r.add_argument("--max-memory-gb", type=float, default=None, help="refuse to start when the estimated peak memory"
                   " exceeds this (default: the machine's available memory)")
    r.add_argument("--backend", choices=("processes", "dask"), default="processes",
                   help="local process pool, or Dask distributed (optional extra lmcsn-opt[dask]; default processes)")
    r.add_argument("--scheduler", default=None, help="Dask scheduler address, e.g. tcp://host:8786 (default: a"
                   " LocalCluster of --workers processes)")
    r.add_argument("--connect-timeout", type=float, default=10.0, help="seconds to wait for the Dask scheduler"
                   " (default 10)")
    r.add_argument("--verbose", action="store_true", help="let the solvers print their own output (banners,"
                   " iteration logs) on stdout (default: off, hidden; also in the worker processes)")
    r.set_defaults(func=cmd_run)

    rp = _sub(sub, "report", "regenerate every table and figure of a run from its stored records",
              ["lmcsn report runs/paper", "lmcsn report runs/opt_vs_heuristics --results docs/RESULTS.md"])
    rp.add_argument("run_dir", help="a run directory written by `lmcsn run`")
    rp.add_argument("--quiet", action="store_true", help="no KPI table on stdout (default: print it)")
    rp.add_argument("--results", default=None, help="also write the results page (KPIs with 95 %% intervals across"
                    " seeds, solver table, trade-off figure) to this markdown file, e.g. docs/RESULTS.md (default: none)")
    rp.set_defaults(func=cmd_report)

    ex = _sub(sub, "export", "write a run's tables (kpis, cells, ues, control_plane, decisions) as CSV or Parquet;"
              " columns: docs/KPIS.md, \"Run tables\"",
              ["lmcsn export runs/paper", "lmcsn export runs/paper --format parquet --out /tmp/paper_tables"])
    ex.add_argument("run_dir", help="a run directory written by `lmcsn run`")
    ex.add_argument("--format", choices=("csv", "parquet"), default="csv", help="csv, or parquet (optional extra"
                    " lmcsn-opt[parquet]: pyarrow) (default csv)")
    ex.add_argument("--out", default=None, help="directory of the tables, one file per table (default RUN_DIR/export)")
    ex.add_argument("--quiet", action="store_true", help="no list of the files written on stdout (default: print it)")
    ex.set_defaults(func=cmd_export)

    c = _sub(sub, "compare", "formulations x solvers on the same snapshots: solvers.csv/md/tex",
             ["lmcsn compare studies/paper.toml --snapshots 1", "lmcsn compare studies/paper.toml --solvers clarabel,highs"])
    c.add_argument("study", help=study_help)
    c.add_argument("--scenario", default=None, help=scen_help)
    c.add_argument("--formulations", default=None, help="comma-separated formulations (default: all)")
    c.add_argument("--solvers", default=None, help="comma-separated: clarabel,osqp,highs,scs (default: the installed"
                   " ones)")
    c.add_argument("--snapshots", type=int, default=None, help="snapshots (default 3)")
    c.add_argument("--out", default=None, help="output directory (default runs/STUDY_NAME_compare)")
    c.add_argument("--quiet", action="store_true", help="no progress and no table on stdout (default: both)")
    c.add_argument("--verbose", action="store_true", help="let the solvers print their own output (banners,"
                   " iteration logs) on stdout (default: off, hidden)")
    c.set_defaults(func=cmd_compare)

    cb = _sub(sub, "calibrate", "TR 38.821 single-satellite calibration: coupling loss, SIR, SINR",
              ["lmcsn calibrate studies/tr38821_sc9.toml", "lmcsn calibrate studies/tr38821_sc10.toml --json --no-figure"])
    cb.add_argument("study", help="a calibration study, e.g. studies/tr38821_sc9.toml")
    cb.add_argument("--scenario", default=None, help=scen_help)
    cb.add_argument("--json", action="store_true", help="machine-readable output on stdout (default: a text table)")
    cb.add_argument("--out", default=None, help="directory of the CDF figure (default runs/STUDY_NAME_calibrate)")
    cb.add_argument("--no-figure", action="store_true", help="skip the CDF figure (default: write it)")
    cb.set_defaults(func=cmd_calibrate)

    v = _sub(sub, "validate", "every published number the project reproduces, ours beside it, pass/fail",
             ["lmcsn validate", "lmcsn validate --snapshots 12 --json"])
    v.add_argument("--snapshots", type=int, default=6, help="snapshots of the reference study (default 6)")
    v.add_argument("--json", action="store_true", help="machine-readable output on stdout (default: a markdown table)")
    v.set_defaults(func=cmd_validate)

    sv = _sub(sub, "solvers", "installed cvxpy solvers and the formulations each can take", ["lmcsn solvers"])
    sv.set_defaults(func=cmd_solvers)
    return p


def main(argv=None) -> int:
    from ._memory import keep_freed_memory

    args = build_parser().parse_args(argv)
    keep_freed_memory()
    try:
        with _stop_on_signals():  # SIGINT / SIGTERM: a clean stop (children stopped, one line, 128 + signal)
            return args.func(args)
    except ConfigError as exc:
        print(f"lmcsn: error: {exc}", file=sys.stderr)
        return 2
    except (Interrupted, KeyboardInterrupt) as exc:
        signum = exc.signum if isinstance(exc, Interrupted) else 2
        hint = getattr(exc, "hint", "")
        print(f"lmcsn: stopped by {'SIGINT' if signum == 2 else 'SIGTERM'}" + (f"; {hint}" if hint else ""),
              file=sys.stderr)
        return 128 + signum


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
