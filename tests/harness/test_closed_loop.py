"""The feedforward channel end to end: flowsim + companion over UDP, lockstep."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from companion.flight import PHASE_CODES, Flight, FlightConfig, Phase
from companion.link import VehicleLink
from harness.metrics import merge_truth
from companion.predictors import make_predictor
from harness.oracle import OraclePredictor
from harness.sitl import FlowsimProcess
from companion.trajectory import band_above_home, make_trajectory
from flightcore.dataset import read


@pytest.mark.slow
def test_demo_oracle_feedforward_cuts_confined_rmse_by_80_percent(tmp_path):
    """`prc-sitl demo --predictor oracle --json`: the oracle (flowsim's true
    residual) proves the channel, its sign and its timing."""
    out = subprocess.run(
        [sys.executable, "-m", "harness", "demo", "--predictor", "oracle", "--duration", "30",
         "--out", str(tmp_path), "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    r = json.loads(out.stdout)
    assert r["rmse_no_ff_m"] > 0.01, "the confined scene should disturb the tracking"
    assert r["rmse_ff_m"] <= 0.2 * r["rmse_no_ff_m"], r
    assert r["max_error_ff_m"] < r["max_error_no_ff_m"]
    # the datasets are readable without the project's code
    data = np.genfromtxt(r["ff"]["dataset"], delimiter=",", names=True)
    assert {"t_s", "z_up_m", "vz_up_m_s", "thrust_up_N", "residual_N", "prediction_N"} <= set(data.dtype.names)


def _fly(tmp_path, label, duration_s=4.0, predictor="none", seed=3):
    fs = FlowsimProcess("confined", lockstep=True, speed=0.0, seed=seed, log_dir=tmp_path / f"fs-{label}",
                        stderr_path=tmp_path / f"fs-{label}.stderr")
    lo, hi = band_above_home("confined")
    traj = make_trajectory("multisine", lo, hi, duration_s)
    with fs:
        link = VehicleLink(fs.endpoint)
        pred = OraclePredictor(fs.ports.truth) if predictor == "oracle" else make_predictor(predictor)
        try:
            res = Flight(link, traj, pred, FlightConfig(feedforward=predictor != "none"),
                         dataset_path=tmp_path / f"{label}.csv").run(timeout_s=240)
        finally:
            link.close()
    return res, fs


def test_lockstep_flights_are_deterministic(tmp_path):
    a, fa = _fly(tmp_path, "a")
    b, fb = _fly(tmp_path, "b")
    assert a.phase is Phase.DONE and b.phase is Phase.DONE, (a.reason, b.reason)
    for col in ("z_up_m", "vz_up_m_s", "thrust_up_N", "residual_N"):
        x, y = a.columns[col], b.columns[col]
        assert len(x) == len(y)
        np.testing.assert_array_equal(np.nan_to_num(x, nan=-999), np.nan_to_num(y, nan=-999), err_msg=col)
    # flowsim logged the true residual for the same ticks
    ta, tb = read(fa.log_file()), read(fb.log_file())
    np.testing.assert_array_equal(ta["residual_true_N"], tb["residual_true_N"])
    assert np.nanstd(ta["residual_true_N"]) > 0.1


def test_offboard_sequence_and_timing(tmp_path):
    """Setpoints stream before OFFBOARD; the feedforward acts one tick later
    and with the right sign (NED z down): the oracle's prediction of an
    upward residual makes PX4's thrust go down."""
    res, fs = _fly(tmp_path, "oracle", duration_s=6.0, predictor="oracle")
    assert res.phase is Phase.DONE, res.reason
    c = res.columns
    phases = c["phase"]
    # streaming (1) precedes switching (2), arming (3), climbing (4)
    first = {p: int(np.argmax(phases == p)) for p in (1, 2, 3, 4)}
    assert first[1] < first[2] < first[3] < first[4]
    assert (first[2] - first[1]) >= 99  # >= 1 s of setpoints before asking for OFFBOARD
    m = c["tracking"] == 1
    pred, ff = c["prediction_N"][m], c["ff_acc_up_m_s2"][m]
    ok = np.isfinite(pred) & (np.abs(pred) > 0.5)
    assert ok.sum() > 50
    # a_ff = -prediction / m, up to the rate limit
    np.testing.assert_allclose(ff[ok], -pred[ok] / 3.3, atol=0.15)
    # the oracle's prediction at tick k is the residual flowsim applies over [t_k, t_k+1], matched on vehicle time
    truth = read(fs.log_file())
    cols = {"t_s": c["t_s"][m]}
    merge_truth(cols, truth["t_s"], truth["residual_true_N"])
    both = np.isfinite(pred) & np.isfinite(cols["residual_true_N"])
    assert both.sum() > 0.9 * m.sum()
    np.testing.assert_allclose(pred[both], cols["residual_true_N"][both], atol=1e-3)


