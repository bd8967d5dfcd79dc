"""docs/EXTENDING.md's example (examples/my_scheme): two schemes written outside the package, one file each,
run with two worker processes and on a Dask cluster, in kpis.csv, decisions.csv, the results page and
`lmcsn compare`; and discovery through the entry-point group lmcsn_opt.schemes in a fresh process."""

import csv
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "my_scheme"
STUDY = EXAMPLE / "study.toml"


def _cli(*args, pythonpath=str(EXAMPLE)):
    env = dict(os.environ, PYTHONPATH=pythonpath)
    return subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600, env=env)


def _rows(path: Path) -> list[dict]:
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def run2(tmp_path_factory):
    out = tmp_path_factory.mktemp("example") / "w2"
    r = _cli("run", STUDY, "--snapshots", "2", "--workers", "2", "--out", out, "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    return out


def test_example_schemes_run_in_two_processes(run2):
    kpis = _rows(run2 / "kpis.csv")
    assert {r["scheme"] for r in kpis} == {"round_robin", "busy_cells", "delay_fair", "nearest"}
    rate = {r["scheme"]: float(r["p50"]) for r in kpis if r["kpi"] == "user_experienced_data_rate"}
    assert rate["delay_fair"] != rate["round_robin"]  # a scheme of its own, not the fallback
    dec = [r for r in _rows(run2 / "decisions.csv") if r["scheme"] == "delay_fair"]
    assert len(dec) == 2 and all(r["solver"] == "clarabel" and r["status"] == "optimal" for r in dec)
    # the relaxed utility (bound) is an upper bound of the rounded frame's (objective; -inf if a cell with data
    # was left dark by the rounding, shown as nan)
    for r in dec:
        assert float(r["bound"]) < 0 and (r["objective"] == "nan" or float(r["objective"]) <= float(r["bound"]))
    busy = {int(r["snapshot"]) for r in _rows(run2 / "decisions.csv") if r["scheme"] == "busy_cells"}
    assert busy == {0, 1}


def test_example_on_dask_gives_the_same_table(run2, tmp_path):
    pytest.importorskip("distributed")
    r = _cli("run", STUDY, "--snapshots", "2", "--workers", "2", "--backend", "dask", "--out", tmp_path / "d",
             "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "d" / "kpis.csv").read_bytes() == (run2 / "kpis.csv").read_bytes()


def test_example_in_results_page_and_compare(run2, tmp_path):
    page = tmp_path / "RESULTS.md"
    r = _cli("report", run2, "--results", page, "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    heads = [x for x in page.read_text().splitlines() if x.startswith("| KPI |")]
    assert heads and all("delay_fair" in h and "busy_cells" in h for h in heads)
    c = _cli("compare", STUDY, "--formulations", "delay_fair", "--solvers", "clarabel,highs", "--snapshots", "1",
             "--out", tmp_path / "cmp", "--quiet")
    assert c.returncode == 0, c.stderr
    rows = {(r["formulation"], r["solver"]): r["status"] for r in _rows(tmp_path / "cmp" / "solvers.csv")}
    assert rows == {("delay_fair", "clarabel"): "optimal", ("delay_fair", "highs"): "not_applicable"}


def test_a_module_the_study_names_must_import(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(STUDY.read_text().replace('"my_schemes.busy_cells"]', '"my_schemes.no_such_module"]'))
    r = _cli("run", bad, "--snapshots", "1", "--out", tmp_path / "o", "--quiet")
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "schemes.modules = 'my_schemes.no_such_module'" in r.stderr and "Traceback" not in r.stderr


def test_entry_point_discovery_in_a_fresh_process(tmp_path):
    """A package declaring an entry point in lmcsn_opt.schemes (its dist-info on the path, as pip leaves it)
    registers its scheme in any new process, without the study naming the module."""
    (tmp_path / "toy_ep_schemes.py").write_text(textwrap.dedent('''
        from dataclasses import dataclass
        from lmcsn_opt.scheme import make, register

        @dataclass(frozen=True)
        class NoOptions:
            pass

        @register("toy_entry_point", NoOptions, fallback=True)
        class ToyEntryPoint:
            """Round robin's pattern under another name."""
            def __init__(self, cfg, options):
                self.rr = make("round_robin", cfg)
            def decide(self, snap, state):
                return self.rr.decide(snap, state)
        '''))
    dist = tmp_path / "toy_ep_schemes-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-ep-schemes\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lmcsn_opt.schemes]\ntoy_entry_point = toy_ep_schemes\n")
    code = ("from lmcsn_opt import scheme, config\n"
            "assert 'toy_entry_point' in scheme.fallback_schemes()\n"
            "s = config.parse_study('[schemes]\\nuser_plane = [\"toy_entry_point\"]\\n"
            "[scheme_options.illumination_lp]\\nfallback = \"toy_entry_point\"\\n')\n"
            "print(s.scenario('default').schemes.user_plane)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=tmp_path, timeout=120,
                       env=dict(os.environ, PYTHONPATH=str(tmp_path)))
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "('toy_entry_point',)"


def test_a_broken_entry_point_is_one_line_naming_it(tmp_path):
    dist = tmp_path / "broken_schemes-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-schemes\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text("[lmcsn_opt.schemes]\nbroken = no_such_module_here\n")
    r = subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", "run", str(STUDY), "--snapshots", "1", "--out",
                        str(tmp_path / "o"), "--quiet"], capture_output=True, text=True, cwd=ROOT, timeout=120,
                       env=dict(os.environ, PYTHONPATH=f"{tmp_path}:{EXAMPLE}"))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert "entry point lmcsn_opt.schemes = 'broken = no_such_module_here'" in r.stderr
    assert "ModuleNotFoundError" in r.stderr and not (tmp_path / "o").exists()
