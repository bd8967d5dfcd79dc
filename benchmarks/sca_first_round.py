"""One first round of illumination_sca_pf's surrogate on snapshot 0 of a study scenario (with the runner's
demand of that snapshot), with and without the tie-break term: the solver's status, iterations and time,
and the objective before and after (docs/MODEL.md, "tie_break").

    python benchmarks/sca_first_round.py ue300__seed=20241212 0 0.01
    python benchmarks/sca_first_round.py hotspot_load__seed=2 0 0.01
"""

from __future__ import annotations

import sys
import time
import warnings
from pathlib import Path

from lmcsn_opt import solvers
from lmcsn_opt.formulations import sca

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from _snapshot0 import first_snapshot  # noqa: E402


def main(scenario: str, deltas: list[float]) -> None:
    warnings.filterwarnings("ignore")
    cfg, snap = first_snapshot(scenario)
    inst, _ = sca.sinr_instance(snap, cfg)
    x0 = sca.start_point(inst, 3)
    strong, weak = sca.split_coupling(inst, 0.02)
    for d in deltas:
        prob, xv, _, _ = sca.surrogate(inst, x0, strong, weak, tie_break=d)
        t0 = time.perf_counter()
        out = solvers.solve(prob, "clarabel", 120.0, settings=sca.SOLVER_SETTINGS)
        wall = time.perf_counter() - t0
        phi = sca.pf_value(inst, sca.feasible(inst, xv.value)) if xv.value is not None else float("nan")
        print(f"{scenario} tie_break={d}: {out.status}, {out.iterations} iterations, {wall:.0f} s;"
              f" Phi {sca.pf_value(inst, x0):.6g} -> {phi:.6g}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], [float(a) for a in sys.argv[2:]] or [0.0, 0.01])
