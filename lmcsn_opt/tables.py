"""KPI tables of a run: kpis.csv, kpis.md, kpis.tex / kpis_wide.tex (booktabs) and decisions.csv, the
number formats they share, and the statistics across seeds (Student-t intervals)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from . import kpi
from .store import atomic_write_text

STAT = {"area_traffic_capacity": "p50", "user_experienced_data_rate": "p5", "unmet_capacity": "mean",
        "unmet_capacity_total": "mean", "dropped_traffic_ratio": "mean", "energy_efficiency": "mean",
        "service_availability": "mean",
        "peak_data_rate": "p95", "user_plane_latency": "p50", "spectral_efficiency": "p50"}


CSV_HEADER = ("scenario", "scheme", "kpi", "unit", "p5", "p50", "p95", "mean", "n")
KPI_LABELS = {
    "n_asset_coverage": "N-asset coverage", "area_traffic_capacity": "Area traffic capacity (full buffer)",
    "served_traffic_density": "Served traffic density", "spectral_efficiency": "Spectral efficiency (full buffer)",
    "user_spectral_efficiency": "User spectral efficiency (full buffer)",
    "unmet_capacity_total": "Unmet capacity, total over target cells",
    "service_availability": "Service availability", "peak_data_rate": "Peak data rate",
    "user_experienced_data_rate": "User experienced data rate", "unmet_capacity": "Unmet capacity per cell",
    "dropped_traffic_ratio": "Dropped traffic ratio per cell", "energy_efficiency": "Energy efficiency",
    "user_plane_latency": "User-plane latency",
    "control_plane_latency": "Control-plane latency", "access_success_probability": "Access success probability",
    "access_capacity": "Access capacity", "mobility_interruption_time": "Mobility interruption time",
    "handover_failure_rate": "Handover failure rate",
}


def fmt_value(x, digits=4) -> str:
    """A number as table text: a string as it is, an integer exactly, None or a non-finite value as "nan", any other
    to ``digits`` significant digits."""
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
    """The sweep keys of the rows' grids, in order of first appearance (kpis.csv's last columns)."""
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
        w.writerow([r["scenario"], r["scheme"], r["kpi"], r["unit"]]
                   + [fmt_value(r[k], 6) for k in ("p5", "p50", "p95", "mean")]
                   + [r["n"], fmt_value(lo, 6), fmt_value(hi, 6)] + [g.get(k, "") for k in gk])
    return buf.getvalue()


def scenario_blocks(rows):
    """The rows grouped per (scenario, scheme), in row order."""
    out = {}
    for r in rows:
        out.setdefault((r["scenario"], r["scheme"]), []).append(r)
    return out


def kpis_markdown(rows: list[dict], extras: dict | None = None) -> str:
    """kpis.md: one table per (scenario, scheme) of every KPI's unit, p5 / p50 / p95, mean and n, then the rows of
    ``extras[(scenario, scheme)]`` ({label: summary with its unit})."""
    lines = ["# KPI table", "", "Percentiles over cells (or UEs) and snapshots; see docs/KPIS.md for every definition.",
             ""]
    for (scen, sch), rs in scenario_blocks(rows).items():
        lines += [f"## {scen} / {sch}", "", "| KPI | unit | 5% | 50% | 95% | mean | n |",
                  "|---|---|---|---|---|---|---|"]
        for r in rs:
            lines.append(f"| {KPI_LABELS.get(r['kpi'], r['kpi'])} | {r['unit']} | {fmt_value(r['p5'])} |"
                         f" {fmt_value(r['p50'])} |"
                         f" {fmt_value(r['p95'])} | {fmt_value(r['mean'])} | {r['n']} |")
        if extras and (scen, sch) in extras:
            for label, s in extras[(scen, sch)].items():
                lines.append(f"| {label} | {s['unit']} | {fmt_value(s['p5'])} | {fmt_value(s['p50'])} |"
                             f" {fmt_value(s['p95'])} | {fmt_value(s['mean'])} | {s['n']} |")
        lines.append("")
    return "\n".join(lines)


def _tex(s: str) -> str:
    return (s.replace("\\", r"\textbackslash{}").replace("_", r"\_").replace("%", r"\%").replace("&", r"\&")
            .replace("^2", r"$^2$").replace("#", r"\#"))


# --- kpis.tex / kpis_wide.tex ---------------------------------------------------------------------
# One table per scenario: KPIs as rows, schemes as columns, one statistic per KPI (results.STAT, the one the
# results page uses; every percentile stays in kpis.md / kpis.csv). Numbers to 3 significant digits,
# scientific in math mode outside [1e-3, 1e4). kpis.tex: `table` floats that fit \textwidth of a default
# one-column article (345 pt); kpis_wide.tex: `table*` floats for two-column papers, fitting \textwidth of
# `\documentclass[twocolumn]{article}` (469 pt). Scheme columns that do not fit go to a continuation table.

TEX_WIDTH_PT = {"table": 345.0, "table*": 469.0}
TEX_LABELS = {  # short row labels for print (KPI_LABELS otherwise); FB: full buffer (said in the caption)
    "area_traffic_capacity": "Area traffic cap. (FB)", "spectral_efficiency": "Spectral eff. (FB)",
    "user_spectral_efficiency": "User spectral eff. (FB)", "user_experienced_data_rate": "User exp. data rate",
    "unmet_capacity": "Unmet cap. per cell", "unmet_capacity_total": "Unmet cap., total",
    "dropped_traffic_ratio": "Dropped traffic ratio", "access_success_probability": "Access success prob.",
    "mobility_interruption_time": "Mobility interruption",
}
TEX_UNITS = {"UEs/cell/snapshot": "UEs/cell/snap."}
_STAT_TEX = {"p5": r"5\%", "p50": r"50\%", "p95": r"95\%", "mean": "mean"}
# widths (pt) of Computer Modern at \small (9 pt), measured with pdflatex; other characters: 5.2 pt
_CHAR_PT = {**{c: 4.625 for c in "0123456789/*ag"}, "b": 5.139, "c": 4.111, "d": 5.139, "e": 4.115, "f": 2.826,
            "h": 5.139, "i": 2.569, "j": 2.826, "k": 4.882, "l": 2.569, "m": 7.708, "n": 5.139, "o": 4.625,
            "p": 5.139, "q": 4.882, "r": 3.618, "s": 3.649, "t": 3.597, "u": 5.139, "v": 4.882, "w": 6.681,
            "x": 4.882, "y": 4.882, "z": 4.111, "A": 6.936, "B": 6.551, "C": 6.681, "D": 7.065, "E": 6.294,
            "F": 6.037, "G": 7.258, "H": 6.936, "I": 3.339, "J": 4.753, "K": 7.193, "L": 5.781, "M": 8.478,
            "N": 6.936, "O": 7.194, "P": 6.294, "Q": 7.194, "R": 6.808, "S": 5.139, "T": 6.681, "U": 6.936,
            "V": 6.936, "W": 9.505, "X": 6.936, "Y": 6.936, "Z": 5.653, ".": 2.569, ",": 2.569, "-": 3.083,
            "(": 3.597, ")": 3.597, "+": 7.194, ":": 2.569, ";": 2.569, "=": 7.194, "'": 2.569, " ": 3.597,
            "_": 3.330, "%": 7.708, "^": 4.167, "&": 7.194}
_TABCOLSEP_PT = 4.0  # \tabcolsep in the tables (LaTeX's default: 6 pt)


def tex_number(x) -> str:
    """A number for print: 3 significant digits; integers below 10^4 as they are; scientific outside
    [10^-3, 10^4) as ``$4.91 \\times 10^{4}$`` (math mode); nan/inf: --."""
    if x is None or isinstance(x, str):
        return "--" if x is None else _tex(x)
    x = float(x)
    if not np.isfinite(x):
        return "--"
    if x == 0:
        return "0"
    ax = abs(x)
    if 1e-3 <= ax < 1e4:
        if x == round(x):
            return str(int(round(x)))
        t = f"{x:#.3g}"
        if "e" in t:  # 9999.6 rounds to 1.00e+04
            return tex_number(float(t))
        return t.rstrip(".")
    m, e = f"{x:.2e}".split("e")
    return rf"${m} \times 10^{{{int(e)}}}$"


def _tex_width_pt(cell: str) -> float:
    """Estimated width (pt, \\small Computer Modern) of a cell as written by kpis_latex: plain text, ``\\_``,
    ``\\%``, ``$^2$`` and numbers from tex_number. Errs on the wide side (2 %)."""
    import re

    sci = re.fullmatch(r"\$(-?[0-9.]+) \\times 10\^\{(-?\d+)\}\$", cell)
    if sci:
        m, e = sci.groups()
        sup = 0.5 + 3.67 * len(e.lstrip("-")) + (5.78 if e.startswith("-") else 0.0)
        return 1.02 * (sum(_CHAR_PT.get(c, 5.2) for c in m) + 4.0 + 7.194 + 9.25 + sup)
    plain = (cell.replace(r"\textbackslash{}", "\\").replace(r"\_", "_").replace(r"\%", "%").replace(r"\&", "&")
             .replace("$^2$", "^").replace(r"\#", "#").replace("--", "-"))
    return 1.02 * sum(_CHAR_PT.get(c, 5.2) for c in plain)


def _header_lines(name: str, width: int = 12) -> list[str]:
    """A scheme name split after underscores into lines of about ``width`` characters (a narrow column)."""
    parts = name.split("_")
    lines, cur = [], ""
    for i, p in enumerate(parts):
        piece = p + ("_" if i < len(parts) - 1 else "")
        if cur and len(cur) + len(piece) > width:
            lines.append(cur)
            cur = piece
        else:
            cur += piece
    lines.append(cur)
    return lines


def _header_cell(name: str) -> str:
    lines = [_tex(x) for x in _header_lines(name)]
    if len(lines) == 1:
        return lines[0]
    return r"\begin{tabular}[b]{@{}r@{}}" + r"\\".join(lines) + r"\end{tabular}"


def _tex_label(s: str) -> str:
    import re

    return re.sub(r"[^A-Za-z0-9:.=+-]", "-", s)


def _scenario_tables(rows: list[dict], extras: dict | None):
    """Per scenario (in row order): (up_schemes, up_rows, cp_schemes, cp_rows); a row is
    (label, stat, unit, {scheme: value})."""
    by_scen: dict = {}
    for r in rows:
        by_scen.setdefault(r["scenario"], []).append(r)
    out = {}
    for scen, rs in by_scen.items():
        panels = []
        for ids in (kpi.KPI_IDS, kpi.CP_KPI_IDS):
            mine = [r for r in rs if r["kpi"] in ids]
            schemes = list(dict.fromkeys(r["scheme"] for r in mine))
            kpis = list(dict.fromkeys(r["kpi"] for r in mine))
            table = []
            for k in kpis:
                stat = STAT.get(k, "p50")
                vals = {r["scheme"]: r[stat] for r in mine if r["kpi"] == k}
                unit = next(r["unit"] for r in mine if r["kpi"] == k)
                table.append((TEX_LABELS.get(k, KPI_LABELS.get(k, k)), stat, TEX_UNITS.get(unit, unit), vals))
            if ids is kpi.KPI_IDS and extras:
                labels = list(dict.fromkeys(lab for (sc, sch), ex in extras.items() if sc == scen for lab in ex))
                for lab in labels:
                    vals = {sch: ex[lab]["p50"] for (sc, sch), ex in extras.items() if sc == scen and lab in ex}
                    unit = next(ex[lab]["unit"] for (sc, sch), ex in extras.items() if sc == scen and lab in ex)
                    table.append((lab, "p50", unit, vals))
                    schemes += [s for s in vals if s not in schemes]
            panels.append((schemes, table))
        out[scen] = panels
    return out


def _fit_columns(panels, width_pt: float) -> int:
    """How many scheme columns fit beside the KPI, statistic and unit columns in ``width_pt``."""
    lab = max([_tex_width_pt(_tex(t[0])) for _, tb in panels for t in tb] + [_tex_width_pt("KPI")])
    st = max([_tex_width_pt(_STAT_TEX[t[1]]) for _, tb in panels for t in tb] + [_tex_width_pt("Stat.")])
    un = max([_tex_width_pt(_tex(t[2])) for _, tb in panels for t in tb] + [_tex_width_pt("Unit")])
    fixed = lab + st + un + 4 * _TABCOLSEP_PT  # @{} at both outer edges: 2 x 2 colseps between 3 columns
    cols = []
    n = max(len(s) for s, _ in panels)
    for j in range(n):
        w = 0.0
        for schemes, table in panels:
            if j < len(schemes):
                s = schemes[j]
                w = max([w] + [_tex_width_pt(_tex(x)) for x in _header_lines(s)]
                        + [_tex_width_pt(tex_number(v.get(s))) for *_, v in table])
        cols.append(w + 2 * _TABCOLSEP_PT)
    k, used = 0, fixed
    for w in cols:
        if used + w > width_pt and k > 0:
            break
        used += w
        k += 1
    return max(k, 1)


def tex_table_width_pt(tex: str) -> list[float]:
    """Estimated width of every tabular in a kpis.tex text (what tests check against TEX_WIDTH_PT)."""
    import re

    widths = []
    for block in tex.split(r"\begin{tabular}{@{}")[1:]:
        body = block.split(r"\end{tabular}" + "\n")[0]
        ncol = len(block.split("}")[0].replace("@{", ""))
        colw = [0.0] * ncol
        for line in body.split("\n"):
            if "&" not in line or line.startswith(r"\multicolumn"):
                continue
            cells = [c.strip() for c in re.split(r"(?<!\\)&", line.rstrip().removesuffix("\\\\"))]
            for j, c in enumerate(cells[:ncol]):
                if c.startswith(r"\begin{tabular}"):
                    inner = c.removeprefix(r"\begin{tabular}[b]{@{}r@{}}").removesuffix(r"\end{tabular}")
                    w = max(_tex_width_pt(x) for x in inner.split(r"\\"))
                else:
                    w = _tex_width_pt(c)
                colw[j] = max(colw[j], w)
        widths.append(sum(colw) + 2 * _TABCOLSEP_PT * (ncol - 1))
    return widths


def kpis_latex(rows: list[dict], extras: dict | None = None, env: str = "table", study: str = "",
               snapshots: dict | None = None) -> str:
    """booktabs tables, one per scenario (continued when its scheme columns do not fit): rows are the KPIs with
    the statistic and unit they are reported at, columns the user-plane schemes, then a panel of the
    control-plane KPIs with the control-plane schemes. ``env``: "table" (fits \\textwidth of a one-column
    article, kpis.tex) or "table*" (fits \\textwidth of a two-column article, kpis_wide.tex)."""
    width = TEX_WIDTH_PT[env]
    head = [r"% KPI tables written by lmcsn (lmcsn_opt.tables.kpis_latex); requires \usepackage{booktabs}.",
            f"% One `{env}` float per scenario, fitting \\textwidth of a default "
            + ("one-column article (345 pt); kpis_wide.tex has `table*` floats for two-column papers."
               if env == "table" else "two-column article (469 pt); for one-column papers use kpis.tex."),
            r"% Insert with \input{" + ("kpis.tex" if env == "table" else "kpis_wide.tex") + "} in the document body;"
            " every percentile of every KPI: kpis.md / kpis.csv.", ""]
    lines = list(head)
    for scen, panels in _scenario_tables(rows, extras).items():
        k = _fit_columns(panels, width)
        n_parts = max([-(-len(s) // k) for s, _ in panels if s] + [1])
        k = max([-(-len(s) // n_parts) for s, _ in panels if s] + [1])  # balanced parts: 7 in 4 + 3, not 5 + 2
        for part in range(n_parts):
            sl = slice(part * k, (part + 1) * k)
            chunks = [(s[sl], tb) for s, tb in panels if s[sl]]
            ncols = max(len(s) for s, _ in chunks)
            snaps = (snapshots or {}).get(scen)
            what = (f"KPIs of scenario \\texttt{{{_tex(scen)}}}"
                    + (f" of study \\texttt{{{_tex(study)}}}" if study else "")
                    + (f", {snaps} snapshots" if snaps else ""))
            if n_parts > 1:
                what += f" (part {part + 1} of {n_parts})"
            cap = (what + ": one statistic per KPI over cells, UEs or snapshots (Stat.: 5th, 50th or 95th"
                   " percentile, or mean), the one the results page reports; FB: full buffer. Every percentile:"
                   " kpis.md and kpis.csv.")
            lab = f"tab:kpis:{_tex_label(scen)}" + (f":{part + 1}" if part else "")
            lines += [rf"\begin{{{env}}}[tbp]", r"\centering", r"\small", rf"\caption{{{cap}}}", rf"\label{{{lab}}}",
                      rf"\setlength{{\tabcolsep}}{{{_TABCOLSEP_PT:g}pt}}",
                      r"\begin{tabular}{@{}lll" + "r" * ncols + "@{}}", r"\toprule"]
            for i, (schemes, table) in enumerate(chunks):
                if i:
                    lines.append(r"\midrule")
                pad = " &" * (ncols - len(schemes))
                first = "KPI" if i == 0 else "Control-plane KPI"
                lines += [f"{first} & Stat. & Unit & " + " & ".join(_header_cell(s) for s in schemes) + pad + r" \\",
                          r"\midrule"]
                for label, stat, unit, vals in table:
                    lines.append(f"{_tex(label)} & {_STAT_TEX[stat]} & {_tex(unit)} & "
                                 + " & ".join(tex_number(vals.get(s)) for s in schemes) + pad + r" \\")
            lines += [r"\bottomrule", r"\end{tabular}", rf"\end{{{env}}}", ""]
    return "\n".join(lines)


DECISION_HEADER = ("scenario", "scheme", "snapshot", "solver", "status", "objective", "bound", "gap", "decide_s",
                   "build_s", "compile_s", "solve_s", "iterations", "rounds", "stop", "rounding_s", "polish_s")


def decisions_csv(rows: list[dict]) -> str:
    """How every snapshot's decision was made (heuristic, or solver status incl. fallbacks)."""
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(DECISION_HEADER)
    for r in rows:
        ob, bd = r.get("objective", np.nan), r.get("bound", np.nan)
        gap = (bd - ob) / abs(bd) if np.isfinite(ob) and np.isfinite(bd) and bd != 0 else np.nan
        r = {"rounds": 0, "stop": "", "decide_s": np.nan, "build_s": 0.0, "rounding_s": 0.0, "polish_s": 0.0, **r,
             "gap": gap}
        w.writerow([fmt_value(r[h], 6) if isinstance(r[h], float) else r[h] for h in DECISION_HEADER])
    return buf.getvalue()


def write_tables(out: Path, rows: list[dict], extras: dict | None = None, study: str = "",
                 snapshots: dict | None = None) -> list[str]:
    """kpis.csv, kpis.md (every percentile), kpis.tex (`table` floats) and kpis_wide.tex (`table*`)."""
    atomic_write_text(out / "kpis.csv", kpis_csv(rows))
    atomic_write_text(out / "kpis.md", kpis_markdown(rows, extras))
    atomic_write_text(out / "kpis.tex", kpis_latex(rows, extras, "table", study, snapshots))
    atomic_write_text(out / "kpis_wide.tex", kpis_latex(rows, extras, "table*", study, snapshots))
    return ["kpis.csv", "kpis.md", "kpis.tex", "kpis_wide.tex"]


# --- figures ------------------------------------------------------------------

