"""The link-to-rate model: the link abstraction (spectral efficiency from SINR), the overhead factor, and the
received-SNR rows of a set of links.

Used by the evaluator (lmcsn_opt.evaluate) and by every scheme that needs a link's rate or interference
(the heuristics' per-slot bits, the formulations' rates and couplings), so the two can never disagree.

Link abstractions (radio.link_abstraction; tables and their sources in linktables.py, docs/MODEL.md):
- nr_cqi_table1 / nr_cqi_table2: NR link adaptation on TS 38.214 Table 5.2.2.1-2 / -3: the highest CQI whose
  SINR switching point (10 % BLER) the SINR reaches, its spectral efficiency Qm R / 1024; 0 below CQI 1;
- dvbs2x: the DVB-S2X MODCODs (EN 302 307-2 Table 20a with the DVB-S2 ones it keeps): the most efficient
  MODCOD whose ideal Es/N0 the SINR reaches (Es/N0 = SINR (1 + roll-off): the symbol rate is W / (1 + roll-off)),
  its bits per symbol over (1 + roll-off);
- attenuated_shannon: TR 36.942 Annex A.2, 0 below SINR_min, alpha log2(1 + SINR) capped at SE_max;
- shannon: log2(1 + SINR).
The delivered spectral efficiency is the abstraction's times (1 - radio.overhead_fraction), applied here and
nowhere else.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import numpy as np

from . import linktables

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from .config import Config

__all__ = ["LINK_ABSTRACTIONS", "concave_surrogate", "link_spectral_efficiency", "lit_rx_rows", "spectral_efficiency",
           "step_table"]

LINK_ABSTRACTIONS = ("nr_cqi_table1", "nr_cqi_table2", "dvbs2x", "attenuated_shannon", "shannon")


@functools.lru_cache(maxsize=None)
def step_table(name: str, dvbs2x_rolloff: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """(switching points as linear SINR, ascending; spectral efficiency bit/s/Hz from each point on) of a table
    abstraction: the upper envelope of its entries, so that a SINR gets the most efficient entry it reaches."""
    if name == "nr_cqi_table1":
        thr_db, se = linktables.CQI_TABLE1_SINR_DB, linktables.cqi_spectral_efficiency(linktables.CQI_TABLE1)
    elif name == "nr_cqi_table2":
        thr_db, se = linktables.cqi_table2_thresholds_db(), linktables.cqi_spectral_efficiency(linktables.CQI_TABLE2)
    elif name == "dvbs2x":
        # the SINR's noise is over the whole channel W = Rs (1 + roll-off): Es/N0 = SINR (1 + roll-off)
        thr_db = np.array([m[2] for m in linktables.DVBS2X_MODCODS]) - 10.0 * np.log10(1.0 + dvbs2x_rolloff)
        se = np.array([m[1] for m in linktables.DVBS2X_MODCODS]) / (1.0 + dvbs2x_rolloff)
    else:
        raise ValueError(f"{name!r} is not a table abstraction")
    order = np.argsort(thr_db, kind="stable")
    thr_db, se = np.asarray(thr_db, float)[order], np.maximum.accumulate(np.asarray(se, float)[order])
    keep = np.r_[True, se[1:] > se[:-1]]  # an entry no better than one reached earlier is never chosen
    out = (10.0 ** (thr_db[keep] / 10.0), se[keep])
    for a in out:
        a.setflags(write=False)
    return out


def link_spectral_efficiency(sinr_lin, cfg: Config) -> np.ndarray:
    """Spectral efficiency (bit/s/Hz) of the configured link abstraction at linear SINR, before the overhead."""
    r = cfg.radio
    sinr = np.asarray(sinr_lin, dtype=float)
    name = r.link_abstraction
    if name in ("shannon", "attenuated_shannon"):
        se = np.log2(1.0 + np.maximum(sinr, 0.0))
        if name == "shannon":
            return se
        se = np.minimum(r.shannon_alpha * se, r.max_spectral_efficiency_bps_per_hz)
        return np.where(sinr >= 10 ** (r.sinr_min_db / 10), se, 0.0)
    thr, se_tab = step_table(name, r.dvbs2x_rolloff)
    k = np.searchsorted(thr, sinr, side="right")  # switching points reached
    return np.concatenate([[0.0], se_tab])[k]


def spectral_efficiency(sinr_lin, cfg: Config) -> np.ndarray:
    """Delivered spectral efficiency (bit/s/Hz of the channel bandwidth) at linear SINR: the link abstraction's
    times (1 - radio.overhead_fraction)."""
    return link_spectral_efficiency(sinr_lin, cfg) * (1.0 - cfg.radio.overhead_fraction)


def concave_surrogate(cfg: Config) -> tuple[float, float]:
    """(alpha, SE_max) of the concave rate model min(alpha log2(1 + SINR), SE_max) the formulations optimise in
    place of the link abstraction (before the overhead): shannon (1, inf); attenuated_shannon its own; a table its
    highest efficiency as the cap and the alpha that fits alpha log2(1 + SINR) to the table's points in least
    squares (docs/MODEL.md)."""
    r = cfg.radio
    if r.link_abstraction == "shannon":
        return 1.0, float("inf")
    if r.link_abstraction == "attenuated_shannon":
        return float(r.shannon_alpha), float(r.max_spectral_efficiency_bps_per_hz)
    thr, se = step_table(r.link_abstraction, r.dvbs2x_rolloff)
    x = np.log2(1.0 + thr)
    return float((x @ se) / (x @ x)), float(se[-1])


def lit_rx_rows(snap, links: np.ndarray) -> np.ndarray:
    """Dense float32 [len(links), cell] received SNR of ``links`` at every target cell centre: computed
    for these links only (Snapshot.rx_rows), or taken from a precomputed rx_snr (toy snapshots)."""
    if hasattr(snap, "rx_rows"):
        return snap.rx_rows(links)
    return snap.rx_snr[links].toarray()


