"""Random access with the radio (issue 30 item 3): preamble detection against its closed form and the PRACH
requirement it is anchored to, power ramping, Msg2/Msg4 lost below the downlink SINR, contention-free
handover without collisions, the uplink budget, and a study selecting every option end to end."""

from pathlib import Path

import numpy as np
import pytest

from lmcsn_opt import access, config

ROOT = Path(__file__).resolve().parents[1]


def test_detection_probability_is_the_detectors_closed_form():
    # Monte Carlo of the detector itself: y = sqrt(G snr) + n, n complex Gaussian of unit variance; detected
    # when 2|y|^2 exceeds -2 ln pfa (noise alone exceeds it with probability pfa)
    rng = np.random.default_rng(7)
    g, pfa, n = 50.0, 1e-3, 400_000
    for snr_db in (-20.0, -17.0, -15.0):
        snr = 10 ** (snr_db / 10)
        noise = (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)
        y = np.sqrt(g * snr) + noise
        mc = np.mean(2 * np.abs(y) ** 2 > -2 * np.log(pfa))
        assert access.detection_probability(snr, g, pfa) == pytest.approx(mc, abs=4 * np.sqrt(mc * (1 - mc) / n) + 1e-4)
    false = np.mean(2 * np.abs(noise) ** 2 > -2 * np.log(pfa))
    assert false == pytest.approx(pfa, rel=0.15)  # the threshold's false-alarm rate


@pytest.mark.parametrize("required_db", [-14.2, -11.7, -6.2])
def test_the_detector_meets_the_prach_requirement_at_its_snr(required_db):
    # TS 38.104 / TS 38.181 section 8.4: 99 % detected at the required SNR with 0.1 % false alarms
    g = access.detector_gain(required_db)
    assert access.detection_probability(10 ** (required_db / 10), g) == pytest.approx(0.99, abs=1e-9)
    snr = 10 ** (np.linspace(-30, 0, 61) / 10)
    pd = access.detection_probability(snr, g)
    assert np.all(np.diff(pd) >= 0) and pd[0] < 0.05 and pd[-1] > 0.999999
    assert access.detection_probability(0.0, g) == pytest.approx(access.PFA_REQUIRED)


def test_the_detection_table_is_the_closed_form():
    # what a random access draws against (Radio.heard): the closed form interpolated every 0.01 dB
    rng = np.random.default_rng(5)
    for required_db in (-14.2, -11.7):
        g = access.detector_gain(required_db)
        snr_db = np.r_[rng.uniform(-60, 40, 20_000), access.DETECTION_GRID_DB[::97], required_db]
        got = access.detection_probability_db(snr_db, g)
        assert np.max(np.abs(got - access.detection_probability(10 ** (snr_db / 10), g))) < 2e-6
        assert got[-1] == pytest.approx(0.99, abs=2e-6)
    assert access.detection_probability_db(-80.0, g) == pytest.approx(access.detection_probability(1e-6, g), abs=1e-6)
    assert access.detection_probability_db(60.0, g) == 1.0


def test_power_ramping_raises_each_retransmissions_snr():
    # a target 6 dB under the requirement, 2 dB a step, full power far above: the fourth preamble meets it
    g = access.detector_gain(-11.7)
    radio = access.Radio(snr_max_db=np.full(200_000, 10.0), msg_ok=None, target_snr_db=-17.7, ramping_step_db=2.0,
                         gain=g)
    rng = np.random.default_rng(1)
    ue = np.arange(200_000)
    heard = [radio.heard(ue, np.full(ue.size, a), rng).mean() for a in (1, 2, 3, 4, 5)]
    want = [float(access.detection_probability(10 ** ((-17.7 + 2 * (a - 1)) / 10), g)) for a in (1, 2, 3, 4, 5)]
    assert heard == pytest.approx(want, abs=0.005)
    assert heard[3] == pytest.approx(0.99, abs=0.003)
    capped = access.Radio(snr_max_db=np.full(ue.size, -17.7), msg_ok=None, target_snr_db=-17.7, ramping_step_db=2.0,
                          gain=g)
    assert capped.heard(ue, np.full(ue.size, 5), rng).mean() == pytest.approx(heard[0], abs=0.005)  # P_CMAX caps it


