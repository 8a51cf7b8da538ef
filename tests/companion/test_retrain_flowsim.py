"""``companion retrain`` on a recorded flowsim flight (``tests/data``: the
``.tlog`` and dataset CSV the companion wrote, flowsim's true residual
merged into the CSV), and on logs of four kinds combined into one training
set (that flight's CSV, the SITL ULog, an ArduPilot tlog and DataFlash log),
with the report per log that ``--report`` and ``--json`` give."""
from __future__ import annotations

import json
import lzma
import shutil
from pathlib import Path

import numpy as np
import pytest

from extramarks import needs_extra
from companion import retrain as rt
from flightcore.dataset import read as read_dataset
from tests.data.ardupilot_logs import ardupilot_tlog, dataflash_log
from tests.data.synthetic_flight import synthetic_flight

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.fixture(scope="module")
def flowsim(tmp_path_factory):
    """The recorded flight, decompressed: (tlog, csv)."""
    d = tmp_path_factory.mktemp("flowsim")
    out = []
    for name in ("flowsim-confined.tlog", "flowsim-confined.csv"):
        (d / name).write_bytes(lzma.decompress((DATA / (name + ".xz")).read_bytes()))
        out.append(d / name)
    shutil.copy(DATA / "flowsim-confined.csv.meta.json", d / "flowsim-confined.csv.meta.json")
    return tuple(out)


def test_the_tlog_gives_the_companions_own_residual_and_flowsims_truth(flowsim):
    tlog, csv = flowsim
    ds = rt.from_tlog(tlog)
    r = ds.meta["log_report"]
    assert r.autopilot == "PX4" and r.kind == "tlog"
    assert r.sources == {
        "altitude and climb rate": "LOCAL_POSITION_NED.z, vz", "attitude": "ATTITUDE_QUATERNION.q1..q4",
        "thrust": "ATTITUDE_TARGET.thrust", "hover thrust": "PARAM_VALUE MPC_THR_HOVER",
        "specific force": "HIGHRES_IMU.xacc, yacc, zacc", "armed": "HEARTBEAT.base_mode (safety armed)",
        "landed": "EXTENDED_SYS_STATE.landed_state",
        "height above ground": "altitude above where it stood (LOCAL_POSITION_NED, landed rows)",
        # PX4's ESTIMATOR_STATUS at 1 Hz: valid throughout, nothing dropped for it
        "estimate validity": "ESTIMATOR_STATUS.flags (VELOCITY_VERT, POS_VERT_ABS); stale after 3 s"}
    assert not any(k.startswith("estimate") for k in r.dropped)
    assert r.duration_s == pytest.approx(28.0, abs=0.5) and 20.0 < r.airborne_s < 23.0
    assert set(r.dropped) >= {"disarmed", "landed (the autopilot's land detector)"}
    # the companion's CSV has the residual it reconstructed in flight, and flowsim's truth
    c = read_dataset(csv)
    idx = np.searchsorted(np.round(c["t_s"], 3), np.round(ds["t_s"], 3))
    assert np.all(np.round(c["t_s"][idx], 3) == np.round(ds["t_s"], 3))
    mine, theirs, truth = ds["residual_N"], c["residual_N"][idx], c["residual_true_N"][idx]
    both = np.isfinite(mine) & np.isfinite(theirs)
    assert both.sum() > 0.95 * len(ds)
    # the same formula on the same telemetry: the same numbers
    np.testing.assert_allclose(mine[both], theirs[both], atol=1e-9)
    # and flowsim's residual on average: the confined scene pushes up near the
    # ground and under the ceiling, +0.2 to +0.5 m/s^2 over this flight
    m = ds.meta["mass_kg"]
    ok = np.isfinite(mine) & np.isfinite(truth)
    assert abs(mine[ok].mean() - truth[ok].mean()) / m < 0.05
    assert 0.2 < r.residual_mean_m_s2 < 0.5 and r.residual_std_m_s2 < 0.6
    # airborne only: nothing within min_height of where it stood
    assert ds["z_up_m"].min() > np.nanmedian(c["z_up_m"][c["phase"] <= 2]) + 0.05


