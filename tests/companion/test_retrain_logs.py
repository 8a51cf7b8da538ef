"""``companion retrain`` on PX4 ULogs of every topic layout: the real bench
log of v1.6 (refused as never airborne, its sources named), flights written
in the v1.9-v1.13 and pre-v1.9 layouts from a known flight
(``tests/data/px4_logs.py``: the residual is known, so what a retrain
reconstructs is checked against the truth), parameters changed in flight, a
VTOL's second instance, a missing thrust, and broken files."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from extramarks import needs_extra
from companion import retrain as rt
from flightcore.constants import G_M_S2
from tests.data.px4_logs import px4_ulog
from tests.data.synthetic_flight import synthetic_flight, truth_at

DATA = Path(__file__).resolve().parents[1] / "data"
BENCH = DATA / "px4-fmuv4pro-bench.ulg"
SITL = DATA / "px4-sitl-takeoff-land.ulg"
pytestmark = needs_extra("pyulog")


@pytest.fixture(scope="module")
def flight():
    return synthetic_flight()


def _errors(ds, flight, method):
    """Reconstructed minus true residual (N), over the rows with a target."""
    t = ds["t_s"]
    truth = truth_at(flight, t, interval_s=0.01 if method == "velocity" else 0.0)
    e = ds["residual_N"] - truth
    return e[np.isfinite(e)]


def test_the_bench_log_is_read_in_its_older_layout_and_refused_as_never_airborne(capsys):
    assert rt.main([str(BENCH), "--out", "unused.npz", "--report"]) == 2
    out, err = capsys.readouterr()
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "px4-fmuv4pro-bench.ulg: never airborne" in lines[0], err
    # what it read, in v1.6's layout: named in the report and in the line
    for text in ("kind: ulog, PX4, version v1.6.0 (development)", "PX4FMU_V4PRO",
                 "thrust: actuator_controls_0.control[3] (tried first: vehicle_thrust_setpoint.xyz)",
                 "hover thrust: parameter MPC_THR_HOVER (0.5)", "attitude: vehicle_attitude.q",
                 "landed: vehicle_land_detected.landed", "refused: never airborne",
                 "appended data", "dropped: disarmed: 954"):
        assert text in out, (text, out)
    assert "actuator_controls_0.control[3]" in lines[0] and "MPC_THR_HOVER" in lines[0]
    assert not Path("unused.npz").exists()
    assert rt.main([str(BENCH), "--out", "unused.npz", "--json"]) == 2
    rep = json.loads(capsys.readouterr().out)
    (log,) = rep["sources"]
    assert log["refused"] == "never airborne" and log["rows"] == 0 and log["version"].startswith("v1.6.0")
    assert log["sources"]["thrust"] == "actuator_controls_0.control[3]" and "never airborne" in rep["error"]


@pytest.mark.parametrize("method", ["velocity", "accel"])
def test_a_v1_13_log_trains_on_actuator_controls_and_MPC_THR_HOVER(tmp_path, flight, method):
    path = tmp_path / "v113.ulg"
    px4_ulog(path, flight, layout="v1.13")
    ds = rt.from_ulog(path, mass_kg=flight.mass_kg, residual=method)
    r = ds.meta["log_report"]
    assert r.version.startswith("v1.13.3 (release)")
    assert r.sources["thrust"] == "actuator_controls_0.control[3]"
    assert r.tried["thrust"] == ["vehicle_thrust_setpoint.xyz", "actuator_controls_0.control[3]"]
    assert r.sources["hover thrust"] == "parameter MPC_THR_HOVER (0.4)"
    assert r.sources["specific force"] == "sensor_combined.accelerometer_m_s2"
    # only the airborne part: after the land detector's take-off, before its touchdown, off the ground
    t = ds["t_s"]
    assert flight.takeoff_s < t[0] and t[-1] < flight.maybe_landed_s and ds["z_up_m"].min() > 0.05
    assert set(r.dropped) >= {"disarmed", "landed (the autopilot's land detector)"}
    assert r.rows == len(ds) and r.airborne_s == pytest.approx(len(ds) / 100.0)
    e = _errors(ds, flight, method)
    assert len(e) > 0.95 * len(ds)
    if method == "accel":  # the accelerometer at 200 Hz: the truth to float32 round-off
        assert np.abs(e).max() < 0.01
    else:  # the velocity at 50 Hz, interpolated: the truth on average, within 0.3 N sample to sample
        assert abs(e.mean()) < 0.01 and np.percentile(np.abs(e), 99) < 0.3


def test_a_pre_v1_9_log_and_a_vtols_second_instance(tmp_path, flight):
    path = tmp_path / "v18.ulg"
    px4_ulog(path, flight, layout="v1.8", vtol_fw_instance=True)
    ds = rt.from_ulog(path, mass_kg=flight.mass_kg, residual="accel")
    r = ds.meta["log_report"]
    assert r.sources["thrust"] == "vehicle_attitude_setpoint[0].thrust"
    assert r.tried["thrust"][-1] == "vehicle_attitude_setpoint.thrust"
    assert any("vehicle_attitude_setpoint has 2 instances: instance 0 used" in n for n in r.notes)
    # instance 0 is the multicopter's: the fixed-wing one's 0.3 would be far off
    assert np.abs(_errors(ds, flight, "accel")).max() < 0.01


def test_MPC_THR_HOVER_changed_in_flight_applies_from_its_change(tmp_path, flight):
    path = tmp_path / "changed.ulg"
    px4_ulog(path, flight, layout="v1.13", hover_change=(8.0, 0.44))
    ds = rt.from_ulog(path, mass_kg=flight.mass_kg, residual="accel")
    assert "changed during the log: 0.44 at" in ds.meta["hover_thrust_source"]
    # the thrust the log's commands stand for: command / MPC_THR_HOVER as it was then
    t = ds["t_s"]
    r33 = np.interp(t, flight.t_s, np.cos(flight.roll_rad) * np.cos(flight.pitch_rad))
    cmd = np.interp(t, flight.t_s, flight.throttle)
    hover = np.where(t >= 8.0, 0.44, 0.40)
    np.testing.assert_allclose(ds["thrust_up_N"], cmd / hover * flight.mass_kg * G_M_S2 * r33, rtol=2e-4)


def test_a_log_without_a_thrust_command_names_every_source_tried(tmp_path, flight, capsys):
    path = tmp_path / "nothrust.ulg"
    px4_ulog(path, flight, layout="none")
    with pytest.raises(rt.RetrainError) as ei:
        rt.from_ulog(path)
    msg = str(ei.value)
    assert "has no thrust: tried vehicle_thrust_setpoint.xyz, actuator_controls_0.control[3], " \
           "vehicle_attitude_setpoint.thrust_body, vehicle_attitude_setpoint.thrust" in msg
    assert rt.main([str(path), "--out", str(tmp_path / "m.npz")]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "has no thrust: tried" in err


def test_broken_ulogs_answer_one_line(tmp_path, flight, capfd):
    raw = SITL.read_bytes()
    cases = {
        "truncated.ulg": raw[:3000],
        "garbage.ulg": np.random.default_rng(0).bytes(30000),
        "empty.ulg": b"",
    }
    for name, data in cases.items():
        p = tmp_path / name
        p.write_bytes(data)
        assert rt.main([str(p), "--out", str(tmp_path / "m.npz")]) == 2, name
        out, err = capfd.readouterr()
        assert out == "" and len(err.strip().splitlines()) == 1 and name in err and "Traceback" not in err, (name, err)
        assert err.startswith("companion retrain: error: px4 log"), err
    # NaN altitudes for a second: those rows go, counted; the rest trains
    p = tmp_path / "nan.ulg"
    px4_ulog(p, flight, layout="v1.13", nan_z=(6.0, 7.0))
    ds = rt.from_ulog(p, mass_kg=flight.mass_kg, residual="accel")
    r = ds.meta["log_report"]
    assert 95 <= r.dropped["no valid height above the ground"] <= 105
    assert not np.any((ds["t_s"] > 6.0) & (ds["t_s"] < 7.0))
    assert np.abs(_errors(ds, flight, "accel")).max() < 0.01
