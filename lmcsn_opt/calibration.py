"""The single-satellite calibration layout of TR 38.821 section 6.1.1 and its metrics (`lmcsn calibrate`).

One satellite at ``calibration.elevation_deg`` over a reference point on a spherical Earth, its
antenna boresight on the reference point. Beams are aimed on a hexagonal grid in the satellite's
UV plane (direction cosines in the antenna frame) with adjacent-beam spacing sqrt(3)/2 x the 3 dB
beamwidth (TR 38.821 section 6.1.1.1; the same spacing as QuaDRiGa's TR 38.821 calibration):
``serving_tiers`` tiers around the centre beam (2: 19 beams) serve, ``interfering_tiers`` further tiers
only interfere. With frequency reuse 3 the grid's three colour classes ((i - j) mod 3 of the axial beam
coordinates; no two neighbours alike) get a third of the band each.

UEs are dropped uniformly on the ground over the serving beams, each served by its best beam; those
whose best beam is not a serving beam are dropped again. Per UE (TR 38.821 definitions):
- coupling loss = path loss (FSPL over the true slant range + LOS shadow fading of TR 38.811 + the
  study's atmospheric and other losses) - G_tx(toward the UE, serving beam) - G_rx;
- geometry SIR = serving-beam power / the sum of the co-channel beams' powers (no fast fading);
- geometry SINR = serving / (co-channel interference + noise), noise = k T W_beam + NF.
Every beam has the same EIRP density: P_tx = density + 10 log10(W_beam / MHz) - G_max.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from . import channel, seeds
from .antenna import CircularAperture, array_from_config
from .constants import BOLTZMANN_DBW_PER_K_HZ

if TYPE_CHECKING:  # annotations only (docs/ARCHITECTURE.md, "Layers")
    from .config import Config

EARTH_RADIUS_M = 6371e3  # TR 38.811 section 6.6.2 (spherical Earth of the slant-range formula)


@dataclass(frozen=True)
class BeamGrid:
    """Beams of the calibration layout."""

    q: np.ndarray  # [beam] axial coordinate
    r: np.ndarray  # [beam] axial coordinate
    tier: np.ndarray  # [beam] hexagonal ring (0 = centre beam)
    colour: np.ndarray  # [beam] reuse-3 class, neighbours differ
    u0: np.ndarray  # [beam] aim direction cosine (antenna x)
    v0: np.ndarray  # [beam] aim direction cosine (antenna y)
    spacing_rad: float  # adjacent-beam spacing (angle in the UV plane)


def hex_grid(n_tiers: int, spacing_rad: float) -> BeamGrid:
    """Beams on a hexagonal grid of ``n_tiers`` rings around the centre: 1 + 3 n (n + 1) beams;
    neighbours sin(spacing) apart in the UV plane."""
    q, r = [], []
    for a in range(-n_tiers, n_tiers + 1):
        for b in range(max(-n_tiers, -a - n_tiers), min(n_tiers, -a + n_tiers) + 1):
            q.append(a)
            r.append(b)
    q, r = np.array(q), np.array(r)
    tier = np.maximum.reduce([np.abs(q), np.abs(r), np.abs(q + r)])
    s = np.sin(spacing_rad)
    u0 = s * (q + 0.5 * r)
    v0 = s * (np.sqrt(3.0) / 2.0 * r)
    order = np.lexsort((np.arctan2(v0, u0), tier))
    return BeamGrid(q[order], r[order], tier[order], ((q - r) % 3)[order], u0[order], v0[order], float(spacing_rad))


@dataclass(frozen=True)
class CalibrationResult:
    """The UEs of the calibration layout (run): coupling loss, geometry SIR and SINR (dB) and serving beam, [ue]
    each; the beam grid and the 3 dB beamwidth (deg)."""

    coupling_loss_db: np.ndarray  # [ue]
    sir_db: np.ndarray  # [ue]
    sinr_db: np.ndarray  # [ue]
    serving_beam: np.ndarray  # [ue]
    grid: BeamGrid
    hpbw_deg: float


def _antenna(cfg: Config):
    c = cfg.calibration
    f = cfg.radio.carrier_ghz * 1e9
    if c.antenna == "circular_aperture":
        ant = CircularAperture(c.aperture_radius_m, f, c.peak_gain_dbi)
        return ant, ant.half_power_beamwidth_rad(), c.peak_gain_dbi
    arr = array_from_config(cfg.service_beams, cfg.radio)
    from scipy.optimize import brentq

    t3 = brentq(lambda t: arr.gain_lin(np.sin(t), 0.0, np.cos(t), 0.0, 0.0) / arr.gain_lin(0.0, 0.0, 1.0, 0.0, 0.0)
                - 0.5, 1e-9, np.pi / 4)
    return arr, 2.0 * t3, arr.peak_gain_dbi


def run(cfg: Config, n_ues: int | None = None) -> CalibrationResult:
    """Drop the UEs and compute coupling loss, geometry SIR and SINR of the calibration layout."""
    c = cfg.calibration
    f = cfg.radio.carrier_ghz * 1e9
    ant, hpbw, gmax_dbi = _antenna(cfg)
    spacing = np.sqrt(3.0) / 2.0 * hpbw
    grid = hex_grid(c.serving_tiers + c.interfering_tiers, spacing)
    n = c.n_ues if n_ues is None else n_ues
    # geometry: reference point at the pole of a spherical Earth, the satellite at the given elevation
    # in the x-z plane, antenna boresight (w) on the reference point, antenna x in the x-z plane
    R, h = EARTH_RADIUS_M, c.altitude_km * 1e3
    el = np.radians(c.elevation_deg)
    ref = np.array([0.0, 0.0, R])
    d0 = np.sqrt((R * np.sin(el)) ** 2 + h * h + 2 * R * h) - R * np.sin(el)  # TR 38.811 eq. 6.6-3
    sat = ref + d0 * np.array([np.cos(el), 0.0, np.sin(el)])
    w_ax = (ref - sat) / d0
    x_ax = np.cross([0.0, 1.0, 0.0], w_ax)
    x_ax /= np.linalg.norm(x_ax)
    y_ax = np.cross(w_ax, x_ax)
    rng = seeds.rng_for(cfg.study.seed, 0, seeds.CALIBRATION)
    # ground radius that holds the serving beams' footprint (edge of the outer serving tier + half a beam)
    reach = np.arcsin(min(np.sin(spacing) * (c.serving_tiers + 0.75), 0.999))
    pts, best_all = [], []
    need = n
    while need > 0:
        m = max(2 * need, 1000)
        # uniform on the sphere cap around the point below the satellite's aim: sample the central angle
        # so that the area is uniform (cos alpha uniform), then keep points of the serving beams
        alpha_max = _cap_angle(R, d0, reach, el)
        ca = 1.0 - rng.random(m) * (1.0 - np.cos(alpha_max))
        phi = 2 * np.pi * rng.random(m)
        sa = np.sqrt(1.0 - ca * ca)
        p = R * np.stack([sa * np.cos(phi), sa * np.sin(phi), ca], axis=1)
        g_db, _ = _gains(ant, p, sat, x_ax, y_ax, w_ax, grid, gmax_dbi)
        best = np.argmax(g_db, axis=1)
        ok = grid.tier[best] <= c.serving_tiers
        pts.append(p[ok][:need])
        best_all.append(best[ok][:need])
        need -= int(min(ok.sum(), need))
    p = np.concatenate(pts)
    best = np.concatenate(best_all)
    g_db, dist = _gains(ant, p, sat, x_ax, y_ax, w_ax, grid, gmax_dbi)
    ue_up = p / R
    sin_el = np.einsum("nk,nk->n", (sat - p) / dist[:, None], ue_up)
    el_ue = np.arcsin(np.clip(sin_el, -1.0, 1.0))
    r = cfg.radio
    sf = channel.shadow_fading_db(el_ue, r.environment, f, rng, r.shadow_fading)
    pl = (channel.fspl_db(dist, f) + sf + channel.atmospheric_loss_db(el_ue, r.atmospheric_zenith_loss_db,
                                                                         r.atmospheric_model)
          + r.scintillation_and_other_loss_db)
    idx = np.arange(p.shape[0])
    cl = pl - g_db[idx, best] - c.ue_antenna_gain_dbi
    w_beam_hz = cfg.radio.bandwidth_mhz * 1e6 / c.frequency_reuse
    p_tx_dbw = c.eirp_density_dbw_per_mhz + 10 * np.log10(w_beam_hz / 1e6) - gmax_dbi
    rx = 10.0 ** ((p_tx_dbw + g_db - pl[:, None] + c.ue_antenna_gain_dbi) / 10.0)  # [ue, beam] W
    co = np.ones_like(rx, dtype=bool) if c.frequency_reuse == 1 else grid.colour[None, :] == grid.colour[best][:, None]
    s = rx[idx, best]
    i = np.where(co, rx, 0.0).sum(axis=1) - s
    noise_w = 10.0 ** ((BOLTZMANN_DBW_PER_K_HZ + 10 * np.log10(c.ue_temperature_k) + 10 * np.log10(w_beam_hz)
                        + c.ue_noise_figure_db) / 10.0)
    with np.errstate(divide="ignore"):
        sir = 10 * np.log10(s / i)
    sinr = 10 * np.log10(s / (i + noise_w))
    return CalibrationResult(cl, sir, sinr, best, grid, float(np.degrees(hpbw)))


def _cap_angle(R, d0, reach, el):
    """Earth-central angle (from the aim point) of a cap that holds every direction within ``reach`` of
    the boresight (a generous bound: the slant distance times the angle, plus the elevation stretch)."""
    return min(np.pi / 2, 1.3 * d0 * np.tan(reach) / (R * max(np.sin(el), 0.2)) + 1e-3)


def _gains(ant, p, sat, x_ax, y_ax, w_ax, grid: BeamGrid, gmax_dbi: float):
    """Transmit gain (dBi) [ue, beam] toward points p [ue, 3] and the slant ranges [ue]."""
    d = p - sat
    dist = np.linalg.norm(d, axis=1)
    dh = d / dist[:, None]
    u, v, w = dh @ x_ax, dh @ y_ax, dh @ w_ax
    w0 = np.sqrt(np.clip(1.0 - grid.u0 ** 2 - grid.v0 ** 2, 0.0, 1.0))
    if isinstance(ant, CircularAperture):
        cosang = u[:, None] * grid.u0[None, :] + v[:, None] * grid.v0[None, :] + w[:, None] * w0[None, :]
        g = ant.gain_lin(np.arccos(np.clip(cosang, -1.0, 1.0)))
    else:
        g = ant.gain_lin(u[:, None], v[:, None], w[:, None], grid.u0[None, :], grid.v0[None, :])
    with np.errstate(divide="ignore"):
        return 10 * np.log10(np.maximum(g, 1e-30)), dist


def percentiles(x) -> dict:
    """{p5, p50, p95} of the samples x, as floats (summary's --json contract)."""
    p5, p50, p95 = np.percentile(np.asarray(x, dtype=float), [5, 50, 95])
    return {"p5": float(p5), "p50": float(p50), "p95": float(p95)}


def summary(cfg: Config, res: CalibrationResult) -> dict:
    """The --json contract: coupling_loss_db, sir_db, sinr_db, each {p5, p50, p95}; plus the reference and
    the differences where the study gives one."""
    c = cfg.calibration
    out = {"coupling_loss_db": percentiles(res.coupling_loss_db), "sir_db": percentiles(res.sir_db),
           "sinr_db": percentiles(res.sinr_db)}
    ref = {"coupling_loss_db": c.reference_coupling_loss_db, "sir_db": c.reference_sir_db,
           "sinr_db": c.reference_sinr_db}
    extra = {}
    for k, v in ref.items():
        if v:
            extra[k] = {"reference": dict(zip(("p5", "p50", "p95"), v)),
                        "difference": {q: out[k][q] - r for q, r in zip(("p5", "p50", "p95"), v)}}
    return {**out, "reference": extra, "source": c.reference_source, "ues": int(res.sinr_db.size),
            "beams": int(res.grid.tier.size), "hpbw_deg": res.hpbw_deg,
            "beam_spacing_deg": float(np.degrees(res.grid.spacing_rad))}


def write_figure(cfg: Config, res: CalibrationResult, path) -> None:
    """CDFs of the coupling loss and the geometry SINR with the reference percentiles marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = cfg.calibration
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, x, ref, label in ((axes[0], res.coupling_loss_db, c.reference_coupling_loss_db, "coupling loss (dB)"),
                              (axes[1], res.sinr_db, c.reference_sinr_db, "geometry SINR (dB)")):
        xs = np.sort(x)
        ax.plot(xs, np.arange(1, xs.size + 1) / xs.size, label="lmcsn_opt")
        if ref:
            ax.plot(ref, [0.05, 0.5, 0.95], "o", color="black", label="published p5 / p50 / p95")
        ax.set_xlabel(label)
        ax.set_ylabel("CDF")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    fig.suptitle(f"{cfg.study.name}: {res.sinr_db.size} UEs in {int((res.grid.tier <= c.serving_tiers).sum())}"
                 f" serving beams, reuse {c.frequency_reuse}; published: {c.reference_source or '-'}", fontsize=9)
    fig.tight_layout()
    from .figures import save_figure

    save_figure(fig, path, dpi=120, bbox_inches=None)  # atomic: a figure is complete or absent
    plt.close(fig)
