"""The link-to-rate model: spectral efficiency from SINR, and the received-SNR rows of a set of links.

Used by the evaluator (lmcsn_opt.evaluate) and by every scheme that needs a link's rate or interference
(the heuristics' per-slot bits, the formulations' rates and couplings), so the two can never disagree.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from .config import Config

__all__ = ["lit_rx_rows", "spectral_efficiency"]


def spectral_efficiency(sinr_lin, cfg: Config) -> np.ndarray:
    """Spectral efficiency (bit/s/Hz) from linear SINR.

    tr36942_shannon: TR 36.942 Annex A.2: 0 below SINR_min; alpha log2(1 + SINR), capped at SE_max
    (DL defaults alpha 0.6, SINR_min -10 dB, SE_max 4.4 bit/s/Hz, Table A.2.1.1-1).
    shannon: log2(1 + SINR).
    """
    up = cfg.user_plane
    sinr = np.asarray(sinr_lin, dtype=float)
    se = np.log2(1.0 + np.maximum(sinr, 0.0))
    if up.rate_model == "shannon":
        return se
    se = np.minimum(up.shannon_alpha * se, up.max_spectral_efficiency_bps_per_hz)
    return np.where(sinr >= 10 ** (up.sinr_min_db / 10), se, 0.0)


def lit_rx_rows(snap, links: np.ndarray) -> np.ndarray:
    """Dense float32 [len(links), cell] received SNR of ``links`` at every target cell centre: computed
    for these links only (Snapshot.rx_rows), or taken from a precomputed rx_snr (toy snapshots)."""
    if hasattr(snap, "rx_rows"):
        return snap.rx_rows(links)
    return snap.rx_snr[links].toarray()
