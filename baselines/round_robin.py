"""Round-robin beam hopping with interference avoidance (the reference study's user-plane baseline)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, register

from .hopping import hopping_frame, serving_links

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from lmcsn_opt.config import Config
    from lmcsn_opt.snapshot import Snapshot


@dataclass(frozen=True)
class RoundRobinOptions:
    """Options of the round-robin scheme ([scheme_options.round_robin])."""

    skip_empty_cells: bool = option(False, "Leave cells without queued bits out of the cycle (classic round robin"
                                  " lights every cell).")


@register("round_robin", RoundRobinOptions, fallback=True, base=True)
class RoundRobin:
    """Each target cell served by the satellite of the study's association (user_plane.association); every
    satellite visits its cells in turn. Under the default avoidance (intra_satellite) every satellite lights
    min(beams_per_satellite, its cells) beams in every slot, as the source runs it; under strict avoidance
    no two adjacent cells are co-lit and the frame is as long as it takes to light every cell once
    (baselines/hopping.py)."""

    def __init__(self, cfg: Config, options: RoundRobinOptions):
        self.cfg, self.options = cfg, options

    def decide(self, snap: Snapshot, state):
        """state: snapshots since each target cell was last lit (used under strict avoidance when
        user_plane.frame_slots cuts the frame short, so the cells left dark go first in the next snapshot)."""
        nc = snap.scene.n_cells
        wait = np.zeros(nc) if state is None else np.asarray(state, dtype=float)
        serve = serving_links(snap, self.cfg)
        links = serve[serve >= 0]
        if self.options.skip_empty_cells and snap.demand_bits is not None:
            links = links[snap.demand_bits[snap.link_cell[links]] > 0]
        alpha = hopping_frame(snap, links, self.cfg, wait=wait)
        lit = np.zeros(nc, dtype=bool)
        lit[snap.link_cell[np.flatnonzero(alpha[:, : snap.n_target_links].any(axis=0))]] = True
        return Decision(scheme=self.name, alpha=alpha), np.where(lit, 0.0, wait + 1.0)
