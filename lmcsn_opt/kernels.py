"""Compiled loops (numba): the per-slot scheduler loop of the evaluator.

Each kernel does, operation for operation, what the pure-numpy reference next to its caller does
(evaluate.pf_schedule_reference), so the results are bit-identical: IEEE double arithmetic in the same
order, no fast-math (numba does not contract a * b + c into a fused multiply-add unless asked to).
tests/test_kernels.py holds every kernel against its reference on toys and on a paper snapshot.

Compiled on first use and cached on disk next to this module (``cache=True``), so a fresh install
compiles once (about 1 s per kernel on the 2-core machine, docs/PERFORMANCE.md) and every later process
loads the machine code; no build step is asked of the user.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def pf_cells(rate, cell_start, remaining, avg, n_slots, slot_s, decay, inv_tc, served, active):
    """Proportional fair in every cell over n_slots slots; cells do not interact, so each cell's UEs
    (the contiguous range cell_start[c]:cell_start[c + 1] of the UE axis) run through all the slots in
    turn. Per slot t (frame slot t mod F): every UE with data counts an active slot; every UE's average
    decays; the UE with data and the largest rate / average among those with a non-zero rate wins (the
    first on ties) and is served min(rate * slot, remaining) bits; its average gains served rate / t_c.
    rate [F, ue]; remaining, avg, served, active [ue] are updated in place."""
    F = rate.shape[0]
    n_cells = cell_start.size - 1
    for c in range(n_cells):
        a, b = cell_start[c], cell_start[c + 1]
        for t in range(n_slots):
            f = t % F
            best = 0.0
            win = -1
            for i in range(a, b):
                has = remaining[i] > 0
                if has:
                    active[i] += 1.0
                avg[i] *= decay
                r = rate[f, i]
                if has and r > 0:
                    m = r / avg[i]
                    if m > best:
                        best = m
                        win = i
            if win >= 0:
                bits = min(rate[f, win] * slot_s, remaining[win])
                remaining[win] -= bits
                served[win] += bits
                avg[win] += (bits / slot_s) * inv_tc
