"""The Python API (lmcsn_opt.__init__): load_study, run_study, open_run and snapshots, the same code paths as
`lmcsn run` (bit-identical tables), and the per-snapshot matrices (lmcsn_opt.matrices, `lmcsn matrices`)
against the snapshot's own arrays."""

import json
import subprocess
import sys
from pathlib import Path

import h3
import numpy as np
import pytest
from toys import small_paper_study

import lmcsn_opt
from lmcsn_opt import matrices

ROOT = Path(__file__).resolve().parents[1]


def _small_study(tmp_path) -> Path:
    """studies/paper.toml over a 4 x 4 deg box (about 100 cells)."""
    return small_paper_study(tmp_path / "small.toml")


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "lmcsn_opt.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, timeout=600)


def test_the_api_names_and_a_light_import():
    assert set(lmcsn_opt.__all__) >= {"load_study", "run_study", "open_run", "snapshots"}
    for name in lmcsn_opt.__all__:
        obj = getattr(lmcsn_opt, name)
        assert name == "__version__" or obj.__doc__, name
    r = subprocess.run([sys.executable, "-c", "import sys, lmcsn_opt; print('numpy' in sys.modules)"],
                       capture_output=True, text=True, timeout=60)
    assert r.stdout.strip() == "False"  # the CLI sets its thread environment before numpy loads
    with pytest.raises(AttributeError):
        lmcsn_opt.no_such_name  # noqa: B018


def test_run_study_gives_the_cli_tables(tmp_path):
    pytest.importorskip("pandas")
    study = _small_study(tmp_path)
    run = lmcsn_opt.run_study(lmcsn_opt.load_study(study), scenario="ue100", schemes=["round_robin", "greedy"],
                              snapshots=2, out=tmp_path / "api", workers=1, figures=False)
    assert list(run.kpis["scheme"].unique())[:2] == ["round_robin", "greedy"]
    assert json.loads((tmp_path / "api" / "manifest.json").read_text())["complete"] is True
    r = _cli("run", study, "--scenario", "ue100", "--schemes", "round_robin,greedy", "--snapshots", "2", "--out",
             tmp_path / "cli", "--workers", "1", "--quiet", "--no-figures")
    assert r.returncode == 0, r.stderr
    for f in ("kpis.csv", "decisions.csv"):
        assert (tmp_path / "api" / f).read_bytes() == (tmp_path / "cli" / f).read_bytes(), f
    again = lmcsn_opt.open_run(tmp_path / "api")
    assert again.kpis.equals(run.kpis)


@pytest.mark.parametrize("kwargs,key", [({"schemes": ["no_such_scheme"]}, "--schemes"), ({"workers": 0}, "--workers"),
                                        ({"snapshots": 0}, "--snapshots"), ({"scenario": "nope"}, "--scenario"),
                                        ({"backend": "mpi"}, "--backend")])
def test_run_study_bad_input_writes_nothing(tmp_path, kwargs, key):
    study = _small_study(tmp_path)
    with pytest.raises(lmcsn_opt.ConfigError) as e:
        lmcsn_opt.run_study(study, out=tmp_path / "o", **kwargs)
    assert e.value.key == key
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def small_matrices(tmp_path_factory):
    study = _small_study(tmp_path_factory.mktemp("m"))
    return study, list(lmcsn_opt.snapshots(study, scenario="ue100", n_snapshots=2))


def test_matrices_are_the_snapshots_own(small_matrices):
    _, ms = small_matrices
    assert [m.index for m in ms] == [0, 1] and ms[1].time_s == pytest.approx(10.0)
    for m in ms:
        snap = m.snapshot
        assert np.array_equal(m.rx_snr_lin.toarray(), snap.rx_rows(np.arange(snap.n_links)))
        assert m.gain_lin.shape == m.rx_snr_lin.shape == (snap.n_links, snap.scene.n_cells)
        # a beam reaches only the cells its satellite sees: the gain's pattern is the visibility's
        vis = snap.visible[snap.link_row]
        assert not np.any((m.gain_lin.toarray() > 0) & ~vis)
        # coupling: l's victim cell as seen by every other link, no self term
        C = m.coupling_lin.toarray()
        R = m.rx_snr_lin.toarray()
        cell = m.links["cell"]
        nt = m.n_target_links
        assert C.shape == (nt, snap.n_links) and np.all(np.diag(C[:, :nt]) == 0)
        expect = R[:, cell[:nt]].T.copy()
        expect[np.arange(nt), np.arange(nt)] = 0
        assert np.array_equal(C, expect)
        # labels
        assert np.array_equal(m.links["satellite_id"], m.satellites["satellite_id"][m.links["satellite_row"]])
        assert all(h3.is_valid_cell(c) for c in m.cells["h3"]) and len(m.cells["h3"]) == snap.scene.n_cells
        assert np.array_equal(m.links["target_cell"], np.arange(snap.n_links) < snap.n_target_links)


