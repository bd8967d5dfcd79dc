"""Rounding of a time-share solution x[link] in [0, 1] into a feasible per-slot pattern alpha[slot, link].

Each cell with a positive total share gets max(1, round(F s)) slots of an F-slot frame on the
link delivering most of its relaxed service (s = the share that link needs to deliver all of it),
trimmed so that no satellite exceeds B * F beam-slots (slot_counts). Links are then
placed, largest n_l first, into the slots where they fit (satellite beam budget, the cell not lit,
no conflicting cell lit), preferring the emptiest slots; a link that finds fewer feasible slots than
n_l gets as many as fit. Every slot of the result satisfies the budget and the avoidance rule, so
the rounded pattern's time shares are feasible for the relaxation and its objective can never
exceed the relaxed optimum.
"""

from __future__ import annotations

import numpy as np


def slot_counts(x: np.ndarray, cell: np.ndarray, sat: np.ndarray, F: int, B: int, eps: float = 1e-6,
                rate: np.ndarray | None = None) -> np.ndarray:
    """Integer slots per link from shares x: every cell with a positive total share gets
    max(1, round(F * s)) slots (at most F), all on the link l* delivering most of its relaxed service,
    s = sum_l x_l r_l / r_l* (one serving satellite per cell per frame; r = 1 without ``rate``),
    then trimmed to B*F beam-slots per satellite (the links whose
    rounding gained most lose first). A cell asking for a small share still gets one slot: the frame
    cannot represent less, and a dark cell would serve nothing."""
    x = np.clip(x, 0.0, 1.0)
    n_cells = int(cell.max(initial=-1)) + 1
    r = np.ones(x.size) if rate is None else np.asarray(rate, dtype=float)
    contrib = x * r
    order = np.lexsort((-contrib, cell))
    first = np.ones(order.size, dtype=bool)
    first[1:] = cell[order][1:] != cell[order][:-1]
    best = order[first]  # the link contributing most to each cell
    # share the chosen link needs to deliver what the cell's links deliver together
    served = np.bincount(cell, weights=contrib, minlength=n_cells)[cell[best]]
    share = np.where(r[best] > 0, served / np.maximum(r[best], 1e-300), 0.0)
    tot = np.bincount(cell, weights=x, minlength=n_cells)[cell[best]]
    n = np.zeros(x.size, dtype=np.int64)
    want = np.minimum(np.maximum(np.floor(share * F + 0.5), 1), F).astype(np.int64)
    want[tot <= eps] = 0
    n[best] = want
    target = np.zeros(x.size)
    target[best] = share * F
    load = np.bincount(sat, weights=n, minlength=int(sat.max(initial=-1)) + 1)
    for g in np.flatnonzero(load > B * F):
        idx = np.flatnonzero((sat == g) & (n > 0))
        excess = int(load[g] - B * F)
        for l in idx[np.argsort(target[idx] - n[idx], kind="stable")]:
            if excess <= 0:
                break
            take = min(excess, n[l] - 1) if n[l] > 1 else 0
            n[l] -= take
            excess -= take
        for l in idx[np.argsort(target[idx], kind="stable")]:  # still over: drop the smallest shares
            if excess <= 0:
                break
            excess -= n[l]
            n[l] = 0
    return n


def round_pattern(x: np.ndarray, cell: np.ndarray, sat: np.ndarray, cliques, F: int, B: int,
                  n_cells: int, rate: np.ndarray | None = None) -> np.ndarray:
    """alpha [F, n] bool for the links of a LinkData-like instance (cell, sat arrays over links); with
    ``rate`` [n], each cell's slots go to the link delivering most of its relaxed service."""
    n_links = x.size
    counts = slot_counts(x, cell, sat, F, B, rate=rate)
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
    # repair: a cell that wanted slots but found none tries its other links (other satellites)
    wanted = np.bincount(cell, weights=counts, minlength=n_cells) > 0
    r = np.ones(n_links) if rate is None else np.asarray(rate, dtype=float)
    for c in np.flatnonzero(wanted & ~cell_lit.any(axis=0)):
        nb = list(nbrs[c])
        for l in sorted(np.flatnonzero(cell == c), key=lambda i: -r[i]):
            s = int(sat[l])
            ok = ~cell_lit[:, c] & (sat_used[:, s] < B)
            if nb:
                ok &= ~cell_lit[:, nb].any(axis=1)
            slots = np.flatnonzero(ok)
            if slots.size:
                f = slots[np.argmin(alpha[slots].sum(axis=1))]
                alpha[f, l] = True
                cell_lit[f, c] = True
                sat_used[f, s] += 1
                break
    return alpha
