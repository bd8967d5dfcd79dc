"""Greedy demand-first beam hopping: every slot, light the cells with the most unmet demand."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lmcsn_opt.config import _opt
from lmcsn_opt.scheme import Decision, register

from .hopping import _SlotState, add_background, default_serving_links, round_robin_frame


@dataclass(frozen=True)
class GreedyOptions:
    priority: str = _opt("unmet_bits", "Order of the cells in each slot: most unmet bits first, or most unmet"
                         " slots (unmet bits over the bits one lit slot delivers) first.",
                         choices=("unmet_bits", "unmet_slots"))


@register("greedy", GreedyOptions)
class Greedy:
    """Demand-first hopping over a frame of the round-robin length (or user_plane.frame_slots): each slot,
    every satellite lights, among its cells with unmet demand, those with the highest priority that fit
    its beam budget and the avoidance rule; a lit slot is taken to deliver W * SE(SNR) * T / F bits."""

    def __init__(self, cfg, options: GreedyOptions):
        self.cfg, self.options = cfg, options

    def decide(self, snap, state):
        from lmcsn_opt.evaluate import spectral_efficiency

        cfg = self.cfg
        serve = default_serving_links(snap)[: snap.scene.n_cells]
        has = serve >= 0
        links = serve[has]
        F = cfg.user_plane.frame_slots or round_robin_frame(snap, links, offset=snap.index).shape[0]
        demand = snap.demand_bits if snap.demand_bits is not None else np.full(snap.scene.n_cells, np.inf)
        per_slot = (snap.scene.bandwidth_hz * spectral_efficiency(snap.link_snr_lin[links], cfg)
                    * cfg.time.snapshot_s / F)
        d = demand[snap.link_cell[links]]
        # full buffer: a cell can absorb continuous service for the whole snapshot (F lit slots' worth)
        unmet = np.where(np.isfinite(d), d, F * per_slot)
        alpha = np.zeros((F, snap.n_links), dtype=bool)
        for f in range(F):
            st = _SlotState(snap)
            if self.options.priority == "unmet_bits":
                prio = unmet
            else:
                prio = unmet / np.maximum(per_slot, 1e-9)
            order = np.argsort(-prio, kind="stable")
            for i in order:
                if unmet[i] <= 0:
                    break  # priorities are sorted: the rest have nothing left to send
                if per_slot[i] <= 0:
                    continue  # a cell its satellite cannot serve (SNR below the rate floor)
                l = links[i]
                if st.can(l):
                    st.light(l)
                    alpha[f, l] = True
                    unmet[i] -= per_slot[i]
        alpha = add_background(snap, alpha, offset=snap.index)
        return Decision(scheme=self.name, alpha=alpha), state
