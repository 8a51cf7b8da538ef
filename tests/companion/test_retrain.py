"""``companion retrain``: training sets from a dataset CSV, a MAVLink .tlog and
a PX4 .ulg, the fit, the model file and the errors. The logs read are in
``tests/data`` (see its README); the other log kinds and layouts are in
``test_retrain_logs.py``, ``test_retrain_ardupilot.py`` and
``test_retrain_flowsim.py``."""
from __future__ import annotations

import json
import math
import os
import struct
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from extramarks import needs_extra  # noqa: E402
from companion import retrain as rt  # noqa: E402
from companion.logs import airborne as ab  # noqa: E402
from reservoir import PRCPredictor  # noqa: E402
from flightcore.dataset import DatasetWriter, training_pairs  # noqa: E402
from flightcore.constants import G_M_S2

DATA = Path(__file__).resolve().parents[1] / "data"
ULOG = DATA / "px4-sitl-takeoff-land.ulg"  # PX4 SITL, BSD-3 from pyulog (tests/data/README.md)
needs_ulog = needs_extra("pyulog")


# ---------------------------------------------------------------- PX4 ULog

@needs_ulog
def test_ulog_residual_matches_the_data_readme():
    ds = rt.from_ulog(ULOG)
    acc = ds["residual_N"] / ds.meta["mass_kg"]
    acc = acc[np.isfinite(acc)]
    # the README: about +0.02 m/s^2, standard deviation near 0.07
    assert abs(acc.mean() - 0.02) < 0.05
    assert abs(acc.std() - 0.07) < 0.05
    # only the airborne part, ~6.6 s at 100 Hz (PX4's landed flag alone spans 11.4 s,
    # with the spool-up on the ground and the touchdown)
    assert 600 < len(ds) < 800
    assert np.all(np.diff(ds["t_s"]) > 0)
    assert np.nanmin(ds["z_up_m"]) > 0.05
    assert 0.48 < ds.meta["hover_thrust_norm"] < 0.50  # the converged estimate, not the landing's 0.475
    assert ds.meta["hover_thrust_source"].startswith("hover_thrust_estimate")
    # the accelerometer variant agrees
    da = rt.from_ulog(ULOG, residual="accel")
    a2 = da["residual_N"] / da.meta["mass_kg"]
    assert abs(np.nanmean(a2) - 0.02) < 0.05 and abs(np.nanstd(a2) - 0.07) < 0.05


@needs_ulog
def test_ulog_retrain_json_and_model(tmp_path, capsys):
    out = tmp_path / "m.npz"
    # a take-off and landing is too little to fit on: the readout fails its
    # validation, so it is written only with --force
    assert rt.main([str(ULOG), "--out", str(out), "--json"]) == 3
    assert "fails its validation" in capsys.readouterr().err and not out.exists()
    assert rt.main([str(ULOG), "--out", str(out), "--json", "--force"]) == 0
    rep = json.loads(capsys.readouterr().out)
    for k in ("n_samples", "nrmse", "rmse_N", "n_train", "n_validate", "source_kinds", "fit_s", "sources", "model"):
        assert k in rep
    assert rep["source_kinds"] == ["ulog"]
    assert rep["n_samples"] > 600 and rep["n_train"] + rep["n_validate"] <= rep["n_samples"]
    assert abs(rep["n_train"] / (rep["n_train"] + rep["n_validate"]) - 2 / 3) < 0.05
    assert math.isfinite(rep["nrmse"])
    pred = PRCPredictor.load(out)
    ys = [pred.predict_one([0.1 * k, 32.0, 1.0]) for k in range(5)]
    assert all(math.isfinite(y) for y in ys)


@needs_ulog
def test_ulog_without_a_hover_estimate_falls_back_to_MPC_THR_HOVER(monkeypatch):
    import pyulog

    real = pyulog.ULog

    def without_hte(path, topics=None, *a, **kw):
        return real(path, [t for t in topics if t != "hover_thrust_estimate"], *a, **kw)

    monkeypatch.setattr(pyulog, "ULog", without_hte)
    ds = rt.from_ulog(ULOG)
    # the SITL's MPC_THR_HOVER is 0.5, its converged estimate 0.490: the same
    # commands read as 2 % less thrust, the residual 0.2 m/s^2 higher
    assert ds.meta["hover_thrust_norm"] == 0.5
    assert ds.meta["hover_thrust_source"] == "parameter MPC_THR_HOVER (0.5)"
    acc = ds["residual_N"] / ds.meta["mass_kg"]
    assert 0.1 < np.nanmean(acc) < 0.3
    # an explicit hover thrust does without either
    ds = rt.from_ulog(ULOG, hover_thrust=0.49)
    assert ds.meta["hover_thrust_source"] == "argument"


