"""Reports: KPI tables (CSV, Markdown, LaTeX) and figures (CDFs, cell maps, required vs offered)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from . import kpi, seeds
from .store import atomic_write_bytes, atomic_write_text

CSV_HEADER = ("scenario", "scheme", "kpi", "unit", "p5", "p50", "p95", "mean", "n")
KPI_LABELS = {
    "n_asset_coverage": "N-asset coverage", "area_traffic_capacity": "Area traffic capacity (full buffer)",
    "served_traffic_density": "Served traffic density", "spectral_efficiency": "Spectral efficiency (full buffer)",
    "user_spectral_efficiency": "User spectral efficiency (full buffer)",
    "unmet_capacity_total": "Unmet capacity, total over target cells",
    "service_availability": "Service availability", "peak_data_rate": "Peak data rate",
    "user_experienced_data_rate": "User experienced data rate", "unmet_capacity": "Unmet capacity per cell",
    "energy_efficiency": "Energy efficiency", "user_plane_latency": "User-plane latency",
    "control_plane_latency": "Control-plane latency", "access_success_probability": "Access success probability",
    "access_capacity": "Access capacity", "mobility_interruption_time": "Mobility interruption time",
    "handover_failure_rate": "Handover failure rate",
}


def _fmt(x, digits=4) -> str:
    if isinstance(x, str):
        return x
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    if x is None or not np.isfinite(x):
        return "nan"
    return f"{x:.{digits}g}"


def t_interval(values, level: float = 0.95) -> tuple[float, float, float]:
    """(mean, low, high): Student-t confidence interval of the mean of the finite values (fewer than 2:
    the interval is nan; none: all nan)."""
    from scipy.stats import t as student_t

    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return np.nan, np.nan, np.nan
    if v.size < 2:
        return float(v.mean()), np.nan, np.nan
    half = student_t.ppf(0.5 + level / 2, v.size - 1) * v.std(ddof=1) / np.sqrt(v.size)
    return float(v.mean()), float(v.mean() - half), float(v.mean() + half)


def seed_ci(rows: list[dict], level: float = 0.95) -> list[tuple[float, float]]:
    """Student-t confidence interval of the mean across seeds, per row: rows that differ only in the
    seed (same base scenario, other grid values, scheme and KPI) form a group; fewer than 2 seeds: nan."""

    def key(r):
        g = r.get("grid") or {}
        base = r.get("base", r["scenario"])
        return (base, tuple((k, v) for k, v in g.items() if k != "seed"), r["scheme"], r["kpi"])

    groups: dict = {}
    for i, r in enumerate(rows):
        if "seed" in (r.get("grid") or {}):
            groups.setdefault(key(r), []).append(i)
    out = [(np.nan, np.nan)] * len(rows)
    for idx in groups.values():
        _, lo, hi = t_interval([rows[i]["mean"] for i in idx], level)
        if np.isfinite(lo):
            for i in idx:
                out[i] = (lo, hi)
    return out


def grid_keys(rows: list[dict]) -> list[str]:
    keys: list[str] = []
    for r in rows:
        for k in (r.get("grid") or {}):
            if k not in keys:
                keys.append(k)
    return keys


def kpis_csv(rows: list[dict]) -> str:
    """kpis.csv: scenario,scheme,kpi,unit,p5,p50,p95,mean,n, then ci_low,ci_high (95 % across seeds of a
    sweep, nan otherwise), then one column per sweep key."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    gk = grid_keys(rows)
    w.writerow(list(CSV_HEADER) + ["ci_low", "ci_high"] + gk)
    for r, (lo, hi) in zip(rows, seed_ci(rows)):
        g = r.get("grid") or {}
        w.writerow([r["scenario"], r["scheme"], r["kpi"], r["unit"]] + [_fmt(r[k], 6) for k in ("p5", "p50", "p95", "mean")]
                   + [r["n"], _fmt(lo, 6), _fmt(hi, 6)] + [g.get(k, "") for k in gk])
    return buf.getvalue()


