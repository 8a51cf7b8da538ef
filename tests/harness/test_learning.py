"""Learning in flight: the skill gate, the motors' lag identified from
telemetry, the daemon's cold start against a real flowsim, and the demo's
held-out evaluation with a scene change."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from companion.feedforward import GATE_LOWPASS_TAU_S, Feedforward, SkillGate
from companion.identify import identify_motor_tau
from harness.sitl import FlowsimProcess
from flightcore.dataset import read
from flightcore.residual import motor_lag_step
from flightcore.constants import G_M_S2


def _residual(n, rng):
    t = np.arange(n) * 0.01
    return 1.0 + 0.6 * np.sin(2 * np.pi * 0.2 * t) + 0.3 * rng.normal(size=n)


def test_the_skill_gate_stops_a_readout_worse_than_the_mean_and_keeps_a_good_one():
    rng = np.random.default_rng(0)
    y = _residual(6000, rng)
    clean = y - 0.3 * rng.normal(size=len(y))  # what a good readout predicts: the flow, not the noise
    # a constant bias is scored out (PX4's integrators absorb it; the flight takes the
    # prediction's slow mean out of what it flies); a wrong shape is not
    noise = 1.0 + 0.6 * rng.normal(size=len(y))
    for lowpass_tau_s in (0.0, GATE_LOWPASS_TAU_S):  # unfiltered, and the default
        for name, pred, want_open in (("good", clean, True), ("mirror", 2.0 - clean, False),
                                      ("offset", clean + 1.5, True), ("noise", noise, False)):
            g = SkillGate(lowpass_tau_s=lowpass_tau_s)
            opened, flown = [], []
            for yy, pp in zip(y, pred):
                opened.append(g.update(yy, pp))
                flown.append(g.gain * (pp - g.pred_mean_N) if opened[-1] else 0.0)
            after = np.array(opened[1500:])  # past the warm-up (5 s) and the error averages (10 s)
            if name == "noise" and lowpass_tau_s > 0:
                # scored in the slow band, white noise ties with the mean there: the gate
                # opens on some ticks, and the gain keeps what flies well under the prediction
                rms = np.sqrt(np.mean(np.square(flown[1500:])))
                assert after.mean() < 0.35 and rms < 0.5 * np.std(pred), (after.mean(), rms)
                continue
            assert after.all() if want_open else not after.any(), (lowpass_tau_s, name, after.mean(), g.skill)
    g = SkillGate()
    assert not g.open and math.isnan(g.skill)  # a readout earns the feedforward on this flight first
    g.update(math.nan, 1.0)  # unknown values change nothing
    assert g.n == 0


def test_the_gate_scores_the_slow_part_that_moves_the_vehicle_not_the_accelerometer_s_noise():
    # a slow flow (0.15 N at 0.2 Hz) under an accelerometer's white noise (0.5 N),
    # and a readout that follows the flow with a jitter of its own (0.3 N white):
    # broadband it loses to the mean (0.09 + 0.25 against 0.011 + 0.25 N^2), in the
    # slow band where the vehicle's altitude is made it wins; the wrong shape still loses
    rng = np.random.default_rng(5)
    n = 6000
    flow = 1.0 + 0.15 * np.sin(2 * np.pi * 0.2 * np.arange(n) * 0.01)
    y = flow + 0.5 * rng.normal(size=n)
    follows = flow + 0.3 * rng.normal(size=n)
    lp = GATE_LOWPASS_TAU_S  # the default
    for lowpass_tau_s, name, pred, want_open in ((0.0, "follows", follows, False), (lp, "follows", follows, True),
                                                 (lp, "mirror", 2.0 - follows, False),
                                                 (lp, "noise", 1.0 + 0.3 * rng.normal(size=n), False)):
        g = SkillGate(lowpass_tau_s=lowpass_tau_s)
        after = np.array([g.update(yy, pp) for yy, pp in zip(y, pred)][2000:])
        assert after.mean() > 0.95 if want_open else after.mean() < 0.05, (lowpass_tau_s, name, after.mean())
    with pytest.raises(ValueError):
        SkillGate(lowpass_tau_s=-0.1)


def test_the_gate_sends_less_of_a_readout_that_over_predicts_and_all_of_a_good_one():
    rng = np.random.default_rng(2)
    y = _residual(3000, rng)
    clean = y - 0.3 * rng.normal(size=len(y))
    for name, pred, lo, hi in (("good", clean, 0.9, 1.0), ("twice", 2.0 * clean, 0.45, 0.55),
                               ("mirror", -clean, 0.0, 0.0), ("half", 0.5 * clean, 1.0, 1.0)):
        g = SkillGate()
        gains = np.array([(g.update(yy, pp), g.gain)[1] for yy, pp in zip(y, pred)])[100:]
        # never more than predicted: a readout that under-predicts keeps gain 1, not 2
        assert lo <= np.median(gains) <= hi and gains.max() <= 1.0 and gains.min() >= 0.0, (name, np.median(gains))
    g = SkillGate()
    for yy in y[:50]:
        g.update(yy, 3.0 * yy)
    assert g.gain < 0.4  # a few tenths of a second of over-prediction are enough
    g.update(math.nan, 1.0), g.update(1.0, math.inf)
    assert math.isfinite(g.gain)
    off = SkillGate(gain_tau_s=0.0)
    for yy in y[:50]:
        off.update(yy, 3.0 * yy)
    assert off.gain == 1.0
    with pytest.raises(ValueError):
        SkillGate(gain_tau_s=-1.0)


def test_the_gate_keeps_the_slow_mean_of_the_prediction_that_the_flight_does_not_fly():
    g = SkillGate()
    for _ in range(6000):  # 60 s of a constant 2 N prediction
        g.update(1.0, 2.0)
    # from zero, with a 60 s time constant: the first minute flies most of the mean
    assert g.pred_mean_N == pytest.approx(2.0 * (1.0 - math.exp(-1.0)), rel=1e-3)
    for _ in range(54000):  # 10 time constants in all
        g.update(1.0, 2.0)
    assert g.pred_mean_N == pytest.approx(2.0, rel=1e-3)  # then a steady prediction flies nothing
    off = SkillGate(highpass_tau_s=0.0)
    for _ in range(600):
        off.update(1.0, 2.0)
    assert off.pred_mean_N == 0.0
    with pytest.raises(ValueError):
        SkillGate(highpass_tau_s=-1.0)


def test_the_gate_opens_after_its_warm_up_and_a_shut_gate_fades_the_feedforward_out():
    t = np.arange(2000) * 0.01
    y = 1.0 + np.sin(2 * np.pi * 0.5 * t)
    g = SkillGate()
    opened = np.array([g.update(yy, yy) for yy in y])
    assert not opened[:499].any() and opened[500:].all()
    ff = Feedforward(mass_kg=3.0)
    for _ in range(10):
        ff.update(-0.75, 0.01)  # 0.25 m/s^2 up
    assert ff.acc_up_m_s2 == pytest.approx(0.25)
    out = [ff.fade(0.01, 1.0) for _ in range(100)]
    assert out[-1] == pytest.approx(0.25 * 0.99 ** 100) and all(np.diff(out) < 0)  # e^-1 after 1 s, no step
    ff.update(-0.75, 1.0)
    assert ff.fade(0.01, 0.0) == 0.0  # 0: at the rate limit (100 m/s^3: 0.25 m/s^2 within a tick)


def test_the_motor_lag_is_identified_from_thrust_and_accelerometer_alone():
    rng = np.random.default_rng(1)
    n, tau, m = 6000, 0.03, 3.3
    # a thrust command that moves (a controller tracking a random walk) around hover
    cmd = m * G_M_S2 + np.cumsum(rng.normal(scale=0.8, size=n)) * 0.05 + 3.0 * rng.normal(size=n)
    now, felt = cmd[0], np.empty(n)
    for i, c in enumerate(cmd):
        felt[i], now = motor_lag_step(c, now, tau, 0.01)
    az = (felt + _residual(n, rng)) / m - G_M_S2 + 0.02 * rng.normal(size=n)
    fit = identify_motor_tau(cmd, az, m)
    assert fit.identified and abs(fit.tau_s - tau) <= 0.005, fit.as_dict()
    # a command that never moves says nothing about the lag: the paper's target
    flat = identify_motor_tau(np.full(n, m * G_M_S2), (m * G_M_S2 + _residual(n, rng)) / m - G_M_S2, m)
    assert not flat.identified and flat.tau_s == 0.0
    assert not identify_motor_tau(cmd[:100], az[:100], m).identified  # too short


def test_the_default_daemon_starts_unfitted_and_learns_its_readout_in_flight(tmp_path):
    """The config sample's defaults (predictor prc, no model, refit on),
    only the link, the take-off and the band set: a readout is fitted,
    validated and swapped in during a short flight, and the log says so."""
    fs = FlowsimProcess("confined", lockstep=False, speed=2.0, seed=5, stderr_path=tmp_path / "fs.stderr")
    logs, state = tmp_path / "logs", tmp_path / "state"
    cfg = tmp_path / "companion.toml"
    cfg.write_text(f"""
