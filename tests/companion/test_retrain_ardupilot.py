"""``companion retrain`` on ArduPilot's logs: DataFlash (binary ``.bin`` and
text ``.log``, through pymavlink's DFReader) and MAVLink ``.tlog``.

The DataFlash logs here are written by the test itself
(``tests/data/ardupilot_logs.py``) from ArduPilot's published format
description: no real ArduCopter log whose licence lets it into this BSD-3
repository was found among public repositories. The flight in them is
known (``tests/data/synthetic_flight.py``), so the residual a retrain
reconstructs is checked against the truth, and so is ArduPilot's thrust
curve, inverted from the motors' PWMs.
"""
from __future__ import annotations

import json

import numpy as np
import pytest

from companion import retrain as rt
from companion.logs import airborne as ab
from companion.logs import ardupilot as ap
from companion.logs.report import format_log_report
from tests.data.ardupilot_logs import SS_GOOD, SS_VERT_POS, SS_VERT_VEL, ardupilot_tlog, dataflash_log, motor_pwm
from tests.data.synthetic_flight import synthetic_flight, truth_at


@pytest.fixture(scope="module")
def flight():
    return synthetic_flight()


@pytest.fixture(scope="module")
def logs(flight, tmp_path_factory):
    d = tmp_path_factory.mktemp("ardupilot")
    log = dataflash_log(flight)
    (d / "flight.bin").write_bytes(log.binary())
    (d / "flight.log").write_text(log.text())
    return d


def _errors(ds, flight, method):
    t = ds["t_s"]
    e = ds["residual_N"] - truth_at(flight, t, interval_s=0.01 if method == "velocity" else 0.0)
    return e[np.isfinite(e)]


@pytest.mark.board
@pytest.mark.parametrize("expo", [0.0, 0.3, 0.65])
def test_the_thrust_curve_inverts_ardupilots(expo):
    curve = (expo, 0.15, 0.95, 1100.0, 1900.0)
    thrust = np.linspace(0.0, 1.0, 41)
    pwm = np.array([[motor_pwm(x, True, curve)] * 4 for x in thrust])
    params = {"MOT_THST_EXPO": expo, "MOT_SPIN_MIN": 0.15, "MOT_SPIN_MAX": 0.95, "MOT_PWM_MIN": 1100,
              "MOT_PWM_MAX": 1900}
    back, model = ap.thrust_from_pwm(pwm, params)
    np.testing.assert_allclose(back, thrust, atol=1e-12)
    assert f"MOT_THST_EXPO {expo:g}" in model and "PWM 1100-1900 us from MOT_PWM_MIN/MAX" in model
    # MOT_PWM_MIN/MAX of 0: the throttle channel's range, as ArduPilot does
    assert ap.pwm_range({"MOT_PWM_MIN": 0, "MOT_PWM_MAX": 0, "RC3_MIN": 1000, "RC3_MAX": 2000})[:2] == (1000, 2000)
    assert ap.motor_channels({"SERVO5_FUNCTION": 33, "SERVO6_FUNCTION": 34, "SERVO1_FUNCTION": 1})[0] == [5, 6]


