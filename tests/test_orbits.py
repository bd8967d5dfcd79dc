"""Walker generators and propagators against closed forms, SGP4 and skyfield."""

import datetime as dt

import numpy as np
import pytest

from lmcsn_opt import orbits
from lmcsn_opt.constants import EARTH_EQUATORIAL_RADIUS_M, EARTH_MU_M3_PER_S2

EPOCH = dt.datetime(2025, 1, 1, tzinfo=dt.timezone.utc)


def _wrap_deg(x):
    return (np.asarray(x) + 180.0) % 360.0 - 180.0


@pytest.mark.parametrize("spread, planes, spp, f", [(360.0, 60, 30, 1), (180.0, 6, 11, 0), (360.0, 5, 4, 3)])
def test_walker_invariants(spread, planes, spp, f):
    # Walker i:T/P/F: plane RAANs spaced spread/P; in-plane spacing 360/S; satellite s of plane p+1 leads
    # satellite s of plane p by F*360/T in argument of latitude (Walker, JBIS 1984)
    el = orbits.walker(planes, spp, f, 55.0, 508.0, raan_spread_deg=spread)
    T = planes * spp
    assert el.n_sats == T
    raan = np.rad2deg(el.raan_rad).reshape(planes, spp)
    u = np.rad2deg(el.mean_anomaly_rad).reshape(planes, spp)
    assert np.allclose(raan, raan[:, :1])
    assert np.allclose(_wrap_deg(np.diff(raan[:, 0])), spread / planes)
    if spp > 1:
        assert np.allclose(_wrap_deg(np.diff(u, axis=1)), _wrap_deg(360.0 / spp))
    if planes > 1:
        assert np.allclose(_wrap_deg(u[1:, 0] - u[:-1, 0]), _wrap_deg(f * 360.0 / T))
    assert np.allclose(el.a_m, EARTH_EQUATORIAL_RADIUS_M + 508e3)
    assert np.allclose(el.inc_rad, np.deg2rad(55.0))


def test_kepler_radius_constant_and_period_closes():
    # circular two-body orbit: |r| = a at all times; after one period T = 2 pi sqrt(a^3/mu) the inertial
    # (TEME) position returns to its start
    el = orbits.walker(3, 4, 1, 55.0, 508.0)
    a = el.a_m[0]
    period = 2 * np.pi * np.sqrt(a**3 / EARTH_MU_M3_PER_S2)
    pos, vel = orbits._kepler_like(el, np.array([0.0, 1234.5, period]), with_j2=False)
    assert np.allclose(np.linalg.norm(pos, axis=-1), a, rtol=1e-12)
    assert np.allclose(pos[2], pos[0], atol=1e-3)
    # circular speed sqrt(mu/a)
    assert np.allclose(np.linalg.norm(vel, axis=-1), np.sqrt(EARTH_MU_M3_PER_S2 / a), rtol=1e-12)


def test_j2_secular_rates_match_sgp4_internal_rates():
    # SGP4 (Vallado et al. 2006) computes the secular J2 rates of node, perigee and mean anomaly in
    # sgp4init (nodedot, argpdot, mdot, rad/min); its extra J4 term changes them by < 0.5 %
    el = orbits.walker(1, 1, 0, 55.0, 508.0)
    sat = orbits.sgp4_satrecs(el, EPOCH)[0]
    raan_dot, argp_dot, m_dot = (x[0] * 60.0 for x in orbits.j2_rates(el))
    assert raan_dot == pytest.approx(sat.nodedot, rel=5e-3)
    assert argp_dot == pytest.approx(sat.argpdot, rel=1e-2)
    assert m_dot == pytest.approx(sat.mdot, rel=1e-4)
    # nodal regression about -4.4 deg/day for 508 km, 55 deg
    assert np.degrees(raan_dot) * 1440 == pytest.approx(-4.37, abs=0.05)


@pytest.fixture(scope="module")
def ephems():
    el = orbits.walker(60, 30, 1, 55.0, 508.0)
    t = np.arange(0.0, 6001.0, 60.0)
    return el, t, {m: orbits.propagate(el, EPOCH, t, m) for m in orbits.PROPAGATORS}


def test_shapes_all_sats_all_times(ephems):
    el, t, e = ephems
    for m, eph in e.items():
        assert eph.r_ecef_m.shape == (t.size, 1800, 3)
        assert np.allclose(np.linalg.norm(eph.along_track_ecef, axis=-1), 1.0)


def test_sgp4_propagator_equals_skyfield_earthsatellite(ephems):
    # skyfield EarthSatellite on the same Satrec, GCRS -> ITRS through skyfield's own frames: the
    # reference. Agreement to 1 m (the two TEME->ITRS paths differ only by rounding).
    from skyfield.api import EarthSatellite
    from skyfield.framelib import itrs

    el, t, e = ephems
    recs = orbits.sgp4_satrecs(el, EPOCH)
    ts = orbits._timescale()
    tt = orbits.skyfield_times(EPOCH, t)
    for i in (0, 617, 1799):
        ref = EarthSatellite.from_satrec(recs[i], ts).at(tt).frame_xyz(itrs).m.T
        assert np.max(np.linalg.norm(ref - e["sgp4"].r_ecef_m[:, i], axis=-1)) < 1.0


def test_j2_and_kepler_against_sgp4_over_6000_s(ephems):
    # Tolerances: SGP4 reads the elements as Brouwer mean elements and adds J2 short-period terms of
    # amplitude ~ 1.5 J2 (R/a)^2 a ~ 10 km at 508 km; our secular J2 has none, so j2 stays within 15 km
    # (no secular growth). Two-body motion also misses the perigee/anomaly drift, ~3 km per 1000 s at
    # 55 deg, so kepler stays within 40 km over 6000 s and is worse than j2 at the end.
    el, t, e = ephems
    err = {m: np.linalg.norm(e[m].r_ecef_m - e["sgp4"].r_ecef_m, axis=-1) for m in ("kepler", "j2")}
    assert err["j2"].max() < 15e3
    assert err["kepler"].max() < 40e3
    assert np.median(err["j2"][-1]) < np.median(err["kepler"][-1])
    # j2 does not drift: error at the end comparable to the error at the start
    assert np.median(err["j2"][-1]) < 1.5 * np.median(err["j2"][0]) + 2e3


def test_ecef_rotation_uses_sidereal_rate(ephems):
    # a point fixed in TEME rotates westward in ECEF at the sidereal rate 7.2921e-5 rad/s
    el, t, e = ephems
    th = orbits.gmst_rad(EPOCH, np.array([0.0, 3600.0]))
    rate = ((th[1] - th[0]) % (2 * np.pi)) / 3600.0
    assert rate == pytest.approx(7.292115e-5, rel=1e-6)


def test_unknown_propagator():
    with pytest.raises(ValueError, match="unknown propagator"):
        orbits.propagate(orbits.walker(1, 1, 0, 50, 500), EPOCH, [0.0], "numerical")
