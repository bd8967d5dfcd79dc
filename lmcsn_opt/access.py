"""Contention-based random access (4-step RA, TS 38.321 section 5.1) on periodic PRACH occasions.

Scope: every service cell has its own PRACH occasions (one every ``prach_period_ms``) and its own
preamble pool per occasion (54 for initial access, 10 reserved for handover: separate pools, so the
two never collide with each other). A UE with an access need transmits a preamble, drawn uniformly
from its pool, in the cell's next occasion. Two or more UEs on the same preamble in the same
occasion collide: all of them fail (no capture), which they learn at contention resolution (Msg4
time); each then backs off uniformly in [0, backoff] (TS 38.321 section 5.1.4/5.1.5, backoff
indicator) and retries in the first occasion after that, up to ``max_preamble_transmissions``
(TS 38.331 preambleTransMax, n10 here). A procedure fails when its attempts are exhausted or when its
next attempt could not complete before its deadline (handover time limit).

Message timeline of an attempt in occasion t_o with round-trip time RTT (twice the one-way delay of
the geometry): Msg1 (1 slot) -> RAR (gNB processing, 1 slot, RTT) -> Msg3 (UE processing, 1 slot) ->
Msg4 (gNB processing, 1 slot, RTT): done at t_o + 4 slots + 2 RTT + 2 t_gNB + t_UE.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RachParams:
    period_s: float = 0.08
    n_preambles: int = 54
    max_transmissions: int = 10
    backoff_s: float = 0.02
    slot_s: float = 1e-3
    gnb_processing_s: float = 1e-3
    ue_processing_s: float = 1e-3

    def procedure_s(self, rtt_s):
        """Msg1 to Msg4 (contention resolution) duration for an attempt, s."""
        return 4 * self.slot_s + 2 * np.asarray(rtt_s) + 2 * self.gnb_processing_s + self.ue_processing_s


def rach_params(cfg, handover: bool) -> RachParams:
    a, k = cfg.access, cfg.kpi
    return RachParams(period_s=a.prach_period_ms / 1e3,
                      n_preambles=a.preambles_handover if handover else a.preambles_initial,
                      max_transmissions=a.max_preamble_transmissions, backoff_s=a.backoff_ms / 1e3,
                      slot_s=cfg.time.slot_s, gnb_processing_s=k.gnb_processing_ms / 1e3,
                      ue_processing_s=k.ue_processing_ms / 1e3)


@dataclass(frozen=True)
class RachResult:
    success: np.ndarray  # [ue] bool
    attempts: np.ndarray  # [ue] preamble transmissions made
    done_s: np.ndarray  # [ue] completion time of the successful attempt (nan on failure)
    latency_s: np.ndarray  # [ue] done_s - arrival_s (nan on failure)
    collisions: np.ndarray  # [ue] attempts that collided


def simulate(arrival_s: np.ndarray, group: np.ndarray, rtt_s: np.ndarray, p: RachParams, rng: np.random.Generator,
             deadline_s: np.ndarray | None = None) -> RachResult:
    """Random access of many UEs at once, vectorised over UEs and occasions.

    arrival_s [ue]: when each UE starts the procedure; group [ue]: its preamble pool (e.g. its service
    cell: UEs of different groups never collide); rtt_s [ue]: round-trip time; deadline_s [ue]: the
    latest allowed completion time (inf: none): an attempt that could not complete by then is not made
    and the procedure fails. Occasions at k * period_s in every group."""
    n = arrival_s.size
    arrival_s = np.asarray(arrival_s, dtype=float)
    rtt_s = np.broadcast_to(np.asarray(rtt_s, dtype=float), (n,))
    deadline = np.full(n, np.inf) if deadline_s is None else np.broadcast_to(np.asarray(deadline_s, float), (n,))
    success = np.zeros(n, dtype=bool)
    attempts = np.zeros(n, dtype=np.int64)
    collisions = np.zeros(n, dtype=np.int64)
    done = np.full(n, np.nan)
    if n == 0:
        return RachResult(success, attempts, done, done.copy(), collisions)
    occ = np.ceil(arrival_s / p.period_s - 1e-9).astype(np.int64)  # next occasion index
    t_proc = p.procedure_s(rtt_s)
    pending = occ * p.period_s + t_proc <= deadline  # an attempt must be able to complete in time
    gid = np.unique(group, return_inverse=True)[1].astype(np.int64)
    while pending.any():
        k = occ[pending].min()
        tx = np.flatnonzero(pending & (occ == k))
        pre = rng.integers(0, p.n_preambles, tx.size)
        key = gid[tx] * p.n_preambles + pre
        _, inv, cnt = np.unique(key, return_inverse=True, return_counts=True)
        alone = cnt[inv] == 1
        attempts[tx] += 1
        t_occ = k * p.period_s
        ok = tx[alone]
        success[ok] = True
        done[ok] = t_occ + t_proc[ok]
        pending[ok] = False
        bad = tx[~alone]
        collisions[bad] += 1
        out = attempts[bad] >= p.max_transmissions
        pending[bad[out]] = False
        retry = bad[~out]
        t_next = t_occ + t_proc[retry] + rng.random(retry.size) * p.backoff_s
        occ[retry] = np.maximum(np.ceil(t_next / p.period_s - 1e-9).astype(np.int64), k + 1)
        late = occ[retry] * p.period_s + t_proc[retry] > deadline[retry]
        pending[retry[late]] = False
    return RachResult(success, attempts, done, done - arrival_s, collisions)
