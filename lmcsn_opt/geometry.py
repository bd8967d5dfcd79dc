"""Geometry between satellites and ground points: geodesy, look angles, slant range, delay,
and the target and interfering satellite sets of a snapshot.

Ground points are on the WGS 84 ellipsoid with the ellipsoid normal as local up.
References: TR 38.811 section 6.6.2 (eq. 6.6-3, slant range on a spherical Earth);
SYSTEM.md, method step 4 (target and interfering satellites).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .constants import EARTH_ECCENTRICITY_SQ, EARTH_EQUATORIAL_RADIUS_M, EARTH_MEAN_RADIUS_M, SPEED_OF_LIGHT_MPS


def geodetic_to_ecef(lat_deg, lon_deg, h_m=0.0) -> tuple[np.ndarray, np.ndarray]:
    """WGS 84 geodetic coordinates to ECEF position and local up (ellipsoid normal) unit vector.
    Shapes [..., 3]. H3 latitudes are treated as geodetic (their sphere-vs-ellipsoid difference,
    < 0.2 deg, is below a res-4 cell size)."""
    lat = np.deg2rad(np.asarray(lat_deg, dtype=float))
    lon = np.deg2rad(np.asarray(lon_deg, dtype=float))
    sl, cl = np.sin(lat), np.cos(lat)
    N = EARTH_EQUATORIAL_RADIUS_M / np.sqrt(1 - EARTH_ECCENTRICITY_SQ * sl**2)
    h = np.asarray(h_m, dtype=float)
    pos = np.stack([(N + h) * cl * np.cos(lon), (N + h) * cl * np.sin(lon), (N * (1 - EARTH_ECCENTRICITY_SQ) + h) * sl],
                   axis=-1)
    up = np.stack([cl * np.cos(lon), cl * np.sin(lon), sl], axis=-1)
    return pos, up


def ecef_to_geodetic_deg(r_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """ECEF [..., 3] to WGS 84 geodetic latitude (deg), longitude (deg), height (m); Bowring's method
    refined by four fixed-point rounds (error < 1 mm up to 80 deg latitude and 2000 km height)."""
    x, y, z = r_m[..., 0], r_m[..., 1], r_m[..., 2]
    a = EARTH_EQUATORIAL_RADIUS_M
    e2 = EARTH_ECCENTRICITY_SQ
    p = np.hypot(x, y)
    lon = np.arctan2(y, x)
    lat = np.arctan2(z, p * (1 - e2))
    for _ in range(4):
        N = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
        h = p * np.cos(lat) + (z + e2 * N * np.sin(lat)) * np.sin(lat) - N
        lat = np.arctan2(z, p * (1 - e2 * N / (N + h)))
    N = a / np.sqrt(1 - e2 * np.sin(lat) ** 2)
    h = p * np.cos(lat) + (z + e2 * N * np.sin(lat)) * np.sin(lat) - N
    return np.rad2deg(lat), np.rad2deg(lon), h



def in_box(lat_deg, lon_deg, box) -> np.ndarray:
    """Boolean mask: points inside a (lat_min, lat_max, lon_min, lon_max) box (degrees)."""
    lat_min, lat_max, lon_min, lon_max = box
    lon = (np.asarray(lon_deg) - lon_min) % 360.0
    lat = np.asarray(lat_deg)
    return (lat >= lat_min) & (lat <= lat_max) & (lon <= (lon_max - lon_min))


def local_frame(up: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """East and north unit vectors [..., 3] at points with local up [..., 3]."""
    z = np.array([0.0, 0.0, 1.0])
    east = np.cross(z, up)
    east /= np.linalg.norm(east, axis=-1, keepdims=True)
    north = np.cross(up, east)
    return east, north


def look_angles(sat_r_m: np.ndarray, pts_m: np.ndarray, up: np.ndarray, azimuth: bool = False):
    """Elevation (rad), slant range (m) and optionally azimuth (rad, from north through east)
    from ground points to satellites.

    sat_r_m [sat, 3], pts_m [point, 3], up [point, 3] -> arrays [sat, point]. Computed with matrix
    products (|s - p|^2 = |s|^2 + |p|^2 - 2 s.p), exact to well below a metre at LEO distances.
    """
    s2 = np.einsum("sk,sk->s", sat_r_m, sat_r_m)
    p2 = np.einsum("pk,pk->p", pts_m, pts_m)
    rng = np.sqrt(np.maximum(s2[:, None] + p2[None, :] - 2.0 * (sat_r_m @ pts_m.T), 0.0))
    p_up = np.einsum("pk,pk->p", pts_m, up)
    sin_el = (sat_r_m @ up.T - p_up[None, :]) / rng
    el = np.arcsin(np.clip(sin_el, -1.0, 1.0))
    if not azimuth:
        return el, rng
    east, north = local_frame(up)
    pe = np.einsum("pk,pk->p", pts_m, east)
    pn = np.einsum("pk,pk->p", pts_m, north)
    az = np.arctan2(sat_r_m @ east.T - pe[None, :], sat_r_m @ north.T - pn[None, :]) % (2 * np.pi)
    return el, rng, az


def slant_range_tr38811_m(altitude_m, elevation_rad, earth_radius_m: float = EARTH_MEAN_RADIUS_M):
    """TR 38.811 eq. 6.6-3: d = sqrt(R^2 sin^2(a) + h^2 + 2 h R) - R sin(a) (spherical Earth)."""
    s = np.sin(elevation_rad)
    R = earth_radius_m
    return np.sqrt(R**2 * s**2 + altitude_m**2 + 2 * altitude_m * R) - R * s


def off_nadir_rad(altitude_m, elevation_rad, earth_radius_m: float = EARTH_MEAN_RADIUS_M):
    """Angle at the satellite between nadir and a ground point seen at elevation (spherical Earth):
    sin(eta) = R cos(el) / (R + h)."""
    return np.arcsin(earth_radius_m * np.cos(elevation_rad) / (earth_radius_m + altitude_m))


def coverage_half_angle_rad(altitude_m, elevation_rad, earth_radius_m: float = EARTH_MEAN_RADIUS_M):
    """Earth-central angle from nadir to the edge of visibility at a minimum elevation."""
    return np.pi / 2 - elevation_rad - off_nadir_rad(altitude_m, elevation_rad, earth_radius_m)


def delay_s(slant_m):
    """One-way propagation delay (s) over a slant range (m)."""
    return np.asarray(slant_m) / SPEED_OF_LIGHT_MPS


@dataclass(frozen=True)
class SatelliteSets:
    """Target and interfering satellites of one snapshot (SYSTEM.md, method step 4)."""

    target: np.ndarray  # [target] satellite ids whose nadir lies in the target area
    interfering: np.ndarray  # [interfering] ids visible (elevation >= mask) from any target cell; includes target
    ring_missing: np.ndarray  # [k] ring neighbours of target satellites that are not interfering satellites
    elevation_rad: np.ndarray  # [interfering, cell] elevation toward each target cell centre
    slant_m: np.ndarray  # [interfering, cell] slant range toward each target cell centre
    azimuth_rad: np.ndarray  # [interfering, cell] azimuth of the satellite seen from each cell (from north, east)

    @property
    def ring_complete(self) -> bool:
        """Whether the full-ring check holds: every ring neighbour of the target satellites is an interfering
        satellite."""
        return self.ring_missing.size == 0


def satellite_sets(r_ecef_m: np.ndarray, cell_pos_m: np.ndarray, cell_up: np.ndarray, box,
                   mask_rad: float, ring_neighbours: int = 6) -> SatelliteSets:
    """Target and interfering sets for satellite positions r_ecef_m [sat, 3] and target cells [cell, 3].

    Interfering = visible above the mask from at least one target cell centre. The full-ring check:
    the ``ring_neighbours`` nearest satellites (3-D distance) of every target satellite must be
    interfering satellites; those that are not are returned in ``ring_missing``.
    """
    rhat = r_ecef_m / np.linalg.norm(r_ecef_m, axis=-1, keepdims=True)
    chat = cell_pos_m / np.linalg.norm(cell_pos_m, axis=-1, keepdims=True)
    centre = chat.mean(axis=0)
    centre /= np.linalg.norm(centre)
    area_radius = np.arccos(np.clip(chat @ centre, -1, 1)).max()
    alt = np.linalg.norm(r_ecef_m, axis=-1).max() - EARTH_MEAN_RADIUS_M
    cap = area_radius + coverage_half_angle_rad(alt, mask_rad) + np.deg2rad(1.0)
    cand = np.flatnonzero(np.arccos(np.clip(rhat @ centre, -1, 1)) <= cap)
    el, rng, az = look_angles(r_ecef_m[cand], cell_pos_m, cell_up, azimuth=True)
    vis = el.max(axis=1) >= mask_rad
    interfering = cand[vis]
    lat, lon, _ = ecef_to_geodetic_deg(r_ecef_m[cand])
    target = cand[in_box(lat, lon, box)]
    if target.size:
        d = np.linalg.norm(r_ecef_m[target][:, None, :] - r_ecef_m[None, :, :], axis=-1)
        k = min(ring_neighbours + 1, r_ecef_m.shape[0])
        nn = np.argsort(d, axis=1)[:, 1:k]
        ring = np.unique(nn)
        missing = np.setdiff1d(ring, interfering)
    else:
        missing = np.zeros(0, dtype=int)
    return SatelliteSets(target=target, interfering=interfering, ring_missing=missing,
                         elevation_rad=el[vis], slant_m=rng[vis], azimuth_rad=az[vis])
