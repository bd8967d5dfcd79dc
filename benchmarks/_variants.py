"""Shared by the benchmarks that run the reference study once per variant of one of its sections
(access_radio.py, link_abstraction.py): the study file of a variant and its timed run."""

from __future__ import annotations

import csv
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def toml_value(v) -> str:
    """A TOML literal of a string, number or bool."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    return repr(v)


def study_text(section: str, keys: dict) -> str:
    """studies/paper.toml with ``keys`` at the head of its [section] (which it must have)."""
    text = (ROOT / "studies" / "paper.toml").read_text()
    head = f"[{section}]\n"
    assert head in text, section
    return text.replace(head, head + "".join(f"{k} = {toml_value(v)}\n" for k, v in keys.items()), 1)


def run_variant(out: Path, i: int, section: str, keys: dict, **run_kwargs) -> tuple[Path, dict, float]:
    """Variant i written to out/paper_i.toml and run into out/run_i (round robin, 2 workers, no figures, the
    tables not opened; run_kwargs e.g. scenario, snapshots): (study file, kpis.csv rows by (scenario, scheme,
    kpi), wall s)."""
    from lmcsn_opt.study_run import run_study

    path = out / f"paper_{i}.toml"
    path.write_text(study_text(section, keys))
    t = time.perf_counter()
    run = run_study(path, schemes=["round_robin"], out=out / f"run_{i}", workers=2, overwrite=True,
                    open_tables=False, figures=False, **run_kwargs)
    with open(Path(run) / "kpis.csv") as f:
        kpi = {(r["scenario"], r["scheme"], r["kpi"]): r for r in csv.DictReader(f)}
    return path, kpi, time.perf_counter() - t