def _blocks(rows):
    out = {}
    for r in rows:
        out.setdefault((r["scenario"], r["scheme"]), []).append(r)
    return out


def kpis_markdown(rows: list[dict], extras: dict | None = None) -> str:
    lines = ["# KPI table", "", "Percentiles over cells (or UEs) and snapshots; see docs/KPIS.md for every definition.", ""]
    for (scen, sch), rs in _blocks(rows).items():
        lines += [f"## {scen} / {sch}", "", "| KPI | unit | 5% | 50% | 95% | mean | n |", "|---|---|---|---|---|---|---|"]
        for r in rs:
            lines.append(f"| {KPI_LABELS.get(r['kpi'], r['kpi'])} | {r['unit']} | {_fmt(r['p5'])} | {_fmt(r['p50'])} |"
                         f" {_fmt(r['p95'])} | {_fmt(r['mean'])} | {r['n']} |")
        if extras and (scen, sch) in extras:
            for label, s in extras[(scen, sch)].items():
                lines.append(f"| {label} | {s['unit']} | {_fmt(s['p5'])} | {_fmt(s['p50'])} | {_fmt(s['p95'])} |"
                             f" {_fmt(s['mean'])} | {s['n']} |")
        lines.append("")
    return "\n".join(lines)


def _tex(s: str) -> str:
    return (s.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")
            .replace("^2", r"$^2$").replace("#", r"\#"))


def kpis_latex(rows: list[dict], extras: dict | None = None) -> str:
    """A booktabs table: KPIs as rows, 5/50/95 % and mean as columns, one block per scenario and scheme."""
    lines = [r"% requires \usepackage{booktabs}", r"\begin{tabular}{llrrrr}", r"\toprule",
             r"KPI & Unit & 5\% & 50\% & 95\% & Mean \\"]
    for (scen, sch), rs in _blocks(rows).items():
        lines += [r"\midrule", rf"\multicolumn{{6}}{{l}}{{\textbf{{{_tex(scen)} / {_tex(sch)}}}}} \\", r"\midrule"]
        items = [(KPI_LABELS.get(r["kpi"], r["kpi"]), r) for r in rs]
        if extras and (scen, sch) in extras:
            items += list(extras[(scen, sch)].items())
        for label, r in items:
            lines.append(f"{_tex(label)} & {_tex(r['unit'])} & {_fmt(r['p5'])} & {_fmt(r['p50'])} & {_fmt(r['p95'])}"
                         rf" & {_fmt(r['mean'])} \\")
    lines += [r"\bottomrule", r"\end{tabular}", ""]
    return "\n".join(lines)


DECISION_HEADER = ("scenario", "scheme", "snapshot", "solver", "status", "objective", "bound", "gap", "compile_s",
                   "solve_s", "iterations", "rounds", "stop")


def decisions_csv(rows: list[dict]) -> str:
    """How every snapshot's decision was made (heuristic, or solver status incl. fallbacks)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DECISION_HEADER)
    for r in rows:
        ob, bd = r.get("objective", np.nan), r.get("bound", np.nan)
        gap = (bd - ob) / abs(bd) if np.isfinite(ob) and np.isfinite(bd) and bd != 0 else np.nan
        r = {"rounds": 0, "stop": "", **r, "gap": gap}
        w.writerow([_fmt(r[h], 6) if isinstance(r[h], float) else r[h] for h in DECISION_HEADER])
    return buf.getvalue()


def write_tables(out: Path, rows: list[dict], extras: dict | None = None) -> list[str]:
    atomic_write_text(out / "kpis.csv", kpis_csv(rows))
    atomic_write_text(out / "kpis.md", kpis_markdown(rows, extras))
    atomic_write_text(out / "kpis.tex", kpis_latex(rows, extras))
    return ["kpis.csv", "kpis.md", "kpis.tex"]


# --- figures ------------------------------------------------------------------

def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def cdf_points(x_sorted: np.ndarray, n_max: int = 4000):
    """(x, F(x)) of the empirical CDF of sorted samples, at most n_max of its steps (evenly spaced in rank,
    the first and last included): a figure of 40 M samples drawn from 4000 of them looks the same and
    does not hold gigabytes of plot paths."""
    n = x_sorted.size
    idx = np.unique(np.round(np.linspace(0, n - 1, min(n, n_max))).astype(np.int64)) if n else np.zeros(0, np.int64)
    return x_sorted[idx], (idx + 1) / n


def _save(fig, path: Path, dpi: int = 110, bbox_inches: str | None = "tight") -> None:
    """A figure as PNG, written atomically (complete or absent)."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches=bbox_inches)
    atomic_write_bytes(path, buf.getvalue())