@pytest.mark.parametrize("method", ["velocity", "accel"])
def test_a_dataflash_log_gives_the_flight_it_logged(logs, flight, method):
    ds = rt.from_dataflash(logs / "flight.bin", mass_kg=flight.mass_kg, residual=method)
    r = ds.meta["log_report"]
    assert (r.kind, r.autopilot, r.version) == ("dataflash", "ArduPilot", "ArduCopter V4.5.7")
    assert r.sources["thrust"].startswith("CTUN.ThO")
    assert r.sources["altitude and climb rate"] == "XKF1.PD, VD" and "XKF1: EKF C 0 of 2 used" in r.notes
    assert r.sources["specific force"] == "IMU.AccX, AccY, AccZ" and "IMU: I 0 of 2 used" in r.notes
    assert r.sources["attitude"] == "ATT.Roll, Pitch, Yaw"
    # the learned hover thrust (0.40), not the stale parameter (0.42)
    assert r.hover_thrust_source.startswith("CTUN.ThH") and r.hover_thrust_norm == pytest.approx(0.40)
    assert r.sources["landed"] == "EV LAND_COMPLETE/LAND_COMPLETE_MAYBE/NOT_LANDED"
    assert list(r.dropped) == ["disarmed", "landed (the autopilot's land detector)",
                               "maybe landed (the land detector's transient)",
                               "near the ground (take-off and landing: within min_height_m of where it stood)"]
    # no XKF4 / NKF4 in this log: read as before, the check named as not made
    assert r.tried["estimate validity"] == ["XKF4.SS", "NKF4.SS"] and "estimate validity" not in r.sources
    assert any(n.startswith("the estimate's validity was not checked") for n in r.notes)
    t = ds["t_s"]
    assert flight.takeoff_s < t[0] and t[-1] < flight.maybe_landed_s and ds["z_up_m"].min() > 0.05
    e = _errors(ds, flight, method)
    assert len(e) > 0.95 * len(ds)
    if method == "accel":
        assert np.abs(e).max() < 0.01
    else:
        assert abs(e.mean()) < 0.01 and np.percentile(np.abs(e), 99) < 0.3
    # the truth's residual: 0.3 N mean, 0.8 N amplitude (0.09 +- 0.17 m/s^2 for 3.3 kg)
    assert r.residual_mean_m_s2 == pytest.approx(0.09, abs=0.01)
    assert r.residual_std_m_s2 == pytest.approx(0.8 / np.sqrt(2) / 3.3, abs=0.01)


def test_the_text_form_reads_the_same(logs, flight):
    b = rt.from_dataflash(logs / "flight.bin", residual="accel")
    t = rt.from_dataflash(logs / "flight.log", residual="accel")
    assert len(b) == len(t) and t.meta["log_report"].sources == b.meta["log_report"].sources
    np.testing.assert_allclose(t["residual_N"], b["residual_N"], atol=2e-3, equal_nan=True)


def test_without_ctun_the_motor_outputs_and_MOT_THST_HOVER(tmp_path, flight):
    path = tmp_path / "rcou.bin"
    path.write_bytes(dataflash_log(flight, thrust_from="rcou", param_hover=flight.hover, rangefinder=True).binary())
    ds = rt.from_dataflash(path, mass_kg=flight.mass_kg, residual="accel")
    r = ds.meta["log_report"]
    # the distance to the ground from the range finder, the ground where it read when landed
    assert r.sources["height above ground"] == "RFND.Dist (range finder facing down, status good)"
    assert ds["z_up_m"].min() > 0.05 and flight.takeoff_s < ds["t_s"][0]
    assert r.sources["thrust"].startswith("RCOU C[1, 2, 3, 4] (SERVOn_FUNCTION 33-40)")
    assert "MOT_THST_EXPO 0.65" in r.sources["thrust"] and r.tried["thrust"] == ["CTUN.ThO"]
    assert r.hover_thrust_source == "parameter MOT_THST_HOVER (0.4)"
    # one microsecond of PWM is 0.1 % of the output range: within 0.1 N of the truth
    assert np.abs(_errors(ds, flight, "accel")).max() < 0.1


def test_a_dataflash_log_without_thrust_or_airborne_time_is_refused(tmp_path, flight, capsys):
    path = tmp_path / "nothrust.bin"
    path.write_bytes(dataflash_log(flight, thrust_from="none").binary())
    with pytest.raises(rt.RetrainError, match=r"has no thrust command: tried CTUN\.ThO, RCOU \(thrust curve\)"):
        rt.from_dataflash(path)
    ground = tmp_path / "ground.bin"
    ground.write_bytes(dataflash_log(synthetic_flight(ground_only=True)).binary())
    with pytest.raises(rt.NeverAirborne, match="never airborne") as ei:
        rt.from_dataflash(ground)
    assert ei.value.report.sources["thrust"].startswith("CTUN.ThO")
    assert rt.main([str(ground), "--out", str(tmp_path / "m.npz"), "--report"]) == 2
    out, err = capsys.readouterr()
    assert "refused: never airborne" in out and "thrust: CTUN.ThO" in out and "ground.bin: never airborne" in err