def test_the_csv_keeps_the_phases_the_companion_trains_on(flowsim):
    _, csv = flowsim
    ds = rt.from_csv(csv)
    r = ds.meta["log_report"]
    assert r.sources["airborne"] == "the companion's phase column (SETTLING, TRACKING)"
    assert r.rows == 2000 and r.dropped == {"not in a flown phase (arming, climbing, landing...)": 801}
    truth = ds["residual_true_N"]
    ok = np.isfinite(truth) & np.isfinite(ds["residual_N"])
    assert abs(np.mean(ds["residual_N"][ok] - truth[ok])) / 3.3 < 0.05


@needs_extra("pyulog")
def test_logs_of_four_kinds_train_one_readout_with_a_report_per_log(flowsim, tmp_path, capsys):
    _, csv = flowsim
    ulg = DATA / "px4-sitl-takeoff-land.ulg"
    binlog, tlog = tmp_path / "ardupilot.bin", tmp_path / "ardupilot.tlog"
    flight = synthetic_flight()
    binlog.write_bytes(dataflash_log(flight).binary())
    ardupilot_tlog(tlog, flight)
    out = tmp_path / "m.npz"
    logs = [str(p) for p in (tlog, csv, ulg, binlog)]
    assert rt.main(logs + ["--out", str(out), "--report", "--force"]) == 0
    text = capsys.readouterr().out
    blocks = text.split("\n/")  # one block per log, each from its path line
    assert len([b for b in blocks if "  kind: " in b]) == 4
    for want in ("kind: tlog, ArduPilot", "kind: csv, companion", "kind: ulog, PX4, version v1.15.0 (development)",
                 "kind: dataflash, ArduPilot, version ArduCopter V4.5.7", "thrust: VFR_HUD.throttle",
                 "thrust: vehicle_thrust_setpoint.xyz", "thrust: CTUN.ThO", "airborne 6.6 s (661 of 3101 samples at 100 Hz)",
                 "hover thrust: hover_thrust_estimate (converged median) = 0.4901", "validation: NRMSE"):
        assert want in text, (want, text)
    assert text.count("  residual: ") == 4 and text.count("  validation: ") == 4
    # the time split validates on the last third of all rows: the first logs only fit
    assert "tlog, ArduPilot" in blocks[0] and "none of its rows is in the validation part" in blocks[0]
    # --split per-log validates on the last third of each
    assert rt.main(logs + ["--out", str(out), "--json", "--force", "--split", "per-log"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["split"] == "per-log"
    assert rep["source_kinds"] == ["csv", "dataflash", "tlog", "ulog"]
    assert rep["n_samples"] == sum(s["rows"] for s in rep["sources"])
    for s in rep["sources"]:
        for k in ("kind", "version", "duration_s", "airborne_s", "rate_hz", "sources", "dropped",
                  "residual_mean_m_s2", "residual_std_m_s2", "validation"):
            assert k in s, (k, s["path"])
        assert s["validation"]["n_train"] + s["validation"]["n_validate"] <= s["rows"]
    v = {s["kind"]: s["validation"] for s in rep["sources"]}
    for kind, x in v.items():  # a third of each log's rows, less its gaps
        rows = next(s["rows"] for s in rep["sources"] if s["kind"] == kind)
        assert 0.25 * rows < x["n_validate"] <= rows / 3 + 1 and np.isfinite(x["nrmse"]), (kind, x, rows)
    assert sum(x["n_validate"] for x in v.values()) == rep["n_validate"]
    sitl = next(s for s in rep["sources"] if s["kind"] == "ulog")
    # a simulator without ground effect: residual about zero, spread about 0.07 m/s^2
    assert abs(sitl["residual_mean_m_s2"]) < 0.05 and abs(sitl["residual_std_m_s2"] - 0.07) < 0.05