[link]
endpoint = "{fs.endpoint}"
[flight]
auto_arm = true
[trajectory]
name = "random"
band_min_m = 0.3
band_max_m = 1.8
[logging]
log_dir = "{logs}"
state_dir = "{state}"
""")
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    with fs:
        p = subprocess.Popen([sys.executable, "-m", "companion", "-v", "daemon", "--config", str(cfg)],
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, text=True)
        try:
            deadline = time.monotonic() + 120
            accepted = []
            while time.monotonic() < deadline and not accepted:
                time.sleep(0.5)
                for f in logs.glob("*.refits.jsonl"):
                    accepted = [e for e in map(json.loads, f.read_text().splitlines()) if e["outcome"] == "ACCEPTED"]
            assert accepted, "no refit accepted within 120 s"
            time.sleep(3.0)  # fly a little on the new readout
            p.send_signal(signal.SIGTERM)
            out, err = p.communicate(timeout=60)
        finally:
            if p.poll() is None:
                p.kill()
    assert p.returncode == 0, err[-2000:]
    assert "cold start: no readout" in err and "accepted" in err
    first = accepted[0]
    assert first["version"] == 1 and first["n_train"] >= 200 and first["rmse_new_N"] < 1.0
    assert (state / "readout.npz").exists()  # persisted: the next start begins from it
    ds = read(next(logs.glob("companion-*[0-9].csv")))
    version = np.asarray(ds["readout_version"])
    ff = np.asarray(ds["ff_acc_up_m_s2"])
    assert np.all(ff[version == 0] == 0.0), "feedforward before any readout"
    assert np.any(version >= 1) and np.all(np.diff(version) >= 0)  # swapped in, one version after another
    # (whether it feeds forward is the skill gate's call, after 10 s of scoring on this flight)


@pytest.mark.slow
def test_the_demo_trains_and_tests_on_different_flights_and_takes_a_scene_change(tmp_path):
    from harness.demo import run_demo

    r = run_demo("ground", 40.0, "prc", seed=3, out_dir=tmp_path, quiet=True, scene_change=(35.0, "confined"),
                 offset_tracker=False)
    assert (r["train_trajectory"], r["test_trajectory"]) == ("random", "multisine")
    assert r["per_tick_tracker"] and not r["offset_tracker"]
    assert r["train_seed"] != r["test_seed"] == 3
    assert r["motor_lag"]["identified"] and 0.0 < r["motor_lag"]["motor_tau_s"] <= 0.06
    sc = r["scene_change"]
    for key in ("change_t_s", "first_accepted_refit_after_change_s", "recovery_s", "rmse_before_change_m",
                "rmse_after_change_m"):
        assert key in sc
    after = [e for e in r["refits"] if e["t_s"] >= sc["change_t_s"]]
    assert any(e["outcome"] == "ACCEPTED" for e in after), after
    assert r["rmse_ff_m"] < r["rmse_no_ff_m"]
    # when the feedforward went out is what the flight's dataset says
    ff_rows = read(r["ff"]["dataset"])
    on = (np.asarray(ff_rows["tracking"]) == 1) & (np.asarray(ff_rows["ff_gate_open"]) == 1)
    assert r["feedforward_on_fraction"] == pytest.approx(on.sum() / (np.asarray(ff_rows["tracking"]) == 1).sum())
    assert r["first_feedforward_after_tracking_s"] == pytest.approx(
        np.asarray(ff_rows["t_s"])[on][0] - r["ff"]["tracking_start_t_s"])
    # the training flight's trajectory is not the test's
    train, test = read(r["train"]["dataset"]), read(r["ff"]["dataset"])
    trk_a, trk_b = np.asarray(train["tracking"]) == 1, np.asarray(test["tracking"]) == 1
    za, zb = np.asarray(train["z_ref_up_m"])[trk_a], np.asarray(test["z_ref_up_m"])[trk_b]
    k = min(len(za), len(zb))
    assert np.max(np.abs(za[:k] - zb[:k])) > 0.2


def test_the_demo_says_when_the_feedforward_went_out_along_the_trajectory():
    from harness.demo import feedforward_timing

    t = np.arange(0.0, 10.0, 0.01)
    cols = {"t_s": t, "tracking": (t >= 2.0).astype(float), "ff_gate_open": ((t >= 1.0) & (t < 7.0)).astype(float)}
    r = feedforward_timing(cols, 2.0)
    assert r["first_feedforward_after_tracking_s"] == pytest.approx(0.0)  # open before the trajectory: from its start
    assert r["feedforward_on_fraction"] == pytest.approx(5.0 / 8.0)
    cols["ff_gate_open"] = (t >= 6.5).astype(float)
    assert feedforward_timing(cols, 2.0)["first_feedforward_after_tracking_s"] == pytest.approx(4.5)
    cols["ff_gate_open"] = np.zeros_like(t)
    assert feedforward_timing(cols, 2.0) == {"first_feedforward_after_tracking_s": None, "feedforward_on_fraction": 0.0}


def test_a_readout_worse_than_the_mean_stops_feeding_forward(tmp_path):
    """A readout that predicts a residual of 3 N that is not there: once the
    gate has seen 10 s of it, the flight sends no feedforward, and the flight
    is no worse for the readout than without it."""
    from harness.demo import fly_once
    from companion.predictors import cold_start_scaling
    from reservoir import PRCPredictor, Ridge

    pred = PRCPredictor()
    cold_start_scaling(pred, 3.3, (0.15, 2.0))
    rng = np.random.default_rng(0)
    X = rng.normal(size=(100, pred.reservoir.n_features))
    pred.set_readout(Ridge(alpha=1e9).fit(X, 3.0 + 0.01 * rng.normal(size=100)))  # ~3 N whatever the flow
    r = fly_once("confined", 20.0, pred, True, tmp_path, "bad", 4, "multisine")
    ds = read(r["dataset"])
    trk = np.asarray(ds["tracking"]) == 1
    gate = np.asarray(ds["ff_gate_open"])[trk]
    ff = np.asarray(ds["ff_acc_up_m_s2"])[trk]
    assert np.all(np.asarray(ds["prediction_N"])[trk] > 2.5)  # it kept predicting its 3 N
    assert gate.mean() < 0.1 and np.all(ff[-1500:] == 0.0), (gate.mean(), np.abs(ff).max())
    assert r["link"]["ff_gate_closed_ticks"] > 1000
    base = fly_once("confined", 20.0, make_predictor_none(), False, tmp_path, "none", 4, "multisine")
    assert r["rmse_m"] <= 1.1 * base["rmse_m"], (r["rmse_m"], base["rmse_m"])


def make_predictor_none():
    from companion.predictors import make_predictor

    return make_predictor("none")