# ---------------------------------------------------------------- dataset CSV

def test_csv_round_trip_reproduces_a_readout(tmp_path):
    rng = np.random.default_rng(3)
    n, m = 3000, 3.3
    vz = np.convolve(rng.normal(0, 1, n + 50), np.ones(50) / 50 * 4, "valid")[:n]
    z = 1.2 + np.cumsum(vz) * 0.01
    z = 0.3 + (z - z.min()) / (z.max() - z.min()) * 1.5
    thrust = m * G_M_S2 + rng.normal(0, 2, n)
    # residual over [t_k, t_k+1] with memory of the inputs: a ground-effect-like
    # term of the altitude and a lagged velocity term
    res = np.full(n, np.nan)
    res[2:] = 4.0 * np.exp(-z[1:-1] / 0.4) + 1.5 * vz[:-2] + 0.05 * (thrust[1:-1] - m * G_M_S2)
    path = tmp_path / "flight.csv"
    with DatasetWriter(path, meta={"mass_kg": m}) as w:
        for k in range(n):
            w.write({"t_s": 0.01 * k, "z_up_m": z[k], "vz_up_m_s": vz[k], "thrust_norm": 0.5,
                     "thrust_up_N": thrust[k], "residual_N": res[k]})
    rep = rt.retrain([path], tmp_path / "m.npz")
    assert rep["source_kinds"] == ["csv"] and rep["n_samples"] == n
    assert rep["nrmse"] < 0.1, rep  # about 0.01
    pred = PRCPredictor.load(tmp_path / "m.npz")
    ds = rt.load_training_set([path])
    U, y, valid = training_pairs(ds)
    yhat = pred.readout.predict(pred.collect_features(U)).ravel()
    v = valid.copy()
    v[: 2 * n // 3] = False
    assert np.sqrt(np.mean((yhat[v] - y[v]) ** 2)) == pytest.approx(rep["rmse_N"], rel=1e-6)


def test_companion_csv_keeps_the_flown_phases(tmp_path):
    from companion.flight import DATASET_COLUMNS, PHASE_CODES, Phase

    path = tmp_path / "companion.csv"
    phases = [Phase.ARMING] * 50 + [Phase.CLIMBING] * 50 + [Phase.SETTLING] * 100 + [Phase.TRACKING] * 300 + [Phase.LANDING] * 50
    with DatasetWriter(path, meta={"mass_kg": 3.3}, columns=DATASET_COLUMNS) as w:
        for k, ph in enumerate(phases):
            w.write({"t_s": 0.01 * k, "z_up_m": 1.0, "vz_up_m_s": 0.0, "thrust_up_N": 32.0, "thrust_fb_up_N": 31.0,
                     "residual_N": float(k), "phase": PHASE_CODES[ph]})
    ds = rt.from_csv(path)
    assert len(ds) == 400
    assert ds["t_s"][0] == pytest.approx(1.0)
    assert math.isnan(ds["residual_N"][0]) and ds["residual_N"][1] == 101.0
    assert np.all(ds.inputs[:, 1] == 31.0)  # the feedback's thrust is the input


# ---------------------------------------------------------------- MAVLink tlog

def _quat_roll(phi):
    return np.array([math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0])


def _write_tlog(path, n=600, hover=0.45, m=3.3, with_param=True, only_position=False, ground_ticks=0,
                estimator_status=None):
    """A tlog at 100 Hz: level-ish flight with a known residual force.
    ``estimator_status``: a function of the tick giving ESTIMATOR_STATUS.flags
    (sent at 10 Hz; None: not sent)."""
    from pymavlink.dialects.v20 import common as mav2

    fh = open(path, "wb")
    mav = mav2.MAVLink(fh, srcSystem=1, srcComponent=1)
    other = mav2.MAVLink(fh, srcSystem=2, srcComponent=1)  # another vehicle on the link
    dt = 0.01
    t = np.arange(n + 1) * dt
    vz_up = 0.6 * np.sin(1.3 * t)
    z_up = 1.0 + np.concatenate([[0.0], np.cumsum(vz_up[:-1] * dt)])
    a_up = np.diff(vz_up) / dt  # the discrete acceleration over [t_k, t_k+1]
    res_true = 0.8 * np.sin(3.0 * t[:-1]) + 0.2  # N
    phi = 0.1 * np.sin(0.7 * t[:-1])  # roll, rad
    r33 = np.cos(phi)
    f_up = m * (a_up + G_M_S2) - res_true
    thrust = f_up / (m * G_M_S2) * hover / r33

    def put(link, msg, usec):
        fh.write(struct.pack(">Q", int(usec)) + msg.pack(link))

    wall0 = 1.7e15
    if with_param:
        put(mav, mav.param_value_encode(b"MPC_THR_HOVER", hover, 9, 1, 0), wall0)
    for k in range(n):
        ms = int(round(t[k] * 1000))
        wall = wall0 + t[k] * 1e6
        put(mav, mav.local_position_ned_encode(ms, 0.0, 0.0, -z_up[k], 0.0, 0.0, -vz_up[k]), wall)
        if k % 10 == 0:
            put(other, other.local_position_ned_encode(ms, 5.0, 5.0, -9.0, 0.0, 0.0, 3.0), wall)
        if ground_ticks and k % 10 == 0:  # EXTENDED_SYS_STATE at 10 Hz, no vehicle time
            state = mav2.MAV_LANDED_STATE_ON_GROUND if k < ground_ticks else mav2.MAV_LANDED_STATE_IN_AIR
            put(mav, mav.extended_sys_state_encode(0, state), wall)
        flags = estimator_status(k) if estimator_status is not None and k % 10 == 0 else None
        if flags is not None:  # None: none sent at this tick
            put(mav, mav.estimator_status_encode(ms * 1000, flags, 0, 0, 0, 0, 0, 0, 0, 0), wall)
        if only_position:
            continue
        q = _quat_roll(phi[k])
        put(mav, mav.attitude_quaternion_encode(ms, *q, 0.0, 0.0, 0.0), wall)
        put(mav, mav.attitude_target_encode(ms, 0, list(q), 0.0, 0.0, 0.0, thrust[k]), wall)
        # specific force in FRD: R^T (a - g), NED, with a the kinematic acceleration
        s_ned = np.array([0.0, 0.0, -(a_up[k] + G_M_S2)])
        c, s = math.cos(phi[k]), math.sin(phi[k])
        R = np.array([[1, 0, 0], [0, c, -s], [0, s, c]])  # body FRD -> NED, roll about x
        f = R.T @ s_ned
        put(mav, mav.highres_imu_encode(ms * 1000, *f, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1013.0, 0.0, 0.0, 20.0, 7), wall)
    fh.close()
    return res_true, z_up[:n], vz_up[:n], f_up


@pytest.mark.parametrize("method", ["velocity", "accel"])
def test_tlog_reconstructs_the_residual(tmp_path, method):
    path = tmp_path / "flight.tlog"
    res_true, z_up, vz_up, f_up = _write_tlog(path)
    ds = rt.from_tlog(path, residual=method)
    r = ds.meta["log_report"]  # no estimator status: noted, nothing refused
    assert r.tried["estimate validity"] == ["ESTIMATOR_STATUS.flags", "EKF_STATUS_REPORT.flags"]
    assert "the estimate's validity was not checked" in " ".join(r.notes)
    assert ds.meta["hover_thrust_norm"] == pytest.approx(0.45)
    assert ds.meta["hover_thrust_source"] == "PARAM_VALUE MPC_THR_HOVER"
    assert len(ds) == len(res_true)
    np.testing.assert_allclose(ds["z_up_m"], z_up, atol=1e-5)
    np.testing.assert_allclose(ds["vz_up_m_s"], vz_up, atol=1e-5)
    np.testing.assert_allclose(ds["thrust_up_N"], f_up, atol=1e-4)
    r = ds["residual_N"]
    ok = np.isfinite(r)
    assert ok.sum() >= len(r) - 1
    np.testing.assert_allclose(r[ok], res_true[ok], atol=5e-3)


def test_tlog_drops_the_rows_whose_estimator_status_lacks_the_vertical_estimate(tmp_path):
    good = 1 | 2 | 4 | 8 | 16 | 32  # ESTIMATOR_STATUS_FLAGS: attitude ... POS_VERT_ABS

    def flags(k):  # ticks 200-299: no valid vertical velocity; 400-459: no status sent
        if 400 <= k < 460:
            return None
        return good & ~4 if 200 <= k < 300 else (good & ~32 if 500 <= k < 520 else good)

    path = tmp_path / "status.tlog"
    res_true, *_ = _write_tlog(path, estimator_status=flags)
    ds = rt.from_tlog(path)
    r = ds.meta["log_report"]
    assert r.sources["estimate validity"].startswith("ESTIMATOR_STATUS.flags (VELOCITY_VERT, POS_VERT_ABS); "
                                                     "stale after 0.3 s")
    # exactly the rows the invalid status covers: 200-299 (velocity) and 500-519 (position)
    assert r.dropped[ab.ESTIMATE_INVALID] == 120
    ticks = np.round(ds["t_s"] * 100).astype(int)
    assert not np.any((ticks >= 200) & (ticks < 300)) and not np.any((ticks >= 500) & (ticks < 520))
    # the last status at tick 390, stale 0.3 s (three of its 0.1 s steps) later, until tick 460
    assert r.dropped[ab.ESTIMATE_STALE] in (39, 40) and 419 <= ticks[(ticks > 390) & (ticks < 460)].max() <= 420
    assert len(ds) == 600 - sum(r.dropped.values())
    np.testing.assert_allclose(ds["residual_N"][ticks < 199], res_true[ticks[ticks < 199]], atol=5e-3)


def test_tlog_drops_rows_on_the_ground(tmp_path):
    path = tmp_path / "ground.tlog"
    res_true, *_ = _write_tlog(path, n=300, ground_ticks=100)
    ds = rt.from_tlog(path)
    assert len(ds) == 200
    assert ds["t_s"][0] == pytest.approx(1.0)
    assert math.isnan(ds["residual_N"][0])  # the row before it was cut
    np.testing.assert_allclose(ds["residual_N"][1:-1], res_true[101:-1], atol=5e-3)


def test_tlog_hover_thrust_default_and_override(tmp_path):
    path = tmp_path / "noparam.tlog"
    res_true, *_ = _write_tlog(path, n=200, hover=0.5, with_param=False)
    ds = rt.from_tlog(path)
    assert ds.meta["hover_thrust_norm"] == 0.5 and ds.meta["hover_thrust_source"] == "default"
    ds2 = rt.from_tlog(path, hover_thrust=0.4, mass_kg=2.0)
    assert ds2.meta["hover_thrust_norm"] == 0.4 and ds2.meta["hover_thrust_source"] == "argument"
    # the same commands read as more thrust: the residual drops
    assert np.nanmean(ds2["residual_N"]) / 2.0 < np.nanmean(ds["residual_N"]) / 3.3 - 1.0


def test_tlog_and_csv_retrain_together(tmp_path, capsys):
    tlog = tmp_path / "a.tlog"
    _write_tlog(tlog, n=900)
    ds = rt.from_tlog(tlog)
    csv = tmp_path / "b.csv"
    with DatasetWriter(csv, meta={"mass_kg": 3.3}) as w:
        for k in range(len(ds)):
            w.write({c: float(ds[c][k]) for c in ("t_s", "z_up_m", "vz_up_m_s", "thrust_up_N", "residual_N")})
    out = tmp_path / "m.npz"
    assert rt.main([str(tlog), str(csv), "--out", str(out), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["source_kinds"] == ["csv", "tlog"]
    assert rep["n_samples"] == 2 * len(ds)
    assert PRCPredictor.load(out).readout is not None


def test_motor_tau_retargets_each_log_and_the_model_says_so(tmp_path, capsys):
    # --motor-tau S: the target subtracts the thrust the motors deliver
    # (first-order lag S behind the command), as the companion does in flight
    # with [vehicle] motor_tau_s = S; the model records S, and a companion
    # flying it with another lag is told so
    from companion.modelcheck import target_lag_mismatch

    tlog = tmp_path / "a.tlog"
    _write_tlog(tlog, n=900)
    base = rt.load_training_set([tlog])
    same = rt.load_training_set([tlog], motor_tau_s=0.0)
    lag = rt.load_training_set([tlog], motor_tau_s=0.03)
    y0, y1, y3 = base["residual_N"], same["residual_N"], lag["residual_N"]
    ok = np.isfinite(y0) & np.isfinite(y1)
    assert ok.sum() > 800
    np.testing.assert_allclose(y1[ok], y0[ok], atol=1e-9)  # at 0 s: the log's own target
    # the thrust delivered over each tick, a first-order response to the held command
    cmd, t = base["thrust_up_N"], base["t_s"]
    delivered = np.full(len(cmd), np.nan)
    now = cmd[0]
    for k in range(len(cmd) - 1):
        e = math.exp(-(t[k + 1] - t[k]) / 0.03)
        delivered[k] = cmd[k] + (now - cmd[k]) * (0.03 / (t[k + 1] - t[k])) * (1 - e)
        now = cmd[k] + (now - cmd[k]) * e
    ok = np.isfinite(y0) & np.isfinite(y3) & np.isfinite(delivered)
    assert ok.sum() > 800 and np.abs(y3 - y0)[ok].max() > 0.05  # about tau dT/dt: the target moves
    np.testing.assert_allclose((y3 - y0)[ok], (cmd - delivered)[ok], atol=1e-6)

    out = tmp_path / "m.npz"
    assert rt.main([str(tlog), "--out", str(out), "--json", "--motor-tau", "0.03"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["motor_tau_s"] == 0.03 and rep["sources"][0]["motor_tau_s"] == 0.03
    pred = PRCPredictor.load(out)
    assert pred.readout.meta["target_motor_tau_s"] == 0.03
    assert target_lag_mismatch(pred, 0.03) is None
    assert "30.0 ms" in target_lag_mismatch(pred, 0.0) and "motor_tau_s = 0.0300" in target_lag_mismatch(pred, 0.0)
    assert rt.main([str(tlog), "--out", str(out), "--json"]) == 0  # a PX4 log as it is: the command's target
    assert json.loads(capsys.readouterr().out)["motor_tau_s"] == 0.0
    assert PRCPredictor.load(out).readout.meta["target_motor_tau_s"] == 0.0
    for bad in ("-0.01", "nan", "5"):
        assert rt.main([str(tlog), "--out", str(out), "--motor-tau", bad]) == 2
        err = capsys.readouterr().err
        assert err.strip() == f"companion retrain: error: --motor-tau {float(bad)}: out of range"


# ---------------------------------------------------------------- errors

def test_tlog_missing_messages_are_named(tmp_path):
    path = tmp_path / "pos.tlog"
    _write_tlog(path, n=50, only_position=True)
    with pytest.raises(rt.RetrainError, match="has no attitude from system 1: tried ATTITUDE_QUATERNION.*ATTITUDE "):
        rt.from_tlog(path)
    empty = tmp_path / "empty.tlog"
    empty.write_bytes(b"")
    with pytest.raises(rt.RetrainError, match="has no altitude and climb rate: tried LOCAL_POSITION_NED.*"
                                              "GLOBAL_POSITION_INT"):
        rt.from_tlog(empty)


def test_broken_tlogs_answer_one_line_or_yield_what_they_hold(tmp_path, capfd):
    from pymavlink.dialects.v20 import common as mav2

    good = tmp_path / "good.tlog"
    res_true, *_ = _write_tlog(good, n=300)
    raw = good.read_bytes()
    cut = tmp_path / "cut.tlog"
    cut.write_bytes(raw[: len(raw) // 2])
    ds = rt.from_tlog(cut)  # what is there is read
    assert 100 < len(ds) < 160
    np.testing.assert_allclose(ds["residual_N"][:-1], res_true[: len(ds) - 1], atol=5e-3)
    nan = tmp_path / "nan.tlog"
    with open(nan, "wb") as fh:
        mav = mav2.MAVLink(fh, srcSystem=1, srcComponent=1)
        for k in range(200):
            for msg in (mav.local_position_ned_encode(10 * k, 0, 0, math.nan, 0, 0, math.nan),
                        mav.attitude_quaternion_encode(10 * k, 1, 0, 0, 0, 0, 0, 0),
                        mav.attitude_target_encode(10 * k, 0, [1, 0, 0, 0], 0, 0, 0, math.nan)):
                fh.write(struct.pack(">Q", int(1.7e15 + k * 1e4)) + msg.pack(mav))
    garbage = tmp_path / "garbage.tlog"
    garbage.write_bytes(np.random.default_rng(0).bytes(20000))
    for p, want in ((nan, "no usable rows (in the air, with finite inputs): of 200 rows, no fresh sample"),
                    (garbage, "garbage.tlog")):
        assert rt.main([str(p), "--out", str(tmp_path / "m.npz")]) == 2
        out, err = capfd.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and want in err and "Traceback" not in err, err


def test_unknown_extension_is_refused(tmp_path, capsys):
    p = tmp_path / "flight.px4log"
    p.write_bytes(b"\0" * 16)
    with pytest.raises(rt.RetrainError, match=r"unknown log type '\.px4log'"):
        rt.load_training_set([p])
    assert rt.main([str(p), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err
    assert "unknown log type" in err and "flight.px4log" in err and "DataFlash .bin" in err
    assert not (tmp_path / "m.npz").exists()
    assert rt.main([str(tmp_path / "absent.ulg"), "--out", str(tmp_path / "m.npz")]) == 2
    assert "no such file" in capsys.readouterr().err
    # .bin is ArduPilot's: sixteen zero bytes are no DataFlash log
    b = tmp_path / "flight.bin"
    b.write_bytes(b"\0" * 16)
    assert rt.main([str(b), "--out", str(tmp_path / "m.npz")]) == 2
    assert "flight.bin: not a DataFlash log" in capsys.readouterr().err