def test_dataset_rotation_and_disk_floor(tmp_path, monkeypatch):
    import companion.flight as flight_mod

    fs = FlowsimProcess("confined", lockstep=True, speed=0.0, seed=5, stderr_path=tmp_path / "fs.stderr")
    lo, hi = band_above_home("confined")
    free = {"mb": 1e6}
    monkeypatch.setattr(flight_mod, "free_space_mb", lambda path: free["mb"])

    def on_tick(f, sample, pred, a_ff):
        # the disk "fills up" for two seconds of the flight
        free["mb"] = 10.0 if 600 <= f.ticks < 800 else 1e6

    with fs:
        link = VehicleLink(fs.endpoint)
        try:
            fl = Flight(link, make_trajectory("multisine", lo, hi, 4.0), make_predictor("none"),
                        FlightConfig(feedforward=False, dataset_rotate_mb=0.1, min_free_mb=50),
                        dataset_path=tmp_path / "rot.csv", on_tick=on_tick)
            res = fl.run(timeout_s=120)
        finally:
            link.close()
    assert res.phase is Phase.DONE
    files = fl.dataset_files
    assert len(files) >= 3, files
    parts = [read(p) for p in files]
    assert all(len(p) > 0 for p in parts)
    t = np.concatenate([p["t_s"] for p in parts])
    assert np.all(np.diff(t) > 0)  # in order across the files
    # about two seconds (the low-disk spell) are missing, the rest is there
    assert 150 <= res.ticks - len(t) <= 260, (res.ticks, len(t))


@pytest.mark.slow
def test_refits_every_10_s_of_vehicle_time_show_in_the_log(tmp_path):
    """Flight 1 without feedforward trains the PRC; flight 2 flies it with the
    readout refit every 10 s: the versions in the log step at those times."""
    from harness.demo import run_demo

    r = run_demo("confined", 24.0, "prc", seed=0, out_dir=tmp_path, quiet=True, refit=True)  # refits at 10 and 20 s
    refits = r["ff"]["refits"]
    assert len(refits) >= 2
    t = [e[0] for e in refits if e[6] == "period"]  # (no change of flow here: every refit is periodic)
    assert len(t) == len(refits) and np.allclose(np.diff(t), 10.0, atol=0.05)  # vehicle time
    d = read(r["ff"]["dataset"])
    v = d["readout_version"]
    steps = np.flatnonzero(np.diff(v) > 0)
    n_accepted = sum(e[1] == "ACCEPTED" for e in refits)
    assert len(steps) == n_accepted >= 1
    # each swap shows up soon after its window closed: the solve runs in the
    # background while the loop flies on (in lockstep, at several times real
    # time, a 0.2 s solve is most of a second of vehicle time)
    for k in steps:
        lag = min(d["t_s"][k + 1] - tt for tt in t if tt <= d["t_s"][k + 1] + 1e-9)
        assert 0 <= lag < 2.0


def test_the_setpoint_carries_the_reference_one_tick_ahead(tmp_path):
    """On the trajectory the setpoint is the reference one control period
    after the telemetry it answers (the autopilot flies it from its next
    cycle), while the dataset's reference, which the error is measured
    against, stays the telemetry's time; before and after the trajectory
    the two are the same."""
    fs = FlowsimProcess("confined", lockstep=True, speed=0.0, seed=3, stderr_path=tmp_path / "fs.stderr")
    lo, hi = band_above_home("confined")
    traj = make_trajectory("multisine", lo, hi, 3.0)
    sent = {}
    with fs:
        link = VehicleLink(fs.endpoint)
        real_send = link.send_setpoint

        def recording_send(t_s, pos, vel, acc, yaw):  # the real send, noted on the way
            sent[round(t_s, 3)] = (pos[2], vel[2], acc[2])
            return real_send(t_s, pos, vel, acc, yaw)

        link.send_setpoint = recording_send
        try:
            res = Flight(link, traj, make_predictor("none"), FlightConfig(feedforward=False)).run(timeout_s=120)
        finally:
            link.close()
    assert res.phase is Phase.DONE, res.reason
    c = res.columns
    m = c["tracking"] == 1
    assert m.sum() > 250
    lead_s = FlightConfig().reference_lead_s
    assert lead_s == pytest.approx(0.01)
    for t, tt, z_log in zip(c["t_s"][m], c["t_traj_s"][m], c["z_ref_up_m"][m]):
        z_sent, vz_sent, az_sent = sent[round(float(t), 3)]
        ahead = traj.at(min(tt + lead_s, traj.duration_s))
        assert z_log == pytest.approx(traj.at(tt).z_up_m, abs=1e-9)
        assert (z_sent, vz_sent, az_sent) == pytest.approx((ahead.z_up_m, ahead.vz_up_m_s, ahead.az_up_m_s2), abs=1e-9)
    moving = np.abs(c["vz_ref_up_m_s"][m]) > 0.05
    assert moving.sum() > 50  # so the lead shows: sent and logged differ where the reference moves
    diff = [abs(sent[round(float(t), 3)][0] - z) for t, z in zip(c["t_s"][m][moving], c["z_ref_up_m"][m][moving])]
    assert min(diff) > 1e-4
    # off the trajectory (the hold before it) the setpoint is the logged reference
    hold = c["phase"] == PHASE_CODES[Phase.SETTLING]
    for t, z_log in zip(c["t_s"][hold], c["z_ref_up_m"][hold]):
        assert sent[round(float(t), 3)][0] == pytest.approx(z_log, abs=1e-9)