def test_interference_from_the_coupling_matches_the_evaluator(small_matrices):
    """A slot's interference at each lit cell from coupling_lin (sum over the other lit links) equals the
    evaluator's (evaluate.frame_radio) for round robin's frame, target and background beams at nominal power."""
    import dataclasses

    from lmcsn_opt import evaluate
    from lmcsn_opt.scheme import make

    study, ms = small_matrices
    cfg = lmcsn_opt.load_study(study).scenario("ue100")
    m = ms[0]
    dec, _ = make("round_robin", cfg).decide(m.snapshot, None)
    # the coupling is toward the cell centres: the centre model's interference
    centre = dataclasses.replace(cfg, radio=dataclasses.replace(cfg.radio, interference_at="centre"))
    radio = evaluate.frame_radio(dataclasses.replace(m.snapshot, scene=dataclasses.replace(m.snapshot.scene,
                                                                                           cfg=centre)), dec)
    C, nt = m.coupling_lin, m.n_target_links
    for f in range(dec.n_slots):
        lit = np.flatnonzero(dec.alpha[f])
        tl = lit[lit < nt]
        cells = m.links["cell"][tl]
        assert np.array_equal(radio.serve_link[f, cells], tl)
        # float32 sums of about a hundred terms in another order
        np.testing.assert_allclose(C[tl][:, lit].sum(axis=1).A1, radio.interference_lin[f, cells], rtol=1e-4)


def test_lmcsn_matrices_writes_what_read_snapshot_returns(small_matrices, tmp_path):
    pytest.importorskip("pyarrow")
    study, ms = small_matrices
    out = tmp_path / "mx"
    r = _cli("matrices", study, "--scenario", "ue100", "--snapshots", "2", "--out", out, "--quiet")
    assert r.returncode == 0, r.stderr
    man = json.loads((out / "manifest.json").read_text())
    assert man["complete"] is True and "00001/coupling_lin.npz" in man["files"]
    for m in ms:
        back = matrices.read_snapshot(out, m.index)
        for name in matrices.MATRICES:
            a, b = getattr(back, name), getattr(m, name)
            assert a.shape == b.shape and (a != b).nnz == 0, name
        for table in ("links", "satellites", "cells"):
            for k, v in getattr(m, table).items():
                assert np.array_equal(np.asarray(getattr(back, table)[k]), np.asarray(v)), (table, k)
        assert back.time_s == m.time_s
    (out / "00001" / "links.parquet").unlink()  # rerun: replaced whole, no stale snapshot left
    r = _cli("matrices", study, "--scenario", "ue100", "--snapshots", "1", "--out", out, "--quiet")
    assert r.returncode == 0 and not (out / "00001").exists()
    other = tmp_path / "other"
    other.mkdir()
    (other / "notes.txt").write_text("mine")
    r = _cli("matrices", study, "--out", other, "--quiet")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "--out" in r.stderr


def test_the_results_page_quotes_the_equivalent_command():
    from lmcsn_opt.study_run import equivalent_command

    p, out = Path("studies/paper.toml"), Path("runs/x")
    assert equivalent_command(p, "ue100", ["round_robin", "greedy"], 2, out) == (
        "lmcsn run studies/paper.toml --scenario ue100 --schemes round_robin,greedy --snapshots 2 --out runs/x")
    assert equivalent_command(p, None, None, None, out) == "lmcsn run studies/paper.toml --out runs/x"
    assert equivalent_command(p, ["ue100", "ue300"], None, 3, out).startswith("lmcsn_opt.run_study(")