def test_contention_free_access_never_collides():
    # 50 UEs of one cell in one occasion on the 10 handover preambles: contention-based, most collide;
    # contention-free (dedicated preambles), every one succeeds at its first preamble
    p = access.RachParams(n_preambles=10)
    n = 50
    args = (np.zeros(n), np.zeros(n, dtype=int), np.full(n, 8e-3), p)
    cb = access.simulate(*args, np.random.default_rng(3))
    cf = access.simulate(*args, np.random.default_rng(3), contention_free=True)
    assert cb.collisions.sum() > 0
    assert cf.collisions.sum() == 0 and cf.success.all() and (cf.attempts == 1).all()
    # and it ends with the RAR (no Msg3, no Msg4: TS 38.321 section 5.1.4): 2 slots, one round trip, the gNB
    assert cf.latency_s == pytest.approx(np.full(n, 2 * p.slot_s + 8e-3 + p.gnb_processing_s))
    assert float(p.procedure_s(8e-3)) > float(p.contention_free_s(8e-3)) + 8e-3  # a round trip and more longer


def test_lost_messages_and_undetected_preambles_fail_the_procedure():
    p = access.RachParams(max_transmissions=4)
    n = 1000
    args = (np.linspace(0, 10, n), np.arange(n), np.full(n, 8e-3), p)  # one UE per cell: no collisions
    lost = access.Radio(snr_max_db=None, msg_ok=np.arange(n) % 2 == 0)
    r = access.simulate(*args, np.random.default_rng(0), radio=lost)
    assert np.array_equal(r.success, np.arange(n) % 2 == 0)  # a UE whose RAR cannot decode never gets through
    assert (r.attempts[~r.success] == 4).all() and r.collisions.sum() == 0
    g = access.detector_gain(-11.7)
    deaf = access.Radio(snr_max_db=np.full(n, -40.0), msg_ok=None, target_snr_db=-40.0, gain=g)
    assert access.simulate(*args, np.random.default_rng(0), radio=deaf).success.mean() < 0.01
    loud = access.Radio(snr_max_db=np.full(n, 10.0), msg_ok=None, target_snr_db=10.0, gain=g)
    assert access.simulate(*args, np.random.default_rng(0), radio=loud).success.all()


def test_the_uplink_budget_of_a_preamble():
    # TR 38.821 eq. 6.1.3.1-1 for the uplink: SNR = P - PL + G/T - k - 10 log10(B): 23 dBm, 160 dB, 1.1 dB/K,
    # 1.08 MHz -> -7 - 160 + 1.1 + 228.6 - 60.33 = 2.37 dB
    cfg = config.parse_study('[access]\npreamble_detection = "snr"\nmessage_decoding = "always"\n').scenario()
    radio = access.access_radio(cfg, np.array([1e-16]), np.array([1.0]))
    k = 10 * np.log10(1.380649e-23)  # -228.6 dBW/K/Hz
    assert radio.snr_max_db[0] == pytest.approx(-7.0 - 160.0 + 1.1 - k - 10 * np.log10(1.08e6), abs=1e-9)
    # the open-loop target (-100 dBm at the 30 dBi connector, noise k T B with T = 30 - 1.1 dB(K)): 9.4 dB
    assert radio.target_snr_db == pytest.approx(-100.0 - (k + 30 + 28.9 + 10 * np.log10(1.08e6)), abs=1e-9)
    assert radio.msg_ok is None
    cfg = config.parse_study('[access]\npreamble_detection = "always"\nmessage_decoding = "sinr"\n').scenario()
    radio = access.access_radio(cfg, np.array([1e-16, 1e-16]), 10 ** (np.array([-7.0, -6.9]) / 10))
    assert radio.snr_max_db is None and radio.msg_ok.tolist() == [False, True]  # CQI 1's point: -6.936 dB
    off = '[access]\npreamble_detection = "always"\nmessage_decoding = "always"\n'
    assert access.access_radio(config.parse_study(off).scenario(), np.ones(1), np.ones(1)) is None


def test_a_study_selects_the_access_options_end_to_end(tmp_path):
    import csv

    from lmcsn_opt.study_run import run_study

    text = (ROOT / "tests" / "small_paper.toml").read_text()
    succ = {}
    for name, extra in (("default", 'preamble_detection = "always"\nmessage_decoding = "always"\n'),
                        ("radio", 'preamble_detection = "snr"\nmessage_decoding = "sinr"\n'
                                  'handover_access = "contention_free"\n')):
        study = tmp_path / f"{name}.toml"
        study.write_text(text.replace("[access]\n", "[access]\n" + extra, 1) if "[access]\n" in text
                         else text + "\n[access]\n" + extra)
        run = run_study(study, scenario="ue300", schemes=["round_robin"], snapshots=2, out=tmp_path / name,
                        open_tables=False, figures=False)
        rows = {(r["scheme"], r["kpi"]): r for r in csv.DictReader(open(run / "kpis.csv"))}
        succ[name] = float(rows[("nearest", "access_success_probability")]["mean"])
    assert 0 < succ["radio"] <= 1 and succ["default"] > 0.9
    assert succ["radio"] != succ["default"]
