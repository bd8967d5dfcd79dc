"""Round-robin beam hopping with interference avoidance (the reference study's user-plane baseline)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lmcsn_opt.config import _opt
from lmcsn_opt.scheme import Decision, register

from .hopping import add_background, default_serving_links, round_robin_frame


@dataclass(frozen=True)
class RoundRobinOptions:
    skip_empty_cells: bool = _opt(False, "Leave cells without required bits out of the cycle (classic round robin"
                                  " lights every cell).")


@register("round_robin", RoundRobinOptions)
class RoundRobin:
    """Each cell served by its highest-elevation satellite; every satellite cycles through its cells with
    up to beams_per_satellite beams per slot, never lighting two co-channel beams closer than the
    exclusion distance; the frame is as long as it takes to light every cell once."""

    def __init__(self, cfg, options: RoundRobinOptions):
        self.cfg, self.options = cfg, options

    def decide(self, snap, state):
        """state: snapshots since each target cell was last lit (used when user_plane.frame_slots cuts the
        frame short, so the cells left dark go first in the next snapshot)."""
        nc = snap.scene.n_cells
        wait = np.zeros(nc) if state is None else np.asarray(state, dtype=float)
        serve = default_serving_links(snap)[:nc]
        links = serve[serve >= 0]
        if self.options.skip_empty_cells and snap.demand_bits is not None:
            links = links[snap.demand_bits[snap.link_cell[links]] > 0]
        n_fixed = self.cfg.user_plane.frame_slots
        if n_fixed > 0:
            alpha = round_robin_frame(snap, links, offset=snap.index, max_slots=n_fixed, wait=wait)
            if alpha.shape[0] < n_fixed:  # every cell lit before the frame's end: start the cycle again
                extra = round_robin_frame(snap, links, offset=snap.index + 1, wait=wait)
                while alpha.shape[0] < n_fixed:
                    alpha = np.concatenate([alpha, extra])
                alpha = alpha[:n_fixed]
        else:
            alpha = round_robin_frame(snap, links, offset=snap.index, wait=wait)
        lit = np.zeros(nc, dtype=bool)
        lit[snap.link_cell[np.flatnonzero(alpha[:, : snap.n_target_links].any(axis=0))]] = True
        alpha = add_background(snap, alpha, offset=snap.index)
        return Decision(scheme=self.name, alpha=alpha), np.where(lit, 0.0, wait + 1.0)