def _cell_polys(scene):
    from . import cells as cellmod

    return [cellmod.boundary_deg(c)[:, ::-1] for c in scene.cells]  # (lon, lat)


def write_study_figures(out: Path, curves) -> list[str]:
    """Figures across the scenarios of a run: CDF of access capacity per cell for every control-plane
    scheme and every UE density (scenario). curves: [(scenario, control-plane scheme, sorted samples)]."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6, 4))
    for scen, name, x in curves:
        if x.size:
            ax.plot(*cdf_points(x), label=f"{scen} / {name}")
    ax.set_xlabel("successfully accessed UEs per cell per snapshot")
    ax.set_ylabel("CDF")
    ax.set_title("access capacity")
    ax.grid(True, alpha=0.3)
    ax.legend()
    _save(fig, out / "figures" / "cdf_access_capacity.png")
    plt.close(fig)
    return ["figures/cdf_access_capacity.png"]


def sampled_cells(scene, n: int = 10) -> np.ndarray:
    """Cells for the required-vs-offered figure: up to half hotspots, the rest random (seeded)."""
    rng = seeds.rng_for(scene.cfg.study.seed, seeds.SCENE, seeds.FIGURE_CELLS)
    hot = scene.hotspots[: n // 2]
    rest = np.setdiff1d(np.arange(scene.n_cells), scene.hotspots)
    pick = rng.choice(rest, size=min(n - hot.size, rest.size), replace=False)
    return np.concatenate([hot, np.sort(pick)])


def write_figures(out: Path, result) -> list[str]:
    """CDF of per-UE experienced rate per scheme; maps of service availability and unmet capacity;
    required vs offered rate for 10 sampled cells (hotspots included)."""
    plt = _plt()
    from matplotlib.collections import PolyCollection

    fig_dir = out / "figures"
    scen = result.cfg.scenario
    written = []
    fig, ax = plt.subplots(figsize=(6, 4))
    positive = False
    for run in result.runs:
        x = kpi.user_experienced_data_rate(run.records, np.float32)  # a figure: float32, sorted in place
        x.sort()
        if x.size:
            ax.plot(*cdf_points(x), label=run.name)
            positive = positive or bool(x[-1] > 0)
    if positive:  # a log axis needs a positive rate (a snapshot without a satellite over the area has none)
        ax.set_xscale("log")
    ax.set_xlabel("user experienced data rate (Mbit/s)")
    ax.set_ylabel("CDF")
    ax.set_title(f"{scen}: per-UE experienced rate")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    _save(fig, fig_dir / f"cdf_ue_rate_{scen}.png")
    plt.close(fig)
    written.append(f"figures/cdf_ue_rate_{scen}.png")
    polys = _cell_polys(result.scene)

    def cell_map(vals, label, fname):
        fig, ax = plt.subplots(figsize=(6.5, 5.5))
        pc = PolyCollection(polys, array=np.asarray(vals, dtype=float), cmap="viridis", edgecolors="none")
        ax.add_collection(pc)
        ax.autoscale_view()
        ax.set_aspect(1 / np.cos(np.deg2rad(np.mean(result.scene.cell_lat_deg))))
        ax.set_xlabel("longitude (deg)")
        ax.set_ylabel("latitude (deg)")
        ax.set_title(f"{scen}: {label}", fontsize=10)
        fig.colorbar(pc, ax=ax, label=label)
        _save(fig, out / fname)
        plt.close(fig)
        written.append(fname)

    def cdf(curves, xlabel, title, fname, log=False):
        fig, ax = plt.subplots(figsize=(6, 4))
        for name, x in curves:
            x = np.sort(np.asarray(x, dtype=float)[np.isfinite(x)])
            if x.size:
                ax.plot(*cdf_points(x), label=name)
        if log:
            ax.set_xscale("symlog", linthresh=1.0)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("CDF")
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend()
        _save(fig, out / fname)
        plt.close(fig)
        written.append(fname)

    for cp in result.cp_runs:
        att = np.sum([r.ra_attempts for r in cp.records], axis=0)
        ok = np.sum([r.ra_success for r in cp.records], axis=0)
        tot = np.sum([r.ho_total for r in cp.records], axis=0)
        bad = np.sum([r.ho_failed for r in cp.records], axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            if cp.name == "nearest":
                cell_map(ok / att, f"{cp.name}: access success probability", f"figures/map_access_success_{scen}_{cp.name}.png")
            if cp.name == "ssb_plan_nearest":
                cell_map(bad / tot, f"{cp.name}: handover failure rate", f"figures/map_handover_failure_{scen}_{cp.name}.png")
    if result.cp_runs:
        cdf([(cp.name, kpi.access_capacity(cp.records)) for cp in result.cp_runs], "successfully accessed UEs per cell per snapshot",
            f"{scen}: access capacity", f"figures/cdf_access_capacity_{scen}.png")
        cdf([(cp.name, kpi.mobility_interruption_time(cp.records)) for cp in result.cp_runs], "mobility interruption time (ms)",
            f"{scen}: mobility interruption time", f"figures/cdf_interruption_{scen}.png")
    if result.runs:
        curves = []
        for run in result.runs:
            u = kpi.unmet_capacity(run.records)
            curves.append((run.name, u[np.isfinite(u)]))
        cdf(curves, "unmet capacity per cell (Mbit/s)", f"{scen}: unmet capacity per cell across schemes",
            f"figures/cdf_unmet_capacity_{scen}.png", log=True)
    for run in result.runs:
        avail = np.mean([r.lit_share for r in run.records], axis=0)
        unmet = np.mean([np.where(np.isinf(r.cell_required_bps), np.nan,
                                  np.maximum(r.cell_required_bps - r.cell_offered_bps, 0)) / 1e6
                         for r in run.records], axis=0)
        for name, vals, label in (("service_availability", avail, "service availability"),
                                  ("unmet_capacity", unmet, "mean unmet capacity (Mbit/s)")):
            fig, ax = plt.subplots(figsize=(6.5, 5.5))
            pc = PolyCollection(polys, array=vals, cmap="viridis", edgecolors="none")
            ax.add_collection(pc)
            ax.autoscale_view()
            ax.set_aspect(1 / np.cos(np.deg2rad(np.mean(result.scene.cell_lat_deg))))
            ax.set_xlabel("longitude (deg)")
            ax.set_ylabel("latitude (deg)")
            ax.set_title(f"{scen} / {run.name}: {label}")
            fig.colorbar(pc, ax=ax, label=label)
            fname = f"figures/map_{name}_{scen}_{run.name}.png"
            _save(fig, out / fname)
            plt.close(fig)
            written.append(fname)
        cells = sampled_cells(result.scene)
        t = np.array([r.time_s for r in run.records])
        req = np.array([r.cell_required_bps[cells] for r in run.records]) / 1e6
        off = np.array([r.cell_offered_bps[cells] for r in run.records]) / 1e6
        fig, axes = plt.subplots(2, 5, figsize=(15, 5.5), sharex=True)
        hot = set(result.scene.hotspots.tolist())
        for j, ax in enumerate(axes.ravel()[: cells.size]):
            ax.plot(t, req[:, j], label="required")
            ax.plot(t, off[:, j], "--", label="offered")
            ax.set_title(f"cell {cells[j]}{' (hotspot)' if cells[j] in hot else ''}", fontsize=9)
            ax.grid(True, alpha=0.3)
        axes[0, 0].legend(fontsize=8)
        for ax in axes[1]:
            ax.set_xlabel("time (s)")
        axes[0, 0].set_ylabel("Mbit/s")
        axes[1, 0].set_ylabel("Mbit/s")
        fig.suptitle(f"{scen} / {run.name}: required vs offered rate")
        fname = f"figures/required_vs_offered_{scen}_{run.name}.png"
        _save(fig, out / fname)
        plt.close(fig)
        written.append(fname)
    return written


def summary_html(out: Path, rows: list[dict], extras: dict | None, figures: list[str]) -> str:
    """A one-page HTML summary: the KPI table of every block and every figure embedded (base64 PNG)."""
    import base64
    import html

    parts = ["<!doctype html><html><head><meta charset='utf-8'><title>lmcsn run summary</title>",
             "<style>body{font-family:sans-serif;margin:2em}table{border-collapse:collapse;margin-bottom:1.5em}"
             "td,th{border:1px solid #ccc;padding:2px 8px;text-align:right}td:first-child{text-align:left}"
             "img{max-width:48%;margin:4px}</style></head><body><h1>KPI summary</h1>"]
    for (scen, sch), rs in _blocks(rows).items():
        parts.append(f"<h2>{html.escape(scen)} / {html.escape(sch)}</h2><table><tr><th>KPI</th><th>unit</th>"
                     "<th>5%</th><th>50%</th><th>95%</th><th>mean</th><th>n</th></tr>")
        items = [(KPI_LABELS.get(r["kpi"], r["kpi"]), r) for r in rs]
        if extras and (scen, sch) in extras:
            items += list(extras[(scen, sch)].items())
        for label, r in items:
            parts.append("<tr>" + "".join(f"<td>{html.escape(str(v))}</td>" for v in
                                          (label, r["unit"], _fmt(r["p5"]), _fmt(r["p50"]), _fmt(r["p95"]),
                                           _fmt(r["mean"]), r["n"])) + "</tr>")
        parts.append("</table>")
    parts.append("<h1>Figures</h1>")
    for f in figures:
        data = base64.b64encode((out / f).read_bytes()).decode()
        parts.append(f"<img alt='{html.escape(f)}' title='{html.escape(f)}' src='data:image/png;base64,{data}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def regenerate(out: Path, study, scenarios: list, schemes: list, n_snapshots: dict, figures: bool = True,
               results: Path | None = None, command: str = "") -> list[str]:
    """Every table and figure of a run from its stored records (no simulation): kpis.csv/md/tex,
    decisions.csv, figures/; with ``results``, the results page there (lmcsn_opt.results). Returns the
    files written (relative to out; the results page and its figure as given)."""
    from . import runner

    rows, extras, solve_rows, files, curves = [], {}, [], [], []
    plots = figures
    for name in scenarios:  # one scenario's records in memory at a time
        res = runner.load_results(out, study, [name], schemes, n_snapshots)[0]
        rows += runner.kpi_rows(res)
        for r in res.runs:
            solve_rows += [{"scenario": res.cfg.scenario, "scheme": r.name, **row} for row in r.solves]
        curves += [(name, cp.name, np.sort(kpi.access_capacity(cp.records))) for cp in res.cp_runs]
        if plots:
            try:
                files += write_figures(out, res)
            except ImportError:
                plots = False
        del res
    if plots and curves:
        files += write_study_figures(out, curves)
    if figures and not plots:
        import sys

        print("lmcsn: warning: matplotlib is not installed; figures skipped (pip install lmcsn-opt[plots])",
              file=sys.stderr)
    figs = [f for f in files if f.startswith("figures/")]
    files += write_tables(out, rows, extras)
    atomic_write_text(out / "decisions.csv", decisions_csv(solve_rows))
    files.append("decisions.csv")
    if results is not None:
        from .results import write_results

        files += write_results(Path(results), rows, solve_rows, command)
    atomic_write_text(out / "summary.html", summary_html(out, rows, extras, figs))
    files.append("summary.html")
    for extra in ("solvers.csv", "solvers.md", "solvers.tex"):
        if (out / extra).exists():
            files.append(extra)
    return files, rows, extras
