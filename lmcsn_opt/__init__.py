"""lmcsn_opt: a research toolkit for LEO mega-constellation satellite networks.

The Python API (the same code paths as the `lmcsn` command):

    import lmcsn_opt

    study = lmcsn_opt.load_study("studies/paper.toml")           # parsed and checked (ConfigError otherwise)
    run = lmcsn_opt.run_study(study, scenario="ue100", schemes=["round_robin", "greedy"], snapshots=4,
                              out="runs/api_demo", workers=2)    # as `lmcsn run`; returns open_run(out)
    run.kpis                                                     # kpis.csv as a DataFrame (pandas)
    run = lmcsn_opt.open_run("runs/api_demo")                    # a finished run's tables
    for m in lmcsn_opt.snapshots(study, scenario="ue100", n_snapshots=2):
        m.gain_lin, m.rx_snr_lin, m.coupling_lin                 # scipy.sparse, labelled by m.links, m.cells

The names are loaded on first use, so ``import lmcsn_opt`` stays light (the `lmcsn` command sets its thread
environment before numpy loads).
"""

from __future__ import annotations

import importlib

__version__ = "0.1.0"

__all__ = ["ConfigError", "__version__", "load_study", "open_run", "run_study", "snapshots"]

_API = {"load_study": "lmcsn_opt.config", "ConfigError": "lmcsn_opt.options", "run_study": "lmcsn_opt.study_run",
        "open_run": "lmcsn_opt.results", "snapshots": "lmcsn_opt.matrices"}


def __getattr__(name: str):
    """The API's functions, imported from their modules on first use (PEP 562)."""
    if name not in _API:
        raise AttributeError(f"module 'lmcsn_opt' has no attribute {name!r}")
    value = getattr(importlib.import_module(_API[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
