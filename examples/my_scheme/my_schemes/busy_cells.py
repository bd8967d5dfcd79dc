"""busy_cells: round-robin beam hopping over the cells with enough queued data only (a heuristic).

A cell whose queue is below ``min_queue_mbit`` stays dark for the snapshot, so it neither takes a beam nor
interferes; the other cells are visited in turn by their serving satellite under the study's association and
avoidance rule (lmcsn_opt.baselines.hopping.hopping_frame, the round-robin frame). Under full buffer every
cell is busy and the scheme is round robin.
"""

from __future__ import annotations

from dataclasses import dataclass

from lmcsn_opt.baselines.hopping import hopping_frame, serving_links
from lmcsn_opt.options import option
from lmcsn_opt.scheme import Decision, register

MBIT = 1e6


@dataclass(frozen=True)
class BusyCellsOptions:
    min_queue_mbit: float = option(0.5, "Queued data below which a cell stays dark for the snapshot.", "Mbit",
                                   lo=0.0)


@register("busy_cells", BusyCellsOptions, fallback=True, base=True)
class BusyCells:
    """Round robin over the cells with at least min_queue_mbit queued (all cells under full buffer)."""

    def __init__(self, cfg, options: BusyCellsOptions):
        self.cfg, self.options = cfg, options

    def decide(self, snap, state):
        serve = serving_links(snap, self.cfg)
        links = serve[serve >= 0]
        if snap.demand_bits is not None:  # None: no demand known, every cell is busy
            busy = snap.demand_bits[snap.link_cell[links]] >= self.options.min_queue_mbit * MBIT
            links = links[busy]
        alpha = hopping_frame(snap, links, self.cfg)  # [slot, link] bool, the background beams included
        return Decision(scheme=self.name, alpha=alpha), state
