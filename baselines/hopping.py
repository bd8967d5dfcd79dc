"""Beam-hopping building blocks shared by the heuristic schemes.

Aim cells are indexed as in Snapshot.link_cell: target cells 0..n_cells-1, then margin cells.
The interference-avoidance rule (SPEC section 4, "RR beam hopping with interference avoidance"):
in one slot no two lit beams, of any satellites, aim at cells whose centres are closer than
``user_plane.exclusion_distance_km`` (Scene.conflicts); every satellite lights at most
``service_beams.beams_per_satellite`` beams per slot.
"""

from __future__ import annotations

import numpy as np


def default_serving_links(snap) -> np.ndarray:
    """For every aim cell, its default serving link: the highest-elevation candidate of a target cell,
    the single background link of a margin cell; -1 where a cell has none. Shape [aim_cell]."""
    n_aim = snap.scene.n_cells + snap.scene.margin_cells.size
    best = -np.ones(n_aim, dtype=np.int64)
    nt = snap.n_target_links
    t_cells = snap.link_cell[:nt]
    el = snap.elevation_rad[snap.link_row[:nt], t_cells]
    order = np.lexsort((-el, t_cells))  # by cell, highest elevation first
    first = np.ones(order.size, dtype=bool)
    first[1:] = t_cells[order][1:] != t_cells[order][:-1]
    best[t_cells[order][first]] = order[first]
    m = np.arange(nt, snap.n_links)
    best[snap.link_cell[m]] = m
    return best


def check_frame(snap, alpha: np.ndarray) -> None:
    """Raise AssertionError if a frame breaks the beam budget or the avoidance rule."""
    B = snap.scene.cfg.service_beams.beams_per_satellite
    conf = snap.scene.conflicts
    for f in range(alpha.shape[0]):
        lit = np.flatnonzero(alpha[f])
        counts = np.bincount(snap.link_row[lit], minlength=snap.sat_interf.size)
        assert counts.max(initial=0) <= B, f"slot {f}: a satellite lights {counts.max()} > {B} beams"
        cells = snap.link_cell[lit]
        assert np.unique(cells).size == cells.size, f"slot {f}: a cell is lit by two beams"
        sub = conf[cells][:, cells]
        assert sub.nnz == 0, f"slot {f}: {sub.nnz // 2} pairs of lit cells closer than the exclusion distance"


class _SlotState:
    """Per-slot budgets and blocked cells, seeded from a prior pattern."""

    def __init__(self, snap, prior_row=None):
        self.snap = snap
        self.B = snap.scene.cfg.service_beams.beams_per_satellite
        self.conf = snap.scene.conflicts
        n_aim = snap.scene.n_cells + snap.scene.margin_cells.size
        self.blocked = np.zeros(n_aim, dtype=bool)
        self.used = np.zeros(snap.sat_interf.size, dtype=np.int64)
        if prior_row is not None:
            for l in np.flatnonzero(prior_row):
                self.light(l)

    def can(self, l) -> bool:
        return self.used[self.snap.link_row[l]] < self.B and not self.blocked[self.snap.link_cell[l]]

    def light(self, l) -> None:
        c = self.snap.link_cell[l]
        self.used[self.snap.link_row[l]] += 1
        self.blocked[c] = True
        a, b = self.conf.indptr[c], self.conf.indptr[c + 1]
        self.blocked[self.conf.indices[a:b]] = True


def round_robin_frame(snap, links: np.ndarray, offset: int = 0, max_slots: int | None = None,
                      prior: np.ndarray | None = None, wait: np.ndarray | None = None) -> np.ndarray:
    """Light every link of ``links`` once, slot after slot: each satellite walks its queue (cells in
    H3-index order, rotated by ``offset``) and lights the next cells that fit its beam budget and the
    avoidance rule; cells that do not fit wait at the head of the queue for the next slot; satellites
    take turns in a rotating order; with ``wait`` [aim_cell] (snapshots since each cell was last lit),
    the longest-waiting cells go first. Stops when every link is lit, after ``max_slots`` slots, or when
    a slot makes no progress. ``prior`` [slot, link]: beams already lit (count toward budgets and block).
    Returns alpha [slot, link] (at least the prior's slots)."""
    L = snap.n_links
    links = np.asarray(links, dtype=np.int64)
    rows = snap.link_row[links]
    # per link: its satellite's queue index qi and its position in that queue (H3-index order rotated)
    qi = np.zeros(links.size, dtype=np.int64)
    pos = np.zeros(links.size, dtype=np.int64)
    uniq = np.unique(rows)
    for j, r in enumerate(uniq):
        sel = np.flatnonzero(rows == r)
        sel = sel[np.argsort(snap.link_cell[links[sel]], kind="stable")]
        k = offset % sel.size
        qi[sel] = j
        pos[sel] = (np.arange(sel.size) - k) % sel.size
    w = np.zeros(links.size) if wait is None else np.asarray(wait, dtype=float)[snap.link_cell[links]]
    n_q = max(uniq.size, 1)
    pending = np.ones(links.size, dtype=bool)
    slots = []
    f = 0
    n_prior = 0 if prior is None else prior.shape[0]
    while pending.any():
        if max_slots is not None and f >= max_slots:
            break
        st = _SlotState(snap, prior[f] if f < n_prior else None)
        lit = np.zeros(L, dtype=bool) if f >= n_prior else prior[f].copy()
        # longest-waiting first, then satellites in a rotating turn, then each satellite's queue order
        order = np.lexsort((pos, (qi + f + offset) % n_q, -w))
        progress = False
        for i in order[pending[order]]:
            l = links[i]
            if st.can(l):
                st.light(l)
                lit[l] = True
                pending[i] = False
                progress = True
        slots.append(lit)
        f += 1
        if not progress and f >= n_prior:
            break
    while len(slots) < n_prior:
        slots.append(prior[len(slots)].copy())
    if not slots:
        return np.zeros((max(n_prior, 1), L), dtype=bool)
    return np.array(slots, dtype=bool)


def add_background(snap, alpha: np.ndarray, offset: int = 0) -> np.ndarray:
    """Interfering satellites' background beams on the margin cells, round robin inside the frame of
    ``alpha`` with the budgets and cells that the main scheme left free."""
    if snap.scene.cfg.user_plane.background == "none" or snap.n_links == snap.n_target_links:
        return alpha
    margin = np.arange(snap.n_target_links, snap.n_links)
    return round_robin_frame(snap, margin, offset=offset, max_slots=alpha.shape[0], prior=alpha)
