"""Geometry: geodesy, look angles, slant range and delay, target/interfering sets."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lmcsn_opt import geometry
from lmcsn_opt.constants import EARTH_MEAN_RADIUS_M, SPEED_OF_LIGHT_MPS


def _sat_at_elevation(h_m, el_rad, R=EARTH_MEAN_RADIUS_M):
    """Ground point at (R, 0, 0) with up = x; satellite at altitude h seen at elevation el in the x-y plane."""
    eta = geometry.off_nadir_rad(h_m, el_rad, R)
    gamma = np.pi / 2 - el_rad - eta  # Earth-central angle
    r = R + h_m
    return np.array([[r * np.cos(gamma), r * np.sin(gamma), 0.0]]), np.array([[R, 0.0, 0.0]]), np.array([[1.0, 0, 0]])


@pytest.mark.parametrize("el_deg", [10.0, 30.0, 55.0, 90.0])
def test_look_angles_reproduce_tr38811_slant_range(el_deg):
    # TR 38.811 eq. 6.6-3 (spherical Earth): the vector geometry must give the same range and elevation
    h = 600e3
    sat, pt, up = _sat_at_elevation(h, np.deg2rad(el_deg))
    el, d = geometry.look_angles(sat, pt, up)
    assert np.degrees(el[0, 0]) == pytest.approx(el_deg, abs=1e-6)
    assert d[0, 0] == pytest.approx(geometry.slant_range_tr38811_m(h, np.deg2rad(el_deg)), abs=1e-3)
    if el_deg == 30.0:
        assert d[0, 0] / 1e3 == pytest.approx(1075.1, abs=0.1)  # TR 38.821 Table 6.1.3.3-1


def test_delay_is_range_over_c():
    # one-way delay of 1075.1 km: 3.586 ms
    assert geometry.delay_s(1075.1e3) == pytest.approx(1075.1e3 / SPEED_OF_LIGHT_MPS)
    assert geometry.delay_s(1075.1e3) * 1e3 == pytest.approx(3.586, abs=1e-3)


def test_azimuth_north_and_east():
    pos, up = geometry.geodetic_to_ecef(30.0, 100.0)
    north_pt, _ = geometry.geodetic_to_ecef(35.0, 100.0, 500e3)
    east_pt, _ = geometry.geodetic_to_ecef(30.0, 105.0, 500e3)
    _, _, az = geometry.look_angles(np.stack([north_pt, east_pt]), pos[None], up[None], azimuth=True)
    assert np.degrees(az[0, 0]) == pytest.approx(0.0, abs=1e-6) or np.degrees(az[0, 0]) == pytest.approx(360.0)
    assert np.degrees(az[1, 0]) == pytest.approx(90.0, abs=2.0)  # great-circle bearing ~ 88.7 deg


@settings(max_examples=100, deadline=None)
@given(st.floats(-80, 80), st.floats(-180, 180), st.floats(0, 2e6))
def test_geodetic_roundtrip(lat, lon, h):
    pos, up = geometry.geodetic_to_ecef(lat, lon, h)
    lat2, lon2, h2 = geometry.ecef_to_geodetic_deg(pos[None])
    assert lat2[0] == pytest.approx(lat, abs=1e-7)
    assert (lon2[0] - lon + 180) % 360 - 180 == pytest.approx(0.0, abs=1e-7)
    assert h2[0] == pytest.approx(h, abs=1e-3)
    assert np.linalg.norm(up) == pytest.approx(1.0)


def test_zenith_satellite_has_elevation_90():
    pos, up = geometry.geodetic_to_ecef(40.0, 100.0)
    sat, _ = geometry.geodetic_to_ecef(40.0, 100.0, 508e3)
    el, d = geometry.look_angles(sat[None], pos[None], up[None])
    assert np.degrees(el[0, 0]) == pytest.approx(90.0, abs=1e-4)
    assert d[0, 0] == pytest.approx(508e3, abs=1e-3)


def test_coverage_half_angle_508km_10deg():
    # lambda = arccos(R cos(el) / (R + h)) - el = 14.2 deg for 508 km and a 10 deg mask
    lam = geometry.coverage_half_angle_rad(508e3, np.deg2rad(10.0))
    R = EARTH_MEAN_RADIUS_M
    ref = np.arccos(R * np.cos(np.deg2rad(10)) / (R + 508e3)) - np.deg2rad(10)
    assert lam == pytest.approx(ref, abs=1e-12)
    assert np.degrees(lam) == pytest.approx(14.2, abs=0.05)


def test_satellite_sets_on_an_equatorial_toy():
    # five satellites on the equator at 508 km, longitudes 0, 5, 10, 20 and 40 deg; one target cell at
    # (0, 0) and one at (0, 2). Target: nadir in the box lon -1..3 -> the satellite at 0 only.
    # Visible above 10 deg (coverage half-angle 14.2 deg) from some cell: 0, 5, 10 (from lon 2: 18 deg
    # away for the one at 20 -> not visible); ring of nearest 2 neighbours of satellite 0: 5 and 10 deg.
    lons = np.array([0.0, 5.0, 10.0, 20.0, 40.0])
    sats, _ = geometry.geodetic_to_ecef(np.zeros(5), lons, 508e3)
    pts, up = geometry.geodetic_to_ecef(np.zeros(2), np.array([0.0, 2.0]))
    s = geometry.satellite_sets(sats, pts, up, (-1.0, 1.0, -1.0, 3.0), np.deg2rad(10.0), ring_neighbours=2)
    assert s.target.tolist() == [0]
    assert s.interfering.tolist() == [0, 1, 2]
    assert s.ring_complete
    s3 = geometry.satellite_sets(sats, pts, up, (-1.0, 1.0, -1.0, 3.0), np.deg2rad(10.0), ring_neighbours=3)
    assert s3.ring_missing.tolist() == [3]  # the 20 deg satellite is a ring neighbour but not visible
    assert s.elevation_rad.shape == (3, 2)


def test_satellite_sets_azimuth_east_and_west():
    # on the equatorial toy a satellite east of the cell is seen at azimuth 90 deg, west at 270 deg
    sats, _ = geometry.geodetic_to_ecef(np.zeros(2), np.array([5.0, -5.0]), 508e3)
    pts, up = geometry.geodetic_to_ecef(np.zeros(1), np.zeros(1))
    s = geometry.satellite_sets(sats, pts, up, (-1.0, 1.0, -1.0, 1.0), np.deg2rad(10.0), ring_neighbours=1)
    assert np.degrees(s.azimuth_rad[:, 0]) == pytest.approx([90.0, 270.0], abs=1e-6)
