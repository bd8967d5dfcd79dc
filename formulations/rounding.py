"""Rounding of a time-share solution x[link] in [0, 1] into a feasible per-slot pattern alpha[slot, link].

Each link gets n_l = floor(x_l F + 1/2) slots of an F-slot frame, trimmed so that no cell exceeds F
slots and no satellite exceeds B * F beam-slots (largest fractional parts first). Links are then
placed, largest n_l first, into the slots where they fit (satellite beam budget, the cell not lit,
no conflicting cell lit), preferring the emptiest slots; a link that finds fewer feasible slots than
n_l gets as many as fit. Every slot of the result satisfies the budget and the avoidance rule, so
the rounded pattern's time shares are feasible for the relaxation and its objective can never
exceed the relaxed optimum.
"""

from __future__ import annotations

import numpy as np


def slot_counts(x: np.ndarray, cell: np.ndarray, sat: np.ndarray, F: int, B: int) -> np.ndarray:
    """Integer slots per link from shares x, within F per cell and B*F per satellite."""
    target = np.clip(x, 0.0, 1.0) * F
    n = np.floor(target + 0.5).astype(np.int64)
    for group, cap in ((cell, F), (sat, B * F)):
        tot = np.bincount(group, weights=n, minlength=group.max(initial=0) + 1)
        over = np.flatnonzero(tot > cap)
        for g in over:
            idx = np.flatnonzero(group == g)
            excess = int(tot[g] - cap)
            # remove slots from the links whose rounding gained most (target - n smallest)
            order = idx[np.argsort(target[idx] - n[idx], kind="stable")]
            for l in order:
                if excess <= 0:
                    break
                take = min(excess, n[l])
                n[l] -= take
                excess -= take
    return n


def round_pattern(x: np.ndarray, cell: np.ndarray, sat: np.ndarray, cliques, F: int, B: int,
                  n_cells: int) -> np.ndarray:
    """alpha [F, n] bool for the links of a LinkData-like instance (cell, sat arrays over links)."""
    n_links = x.size
    counts = slot_counts(x, cell, sat, F, B)
    # conflicting cells of each cell (from the cliques)
    nbrs = [set() for _ in range(n_cells)]
    for q in cliques:
        for a in q:
            nbrs[a].update(int(b) for b in q if b != a)
    alpha = np.zeros((F, n_links), dtype=bool)
    cell_lit = np.zeros((F, n_cells), dtype=bool)
    sat_used = np.zeros((F, int(sat.max(initial=0)) + 1), dtype=np.int64)
    order = np.argsort(-counts - np.clip(x, 0, 1) * 1e-3, kind="stable")
    for l in order:
        need = int(counts[l])
        if need <= 0:
            break
        c, s = int(cell[l]), int(sat[l])
        nb = list(nbrs[c])
        ok = ~cell_lit[:, c] & (sat_used[:, s] < B)
        if nb:
            ok &= ~cell_lit[:, nb].any(axis=1)
        slots = np.flatnonzero(ok)
        if slots.size == 0:
            continue
        load = alpha[slots].sum(axis=1)
        pick = slots[np.argsort(load, kind="stable")[:need]]
        alpha[pick, l] = True
        cell_lit[pick, c] = True
        sat_used[pick, s] += 1
    return alpha
