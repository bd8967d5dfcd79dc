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
        serve = default_serving_links(snap)[: snap.scene.n_cells]
        links = serve[serve >= 0]
        if self.options.skip_empty_cells and snap.demand_bits is not None:
            links = links[snap.demand_bits[snap.link_cell[links]] > 0]
        alpha = round_robin_frame(snap, links, offset=snap.index)
        if self.cfg.user_plane.frame_slots > 0:
            alpha = _fit(alpha, self.cfg.user_plane.frame_slots, snap, links)
        alpha = add_background(snap, alpha, offset=snap.index)
        return Decision(scheme=self.name, alpha=alpha), state


def _fit(alpha, n_slots, snap, links):
    """A frame of exactly n_slots: cut (cells not yet lit wait for the next frame) or continue the
    round robin from the start for the extra slots."""
    if alpha.shape[0] >= n_slots:
        return alpha[:n_slots]
    out = [alpha]
    while sum(a.shape[0] for a in out) < n_slots:
        out.append(round_robin_frame(snap, links, offset=snap.index + len(out)))
    return np.concatenate(out)[:n_slots]
