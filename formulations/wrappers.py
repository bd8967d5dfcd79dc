"""Schemes that refine another scheme's illumination pattern: power_maxmin and bandwidth_pf.

- ``power_maxmin``: the base scheme's pattern, then per slot the max-min SINR powers of the lit target
  beams (formulations/power.py) as Decision.power_share (background beams stay at nominal power).
- ``bandwidth_pf``: the base scheme's pattern; inside every lit beam the band is split among the UEs
  with data by the convex program max sum_i w_i log(s_i r_i), sum_i s_i <= 1 (lmcsn_opt/inbeam.py),
  instead of the slot-by-slot PF scheduler.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, SolveInfo, base_schemes, make, register

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from lmcsn_opt.config import Config
    from lmcsn_opt.snapshot import Snapshot

B_CSR = 24  # bytes per gain entry of power_maxmin's CSR matrices (memory_terms)


@dataclass(frozen=True)
class PowerOptions:
    """Options of the per-beam power scheme ([scheme_options.power_maxmin]): the base pattern, the method and its
    limits."""

    base: str = option("illumination_lp", "Scheme whose illumination pattern gets the powers.", choices=base_schemes)
    method: str = option("fixed_point", "fixed_point = the normalised fixed-point iteration of max-min SINR balancing"
                       " (formulations/power.py: the same optimum as the bisection to 1e-8 on toys, in about 30 sparse"
                       " products a slot; bisection if it does not converge); gp = the geometric program (cvxpy DGP);"
                       " bisection = LP feasibility; gp_then_bisection = the GP, bisection when it is not optimal.",
                       choices=("fixed_point", "gp", "bisection", "gp_then_bisection"))
    max_power_share: float = option(2.0, "Per-beam amplifier limit, in nominal beam powers.", lo=1.0, hi=100.0)
    coupling_floor: float = option(1e-2, "Couplings (SNR at nominal power) below this are folded into the fixed"
                                 " interference at nominal power, to keep the program sparse.", lo=0.0, hi=1.0)


@register("power_maxmin", PowerOptions, uses_cvxpy=True)
class PowerMaxMin:
    """The base scheme's pattern with max-min SINR per-beam powers in every slot (geometric program, with
    bisection as the exact fallback), under each satellite's total power budget."""

    def __init__(self, cfg: Config, options: PowerOptions):
        self.cfg, self.options = cfg, options
        self.base = make(options.base, cfg)

    @staticmethod
    def memory_terms(cfg: Config, options: PowerOptions, counts) -> list[tuple[str, float, str]]:
        """The full gain and received-SNR CSR matrices (data f32 x 2, indices i32 and their parts: 24 bytes an
        entry) and a slot's dense couplings [cell, cell] f64; memcheck.py."""
        return [("cells", B_CSR * counts.gain_entries + 8.0 * counts.n_cells**2, "gain CSR, slot couplings")]

    def decide(self, snap: Snapshot, state):
        """The base scheme's decision with power_share [slot, link]: the max-min SINR powers of each slot's lit
        target beams where its program gives them, 1 (nominal) elsewhere; objective and bound the smallest slot's
        max-min SINR. ``state`` is the base scheme's: passed to it, and its new state returned."""
        from .power import allocate, slot_instance

        o = self.options
        dec, state = self.base.decide(snap, state)
        share = np.ones(dec.alpha.shape)
        statuses, solve_s, objs = [], 0.0, []
        for f in range(dec.n_slots):
            lit = np.flatnonzero(dec.alpha[f])
            tl, s_bb, cross, i_fixed, sat = slot_instance(snap, lit, o.coupling_floor)
            if tl.size == 0:
                continue
            q, t, status, info = allocate(s_bb, cross, i_fixed, sat, o.max_power_share, method=o.method)
            statuses.append(status)
            solve_s += info.solve_s
            if q is not None:
                share[f, tl] = np.maximum(q, 0.0)
                objs.append(t)
        ok = all(s.endswith("optimal") or s.endswith("bisection") for s in statuses)
        solver = "fixed_point" if o.method == "fixed_point" else "clarabel+highs"
        info = SolveInfo(solver=solver, status="; ".join(sorted(set(statuses))) or "no lit beams",
                         objective=float(np.min(objs)) if objs else np.nan,
                         bound=float(np.min(objs)) if objs else np.nan,
                         compile_s=dec.info.compile_s, solve_s=dec.info.solve_s + solve_s, iterations=len(statuses))
        del ok
        return Decision(scheme=self.name, alpha=dec.alpha, power_share=share, relaxed=dec.relaxed, info=info), state


@dataclass(frozen=True)
class BandwidthOptions:
    """Options of the in-beam band-share scheme ([scheme_options.bandwidth_pf]): the base pattern and the share
    program's solver."""

    base: str = option("illumination_lp", "Scheme whose illumination pattern is used.", choices=base_schemes)
    solver: str = option("clarabel", "Exponential-cone solver for the share program.", choices=("clarabel", "scs"))


@register("bandwidth_pf", BandwidthOptions, uses_cvxpy=True, compare=False)
class BandwidthPF:
    """The base scheme's pattern; inside each lit beam the band is split among the UEs with data by the
    convex proportional-fair share program (equal shares for equal weights) instead of the PF scheduler."""

    def __init__(self, cfg: Config, options: BandwidthOptions):
        self.cfg, self.options = cfg, options
        self.base = make(options.base, cfg)

    def decide(self, snap: Snapshot, state):
        """The base scheme's decision under this scheme's name with in_beam = "bandwidth_pf" (the evaluator splits
        every lit beam's band by the PF share program, solver options.solver). ``state`` is the base scheme's: passed
        to it, and its new state returned."""
        dec, state = self.base.decide(snap, state)
        return dataclasses.replace(dec, scheme=self.name, in_beam="bandwidth_pf",
                                   in_beam_solver=self.options.solver), state