def test_broken_dataflash_logs_answer_one_line(logs, flight, tmp_path, capfd):
    raw = (logs / "flight.bin").read_bytes()
    rng = np.random.default_rng(0)
    refused = {"garbage.bin": rng.bytes(20000), "empty.bin": b"", "zeros.log": bytes(4000),
               "latin.log": b"FMT, 128, 89, FMT, BBnNZ, Type,Length,Name,Format,Columns\n\xff\xfe" * 50}
    for name, data in refused.items():
        p = tmp_path / name
        p.write_bytes(data)
        assert rt.main([str(p), "--out", str(tmp_path / "m.npz")]) == 2, name
        out, err = capfd.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and name in err and "Traceback" not in err, err
    # garbage in the middle: DFReader resynchronises (quietly: not a line of its own on stderr), the report counts it
    p = tmp_path / "holed.bin"
    p.write_bytes(raw[:5000] + rng.bytes(3000) + raw[5000:])
    ds = rt.from_dataflash(p, residual="accel")
    assert capfd.readouterr().err == ""
    assert any("corrupt or unknown byte(s) skipped" in n for n in ds.meta["log_report"].notes)
    # cut short: what is there is read
    p = tmp_path / "cut.bin"
    p.write_bytes(raw[: len(raw) // 2])
    ds = rt.from_dataflash(p, residual="accel")
    assert 0 < len(ds) and np.abs(_errors(ds, flight, "accel")).max() < 0.01
    # NaN thrust for a second: those rows go, counted as a gap
    p = tmp_path / "nan.bin"
    p.write_bytes(dataflash_log(flight, nan_thrust=(6.0, 7.0)).binary())
    ds = rt.from_dataflash(p, residual="accel")
    assert ds.meta["log_report"].dropped["no fresh sample of an input (a gap in the log, or NaN)"] > 90
    assert np.abs(_errors(ds, flight, "accel")).max() < 0.01


def test_an_ardupilot_tlog_trains_on_vfr_hud_or_the_servo_outputs(tmp_path, flight, capsys):
    path = tmp_path / "ap.tlog"
    ardupilot_tlog(path, flight)
    ds = rt.from_tlog(path, mass_kg=flight.mass_kg)
    r = ds.meta["log_report"]
    assert r.autopilot == "ArduPilot"
    assert r.sources["thrust"] == "VFR_HUD.throttle (percent, +0.5 for its truncation)"
    assert r.sources["attitude"] == "ATTITUDE.roll, pitch, yaw"
    assert r.hover_thrust_source == "PARAM_VALUE MOT_THST_HOVER" and r.hover_thrust_norm == pytest.approx(0.40)
    assert "landed" in r.sources and "armed" in r.sources
    t = ds["t_s"]
    assert flight.takeoff_s <= t[0] and t[-1] < flight.landed_s + 0.1
    # whole percents of thrust at 12.5 Hz: the truth on average (without the +0.5 % the
    # mean would be 0.4 N low), 0.25 N sample to sample
    e = ds["residual_N"] - truth_at(flight, t, interval_s=0.04)
    e = e[np.isfinite(e)]
    assert abs(e.mean()) < 0.05 and e.std() < 0.4
    ardupilot_tlog(path, flight, with_vfr_hud=False, distance_sensor=True)
    r = rt.from_tlog(path, mass_kg=flight.mass_kg).meta["log_report"]
    assert r.sources["height above ground"] == "DISTANCE_SENSOR.current_distance (facing down)"
    assert r.sources["thrust"].startswith("SERVO_OUTPUT_RAW channels [1, 2, 3, 4] (SERVOn_FUNCTION 33-40)")
    assert r.tried["thrust"] == ["ATTITUDE_TARGET.thrust", "VFR_HUD.throttle"]
    ardupilot_tlog(path, flight, hover_param=False)
    assert rt.main([str(path), "--out", str(tmp_path / "m.npz"), "--json"]) == 2
    out, err = capsys.readouterr()
    assert "has no hover thrust: tried PARAM_VALUE MOT_THST_HOVER" in err
    assert json.loads(out)["sources"][0]["tried"]["hover thrust"] == ["PARAM_VALUE MOT_THST_HOVER"]


def test_the_status_rules_read_the_vertical_bits_and_the_age():
    k = np.arange(150)
    grid = k * 0.01 + 0.005  # no row at a status's time
    t = np.arange(10) * 0.1 + 0.05  # 10 Hz, from 0.05 s to 0.95 s
    w = np.full(len(t), float(SS_GOOD))
    w[2] = SS_GOOD & ~SS_VERT_VEL  # 0.25 s
    w[4] = SS_GOOD & ~SS_VERT_POS  # 0.45 s
    w[6] = np.nan  # unreadable: not valid
    w[7] = SS_VERT_VEL | SS_VERT_POS  # the two bits are enough
    stale, invalid, bound = ab.status_rules(grid, np.delete(t, 8), np.delete(w, 8))  # none at 0.85 s
    assert bound == pytest.approx(0.3)  # three of its 0.1 s steps
    np.testing.assert_array_equal(stale, (k < 5) | (k >= 125))  # before the first; 0.3 s after the last
    np.testing.assert_array_equal(invalid, ((k >= 25) & (k < 35)) | ((k >= 45) & (k < 55)) | ((k >= 65) & (k < 75)))
    assert ab.flag_word("1.5") != ab.flag_word("1.5") and ab.flag_word(-4) != ab.flag_word(-4)
    assert ab.flag_word(2.0 ** 32) != ab.flag_word(2.0 ** 32) and ab.flag_word("36") == 36
    # one message: held to the end, no bound; none: every row stale
    stale, invalid, bound = ab.status_rules(grid, [0.5], [SS_GOOD])
    assert bound == np.inf and stale.sum() == 50 and not invalid.any()  # 0.005 ... 0.495 s
    stale, invalid, _ = ab.status_rules(grid, [np.nan], [SS_GOOD])
    assert stale.all() and not invalid.any()


def _status_times(flight, span):
    """The XKF4 times (s, as logged) and whether each is in ``span``."""
    tk = flight.t_s[::8]
    t = np.round(tk * 1e6) * 1e-6
    return t, (span[0] <= tk) & (tk <= span[1])


def test_the_ekf_status_drops_the_stretch_without_a_vertical_estimate(tmp_path, flight):
    base = tmp_path / "status.bin"
    base.write_bytes(dataflash_log(flight, ekf_status="XKF4").binary())
    ds0 = rt.from_dataflash(base, mass_kg=flight.mass_kg, residual="accel")
    r0 = ds0.meta["log_report"]
    assert r0.sources["estimate validity"] == ("XKF4.SS (EKF3 solution status: vert_vel, vert_pos), the primary "
                                               "core's (C = PI; core 0 of 2); stale after 0.06 s")
    assert not any(k.startswith("estimate") for k in r0.dropped) and len(ds0) == 1029
    # the primary core loses its vertical velocity for 6-7 s, its status stops for 9-10 s; the
    # other core's loss (3-4 s) is not the primary's
    lost = tmp_path / "lost.bin"
    lost.write_bytes(dataflash_log(flight, ekf_status="XKF4", status_gap=(9.0, 10.0), status_lost={
        (0, 6.0, 7.0): SS_VERT_VEL, (1, 3.0, 4.0): SS_VERT_POS | SS_VERT_VEL}).binary())
    ds = rt.from_dataflash(lost, mass_kg=flight.mass_kg, residual="accel")
    r = ds.meta["log_report"]
    t_st, bad = _status_times(flight, (6.0, 7.0))
    t0 = ds0["t_s"]
    held = np.searchsorted(t_st, t0 + 1e-9, side="right") - 1
    want = bad[held] & ~((t0 > 9.0) & (t0 < 10.1))
    assert r.dropped[ab.ESTIMATE_INVALID] == want.sum() == 100
    np.testing.assert_array_equal(np.setdiff1d(t0[(t0 > 5) & (t0 < 8)], ds["t_s"]), t0[want])
    # stale: from 0.06 s after the last status before 9 s until the next after 10 s
    gone = np.setdiff1d(t0, ds["t_s"])
    stale = gone[(gone > 8.9) & (gone < 10.1)]
    assert r.dropped[ab.ESTIMATE_STALE] == len(stale) and 9.04 <= stale[0] <= 9.05 and 9.99 < stale[-1] < 10.02
    assert len(ds) == len(ds0) - 100 - len(stale)
    assert np.abs(_errors(ds, flight, "accel")).max() < 0.01
    # the report's lines (--report) and object (--json) name the rules and count them
    out = "\n".join(format_log_report(r.to_json()))
    assert "estimate not valid: EKF solution status lacks vertical velocity/position: 100" in out
    assert f"estimate stale: no EKF solution status within three of its own steps (at least 50 ms): {len(stale)}" in out
    assert "estimate validity: XKF4.SS (EKF3 solution status" in out
    assert json.loads(json.dumps(r.to_json()))["dropped"][ab.ESTIMATE_INVALID] == 100


def test_ekf2s_status_of_its_primary_core_and_a_corrupt_status(tmp_path, flight, capfd):
    # EKF2's NKF4, core 1 the primary: its loss of vertical position drops rows
    p = tmp_path / "ekf2.bin"
    p.write_bytes(dataflash_log(flight, ekf_status="NKF4", primary=1,
                                status_lost={(1, 6.0, 7.0): SS_VERT_POS}).binary())
    r = rt.from_dataflash(p, mass_kg=flight.mass_kg, residual="accel").meta["log_report"]
    assert r.sources["estimate validity"].startswith("NKF4.SS (EKF2 solution status: vert_vel, vert_pos), the "
                                                     "primary core's (C = PI; core 1 of 2)")
    assert r.tried["estimate validity"] == ["XKF4.SS"] and r.dropped[ab.ESTIMATE_INVALID] == 100
    assert "NKF4: the primary core's status (core 1) checks the altitude of core 0" in r.notes
    # a text log whose SS reads "nan" or text for 6-7 s: not valid there, no refusal, no traceback
    lines = []
    for ln in dataflash_log(flight, ekf_status="XKF4").text().splitlines():
        f = ln.split(", ")
        if f[0] not in ("FMT", "MSG", "PARM") and int(f[1]) > 8_500_000:
            continue  # the first 8.5 s are enough (and quicker to read)
        if f[0] == "XKF4" and 6.0 <= int(f[1]) * 1e-6 <= 7.0:
            f[13] = "nan" if int(f[1]) % 40000 else "x!"
        lines.append(", ".join(f))
    p = tmp_path / "nan.log"
    p.write_text("\n".join(lines) + "\n")
    r = rt.from_dataflash(p, mass_kg=flight.mass_kg, residual="accel").meta["log_report"]
    assert r.dropped[ab.ESTIMATE_INVALID] == 100
    assert "Traceback" not in capfd.readouterr().err


def test_an_ardupilot_tlogs_ekf_status_report(tmp_path, flight):
    path = tmp_path / "ekf.tlog"
    ardupilot_tlog(path, flight, ekf_status=True)
    ds0 = rt.from_tlog(path, mass_kg=flight.mass_kg)
    r0 = ds0.meta["log_report"]
    assert r0.sources["estimate validity"] == ("EKF_STATUS_REPORT.flags (EKF_VELOCITY_VERT, EKF_POS_VERT_ABS); "
                                               "stale after 0.6 s")
    assert r0.tried["estimate validity"] == ["ESTIMATOR_STATUS.flags"]
    assert not any(k.startswith("estimate") for k in r0.dropped)
    ardupilot_tlog(path, flight, ekf_status=True, status_lost=(6.0, 7.0))
    ds = rt.from_tlog(path, mass_kg=flight.mass_kg)
    # at 5 Hz, each placed at the vehicle time of the position message sent before it
    tk = flight.t_s[::80]  # every 5th of the 25 Hz position messages
    t_st, bad = np.round(tk * 1000) * 1e-3, (6.0 <= tk) & (tk <= 7.0)
    t0 = ds0["t_s"]
    want = bad[np.searchsorted(t_st, t0 + 1e-9, side="right") - 1]
    assert ds.meta["log_report"].dropped[ab.ESTIMATE_INVALID] == want.sum() == 25
    np.testing.assert_array_equal(np.setdiff1d(t0, ds["t_s"]), t0[want])
