"""``companion retrain LOG... --out MODEL.npz``: fit a readout from recorded flights.

The training set comes from any mix of

- the companion's own dataset CSV (``flightcore.dataset`` format, ``.csv``),
- a MAVLink telemetry log (``.tlog``, as :mod:`companion.link` writes it:
  LOCAL_POSITION_NED, ATTITUDE_QUATERNION, ATTITUDE_TARGET, HIGHRES_IMU),
- a PX4 ULog (``.ulg``: vehicle_local_position, vehicle_thrust_setpoint,
  vehicle_attitude, hover_thrust_estimate, vehicle_acceleration,
  vehicle_land_detected).

Logs are turned into the dataset's columns (world ENU, z up, SI; the logs
are NED/FRD by definition, converted in one place, :func:`log_ned_to_enu`)
and the residual target is reconstructed by the same formulas the companion uses in
flight (:mod:`flightcore.dataset`): the velocity difference
``m((vz[k+1] - vz[k])/Ts + g) - f_u[k]`` or the accelerometer variant
``m(a_z + g) - f_u``. The readout is fitted through the default reservoir of
the chosen predictor on the first two thirds of the rows (time order) and
validated on the last third; the saved ``.npz`` loads with
``PRCPredictor.load`` (and so in the daemon).

PX4 logs: the thrust setpoint (body FRD, normalised) is rotated to the world
frame with vehicle_attitude and scaled by the *converged* hover-thrust
estimate (median of the in-air estimates once their variance is small), not
the instantaneous one. All topics are interpolated onto a uniform grid
(100 Hz by default). Only rows in the air are kept: not ``landed``
(vehicle_land_detected) *and* clear of the ground by ``min_height_m``
(distance to ground, else altitude above the landed altitude): PX4 clears
``landed`` as the motors spin up on the ground and sets it again seconds
after touchdown, and the ground's reaction force would otherwise dominate the
residual.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from flightcore import frames
from flightcore.dataset import COLUMNS, TARGET_COLUMN, Dataset, DatasetError, read as read_dataset, training_pairs
from flightcore.residual import residual_accelerometer, residual_velocity_difference, thrust_up_from_norm
from flightcore.constants import G_M_S2
from flightcore.vehicle import P600_MASS_KG
from reservoir.registry import MODEL_FILE_PREDICTORS

__all__ = [
    "RetrainError",
    "ModelRejected",
    "SOURCE_KINDS",
    "source_kind",
    "from_csv",
    "from_tlog",
    "from_ulog",
    "load_training_set",
    "retrain",
    "main",
]

SOURCE_KINDS = {".csv": "csv", ".tlog": "tlog", ".ulg": "ulog"}
RESIDUAL_METHODS = ("velocity", "accel")
DEFAULT_MASS_KG = P600_MASS_KG
DEFAULT_HOVER_THRUST = 0.5
# hover_thrust_estimate counts as converged below this variance (or twice the
# smallest variance the log reaches, whichever is larger)
HOVER_VAR_CONVERGED = 1e-5
# companion dataset rows worth training on: the phases the refit manager uses
TRAIN_PHASES = ("SETTLING", "TRACKING")


class RetrainError(ValueError):
    """A log cannot be turned into a training set (names the file and what it lacks)."""


class ModelRejected(RetrainError):
    """The fitted model failed its own validation; it was not written (``force`` writes it anyway)."""


# inputs and targets beyond these are no flight of a multicopter (a log's
# garbage, e.g. 1e308): such rows are dropped like NaN ones
PHYSICAL_LIMITS = {"vz_up_m_s": 100.0, "thrust_up_N": 1e5, "z_up_m": 1e5, TARGET_COLUMN: 1e5}


def source_kind(path: str | os.PathLike) -> str:
    """"csv", "tlog" or "ulog" from the file name; RetrainError otherwise."""
    suffix = Path(path).suffix.lower()
    try:
        return SOURCE_KINDS[suffix]
    except KeyError:
        raise RetrainError(
            f"{path}: unknown log type {suffix or '(no extension)'!r}; "
            f"expected a dataset .csv, a MAVLink .tlog or a PX4 .ulg"
        ) from None


def _check_method(residual: str) -> None:
    if residual not in RESIDUAL_METHODS:
        raise RetrainError(f"residual method must be one of {RESIDUAL_METHODS}, not {residual!r}")


def _full_columns(cols: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """Every dataset column (NaN where unknown), the dataset's order first."""
    out = {k: np.asarray(cols[k], dtype=np.float64) if k in cols else np.full(n, np.nan) for k in COLUMNS}
    for k, v in cols.items():
        if k not in out:
            out[k] = np.asarray(v, dtype=np.float64)
    return out


def _select(ds: Dataset, keep: np.ndarray) -> Dataset:
    """Rows ``keep`` of ``ds`` plus finite inputs; a target that would span a
    removed row is invalidated (the first row of each kept run gets a NaN
    residual, so the row before it in the result has no target)."""
    U = ds.inputs
    keep = np.asarray(keep, dtype=bool) & np.all(np.isfinite(U), axis=1)
    idx = np.flatnonzero(keep)
    cols = {k: v[idx].copy() for k, v in ds.columns.items()}
    if len(idx):
        starts = np.ones(len(idx), dtype=bool)  # a removed row just before
        starts[0] = idx[0] != 0
        starts[1:] = np.diff(idx) != 1
        cols[TARGET_COLUMN][starts] = np.nan
    meta = dict(ds.meta)
    meta["rows_dropped"] = int(len(keep) - len(idx)) + int(meta.get("rows_dropped", 0))
    meta["segments"] = int(np.count_nonzero(starts) + (idx[0] == 0)) if len(idx) else 0
    return Dataset(cols, meta)


def _residual_stats(ds: Dataset) -> dict:
    r = ds.columns[TARGET_COLUMN]
    r = r[np.isfinite(r)]
    m = float(ds.meta.get("mass_kg", math.nan))
    if not len(r):
        return {"residual_mean_N": math.nan, "residual_std_N": math.nan,
                "residual_mean_m_s2": math.nan, "residual_std_m_s2": math.nan}
    return {
        "residual_mean_N": float(r.mean()),
        "residual_std_N": float(r.std()),
        "residual_mean_m_s2": float(r.mean() / m),
        "residual_std_m_s2": float(r.std() / m),
    }


# ----------------------------------------------------------------- CSV

def from_csv(path: str | os.PathLike) -> Dataset:
    """The companion's (or flowsim's) dataset CSV, its in-air training rows.

    With a ``phase`` column (the companion's), only the SETTLING and TRACKING
    rows are kept, as the refit manager does; the recorded residual is used
    as it is.
    """
    ds = read_dataset(path)
    ds.require(("vz_up_m_s", "thrust_up_N", "z_up_m", TARGET_COLUMN))
    n = len(ds)
    meta = dict(ds.meta)
    meta.update(source=str(path), kind="csv")
    meta.setdefault("mass_kg", DEFAULT_MASS_KG)
    full = Dataset(_full_columns(ds.columns, n), meta)
    keep = np.ones(n, dtype=bool)
    if "phase" in ds.columns:
        from .flight import PHASE_CODES, Phase

        codes = [PHASE_CODES[Phase[p]] for p in TRAIN_PHASES]
        keep = np.isin(ds.columns["phase"], codes)
    return _select(full, keep)


# ----------------------------------------------------------------- MAVLink .tlog

@dataclass(frozen=True)
class LogENU:
    """A log's kinematics in the dataset's frame (world ENU, body FLU), per row."""

    z_up_m: np.ndarray
    vz_up_m_s: np.ndarray
    r33_enu_flu: np.ndarray  # world-up component of body up: cos of the tilt
    up: dict  # name -> world-up component of that body-FRD vector


def log_ned_to_enu(z_ned_m, vz_ned_m_s, q_ned_frd, **frd_vectors) -> LogENU:
    """The one place where a log's NED/FRD quantities (a .tlog's MAVLink
    messages, a .ulg's uORB topics: NED by definition) become the dataset's
    world-ENU ones: the altitude and climb rate up, ``r33_enu_flu`` of the
    attitude quaternions ``q_ned_frd`` (T, 4), and the world-up component of
    each body-FRD vector given by name, (T, 3) each (the accelerometer's
    specific force, PX4's thrust setpoint)."""
    q = np.asarray(q_ned_frd, dtype=np.float64)
    return LogENU(z_up_m=-np.asarray(z_ned_m, dtype=np.float64), vz_up_m_s=-np.asarray(vz_ned_m_s, dtype=np.float64),
                  r33_enu_flu=frames.r33_enu_flu(q),
                  up={name: frames.frd_to_up(q, v) for name, v in frd_vectors.items()})


def _interp(t_grid: np.ndarray, t: np.ndarray, x: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Linear interpolation onto ``t_grid``; NaN outside the samples or where
    the nearest sample is farther than ``max_gap_s``."""
    if len(t) < 2:
        return np.full(len(t_grid), np.nan)
    out = np.interp(t_grid, t, x, left=np.nan, right=np.nan)
    j = np.clip(np.searchsorted(t, t_grid), 1, len(t) - 1)
    near = np.minimum(np.abs(t_grid - t[j - 1]), np.abs(t[j] - t_grid))
    out[near > max_gap_s] = np.nan
    return out


def _interp_quat(t_grid: np.ndarray, t: np.ndarray, q: np.ndarray, max_gap_s: float) -> np.ndarray:
    q = np.array(q, dtype=np.float64)
    # one hemisphere, so that componentwise interpolation does not pass through 0
    flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    flips[flips == 0] = 1
    q[1:] *= np.cumprod(flips)[:, None]
    qi = np.column_stack([_interp(t_grid, t, q[:, i], max_gap_s) for i in range(4)])
    return qi / np.linalg.norm(qi, axis=1, keepdims=True)


def _hold(t_grid: np.ndarray, t: np.ndarray, x: np.ndarray, before=np.nan) -> np.ndarray:
    """The last value at or before each grid time (``before`` earlier)."""
    j = np.searchsorted(t, t_grid, side="right") - 1
    out = np.where(j >= 0, np.asarray(x, dtype=np.float64)[np.clip(j, 0, None)], before)
    return out


def _unique_sorted(t: np.ndarray, *cols: np.ndarray):
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = np.diff(t) > 0
    return (t[keep],) + tuple(np.asarray(c)[order][keep] for c in cols)


def from_tlog(
    path: str | os.PathLike,
    *,
    mass_kg: float = DEFAULT_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    max_gap_s: float = 0.05,
) -> Dataset:
    """Rebuild the companion's columns from a MAVLink .tlog.

    One row per LOCAL_POSITION_NED of the autopilot (the companion's tick);
    attitude, thrust and IMU are interpolated onto those times (NaN farther
    than ``max_gap_s`` from a sample). The hover thrust is ``hover_thrust``
    when given, else the log's PARAM_VALUE MPC_THR_HOVER, else 0.5. Rows the
    autopilot reports on the ground (EXTENDED_SYS_STATE) are dropped when it
    is in the log. The feedback's share of the thrust is unknown in a tlog
    (the setpoints carry reference plus feedforward), so ``thrust_fb_up_N`` is
    NaN and the total thrust is the reservoir's input.
    """
    _check_method(residual)
    path = Path(path)
    if not path.is_file():
        raise RetrainError(f"{path}: no such file")
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    wanted = ["LOCAL_POSITION_NED", "ATTITUDE_QUATERNION", "ATTITUDE_TARGET", "HIGHRES_IMU",
              "PARAM_VALUE", "EXTENDED_SYS_STATE", "HEARTBEAT"]
    rows: dict[str, list] = {k: [] for k in wanted}
    try:
        conn = mavutil.mavlink_connection(str(path), dialect="common", robust_parsing=True)
    except Exception as exc:
        raise RetrainError(f"mavlink log {path}: cannot be opened ({exc})") from None
    try:
        while True:
            try:
                msg = conn.recv_match(type=wanted, blocking=False)
            except Exception:  # a malformed frame: skip it
                continue
            if msg is None:
                break
            rows[msg.get_type()].append(msg)
    finally:
        conn.close()

    lpos = rows["LOCAL_POSITION_NED"]
    if not lpos:
        raise RetrainError(f"mavlink log {path} lacks message LOCAL_POSITION_NED (no telemetry to rebuild)")
    # the autopilot: the (system, component) sending the most LOCAL_POSITION_NED
    ids = [(m.get_srcSystem(), m.get_srcComponent()) for m in lpos]
    src = max(set(ids), key=ids.count)

    def mine(name):
        return [m for m in rows[name] if (m.get_srcSystem(), m.get_srcComponent()) == src]

    att, tgt, imu = mine("ATTITUDE_QUATERNION"), mine("ATTITUDE_TARGET"), mine("HIGHRES_IMU")
    need = {"ATTITUDE_QUATERNION": att, "ATTITUDE_TARGET": tgt}
    if residual == "accel":
        need["HIGHRES_IMU"] = imu
    missing = [k for k, v in need.items() if not v]
    if missing:
        raise RetrainError(f"mavlink log {path} lacks message(s) {', '.join(missing)} from system {src[0]}")

    hover_source = "argument"
    if hover_thrust is None:
        hov = [m.param_value for m in mine("PARAM_VALUE")
               if (m.param_id if isinstance(m.param_id, str) else m.param_id.decode()).rstrip("\x00") == "MPC_THR_HOVER"]
        if hov:
            hover_thrust, hover_source = float(hov[-1]), "PARAM_VALUE MPC_THR_HOVER"
        else:
            hover_thrust, hover_source = DEFAULT_HOVER_THRUST, "default"
    if not 0 < hover_thrust < 1:
        raise RetrainError(f"mavlink log {path}: hover thrust {hover_thrust} is not in (0, 1)")

    arr = np.array([(m.time_boot_ms * 1e-3, m.z, m.vz) for m in lpos
                    if (m.get_srcSystem(), m.get_srcComponent()) == src], dtype=np.float64)
    t, z_ned, vz_ned = _unique_sorted(arr[:, 0], arr[:, 1], arr[:, 2])
    n = len(t)
    a = np.array([(m.time_boot_ms * 1e-3, m.q1, m.q2, m.q3, m.q4) for m in att], dtype=np.float64)
    ta, qa = _unique_sorted(a[:, 0], a[:, 1:])
    q = _interp_quat(t, ta, qa, max_gap_s)
    body = {}
    if imu:
        im = np.array([(m.time_usec * 1e-6, m.xacc, m.yacc, m.zacc) for m in imu], dtype=np.float64)
        ti, acc = _unique_sorted(im[:, 0], im[:, 1:])
        body["specific_force"] = np.column_stack([_interp(t, ti, acc[:, i], max_gap_s) for i in range(3)])
    enu = log_ned_to_enu(z_ned, vz_ned, q, **body)
    th = np.array([(m.time_boot_ms * 1e-3, m.thrust) for m in tgt], dtype=np.float64)
    tt, thr = _unique_sorted(th[:, 0], th[:, 1])
    thrust_norm = _interp(t, tt, thr, max_gap_s)
    thrust_up = thrust_up_from_norm(thrust_norm, hover_thrust, mass_kg, enu.r33_enu_flu)
    az_up = enu.up["specific_force"] - G_M_S2 if imu else np.full(n, np.nan)
    vz_up = enu.vz_up_m_s
    res = np.full(n, np.nan)
    if residual == "velocity":
        dt = np.diff(t)
        r = residual_velocity_difference(vz_up[:-1], vz_up[1:], thrust_up[:-1], mass_kg, dt)
        r[~((dt > 0) & (dt <= max_gap_s))] = np.nan
        res[:-1] = r
    else:
        res = residual_accelerometer(az_up, thrust_up, mass_kg)
    cols = {"t_s": t, "z_up_m": enu.z_up_m, "vz_up_m_s": vz_up, "az_up_m_s2": az_up,
            "thrust_norm": thrust_norm, "thrust_up_N": thrust_up, TARGET_COLUMN: res}
    keep = np.ones(n, dtype=bool)
    ext = mine("EXTENDED_SYS_STATE")
    if ext:
        e = np.array([(m._timestamp, m.landed_state) for m in ext], dtype=np.float64)
        # EXTENDED_SYS_STATE has no vehicle time: place it by the tlog's stamps
        lp_wall = np.array([m._timestamp for m in lpos if (m.get_srcSystem(), m.get_srcComponent()) == src])
        lp_t = np.array([m.time_boot_ms * 1e-3 for m in lpos if (m.get_srcSystem(), m.get_srcComponent()) == src])
        offset = float(np.median(lp_wall - lp_t))
        state = _hold(t, e[:, 0] - offset, e[:, 1], before=0)
        keep = state != mavutil.mavlink.MAV_LANDED_STATE_ON_GROUND
    meta = {"source": str(path), "kind": "tlog", "mass_kg": mass_kg, "hover_thrust_norm": hover_thrust,
            "hover_thrust_source": hover_source, "residual_method": residual, "system_id": src[0]}
    return _select(Dataset(_full_columns(cols, n), meta), keep)


# ----------------------------------------------------------------- PX4 .ulg

def _ulog_topic(ulog, path, name: str, fields: Sequence[str]) -> dict[str, np.ndarray]:
    """Topic ``name`` (instance 0) with ``fields``; RetrainError naming what lacks."""
    ds = [d for d in ulog.data_list if d.name == name]
    if not ds:
        raise RetrainError(f"px4 log {path} lacks topic {name}")
    d = min(ds, key=lambda d: d.multi_id).data
    missing = [f for f in fields if f not in d]
    if missing:
        raise RetrainError(f"px4 log {path}: topic {name} lacks field(s) {', '.join(missing)}")
    if len(d["timestamp"]) < 2:
        raise RetrainError(f"px4 log {path}: topic {name} has fewer than 2 samples")
    return d


def _ulog_time(d: dict) -> np.ndarray:
    """Sample time in seconds: ``timestamp_sample`` where the topic has it."""
    ts = d.get("timestamp_sample")
    t = d["timestamp"] if ts is None or not np.all(ts > 0) else ts
    return np.asarray(t, dtype=np.float64) * 1e-6


def converged_hover_thrust(t_s, hover, var, valid=None, in_air=None) -> float:
    """A robust converged value of PX4's hover-thrust estimate.

    The median of the estimates that are valid, in the air and whose variance
    is small: below ``HOVER_VAR_CONVERGED`` or twice the smallest variance
    reached, whichever is larger. NaN when there is none.
    """
    hover = np.asarray(hover, dtype=np.float64)
    var = np.asarray(var, dtype=np.float64)
    ok = np.isfinite(hover) & np.isfinite(var) & (hover > 0) & (hover < 1)
    if valid is not None:
        ok &= np.asarray(valid) > 0
    if in_air is not None:
        ok &= np.asarray(in_air, dtype=bool)
    if not ok.any():
        return math.nan
    thr = max(HOVER_VAR_CONVERGED, 2.0 * float(var[ok].min()))
    sel = ok & (var <= thr)
    return float(np.median(hover[sel]))


def from_ulog(
    path: str | os.PathLike,
    *,
    mass_kg: float = DEFAULT_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
) -> Dataset:
    """Rebuild the dataset's columns from a PX4 ULog, in-air rows only.

    Topics: vehicle_local_position (z, vz, dist_bottom), vehicle_attitude (q),
    vehicle_thrust_setpoint (xyz, body FRD, normalised), hover_thrust_estimate
    (unless ``hover_thrust`` is given), vehicle_acceleration (accel variant;
    filled in when present) and vehicle_land_detected (when present). They are
    interpolated onto a uniform ``rate_hz`` grid. The thrust's world-up
    component is scaled by the converged hover-thrust estimate (see
    :func:`converged_hover_thrust`) times the weight ``mass_kg * g``. Rows are
    kept while not landed and at least ``min_height_m`` above the ground (by
    distance to ground where PX4 flags it valid in the air, else altitude above the
    landed altitude).
    """
    _check_method(residual)
    path = Path(path)
    if not path.is_file():
        raise RetrainError(f"{path}: no such file")
    if not rate_hz > 0:
        raise RetrainError("rate_hz must be > 0")
    try:
        from pyulog import ULog
    except ImportError:
        raise RetrainError("reading PX4 .ulg logs needs pyulog: pip install 'prc-companion[ulog]'") from None
    topics = ["vehicle_local_position", "vehicle_attitude", "vehicle_thrust_setpoint",
              "hover_thrust_estimate", "vehicle_acceleration", "vehicle_land_detected"]
    try:
        ulog = ULog(str(path), topics)
    except Exception as exc:
        raise RetrainError(f"px4 log {path}: not a readable ULog ({exc})") from None
    lp = _ulog_topic(ulog, path, "vehicle_local_position", ["timestamp", "z", "vz"])
    att = _ulog_topic(ulog, path, "vehicle_attitude", ["timestamp"] + [f"q[{i}]" for i in range(4)])
    ts = _ulog_topic(ulog, path, "vehicle_thrust_setpoint", ["timestamp"] + [f"xyz[{i}]" for i in range(3)])
    hte = None
    if hover_thrust is None:
        hte = _ulog_topic(ulog, path, "hover_thrust_estimate", ["timestamp", "hover_thrust", "hover_thrust_var"])
    have = {d.name for d in ulog.data_list}
    va = None
    if residual == "accel" or "vehicle_acceleration" in have:
        va = _ulog_topic(ulog, path, "vehicle_acceleration", ["timestamp"] + [f"xyz[{i}]" for i in range(3)])
    ld = None
    if "vehicle_land_detected" in have:
        ld = _ulog_topic(ulog, path, "vehicle_land_detected", ["timestamp", "landed"])

    def gap(t):  # interpolate across up to three missed samples
        return max(0.05, 3.0 * float(np.median(np.diff(t))))

    t_lp, z_ned, vz_ned = _unique_sorted(_ulog_time(lp), lp["z"], lp["vz"])
    t_at, q_at = _unique_sorted(_ulog_time(att), np.column_stack([att[f"q[{i}]"] for i in range(4)]))
    t_ts, T_b = _unique_sorted(_ulog_time(ts), np.column_stack([ts[f"xyz[{i}]"] for i in range(3)]))
    t0 = max(t_lp[0], t_at[0], t_ts[0])
    t1 = min(t_lp[-1], t_at[-1], t_ts[-1])
    if not t1 > t0:
        raise RetrainError(f"px4 log {path}: local position, attitude and thrust setpoint do not overlap in time")
    dt = 1.0 / rate_hz
    grid = t0 + dt * np.arange(int(math.floor((t1 - t0) / dt)) + 1)
    n = len(grid)

    q = _interp_quat(grid, t_at, q_at, gap(t_at))
    Tg = np.column_stack([_interp(grid, t_ts, T_b[:, i], gap(t_ts)) for i in range(3)])
    body = {"thrust": Tg}
    if va is not None:
        t_va, A = _unique_sorted(_ulog_time(va), np.column_stack([va[f"xyz[{i}]"] for i in range(3)]))
        body["specific_force"] = np.column_stack([_interp(grid, t_va, A[:, i], gap(t_va)) for i in range(3)])
    enu = log_ned_to_enu(_interp(grid, t_lp, z_ned, gap(t_lp)), _interp(grid, t_lp, vz_ned, gap(t_lp)), q, **body)
    z_up, vz_up = enu.z_up_m, enu.vz_up_m_s
    thrust_norm = np.linalg.norm(Tg, axis=1)  # the collective command
    thrust_up_norm = enu.up["thrust"]  # its world-up component

    # where the vehicle is: landed flag (held), height above the ground
    landed = np.zeros(n, dtype=bool)
    if ld is not None:
        t_ld, landed_v = _unique_sorted(np.asarray(ld["timestamp"], dtype=np.float64) * 1e-6, ld["landed"])
        landed = _hold(grid, t_ld, landed_v, before=1) > 0
    # distance to ground where PX4 says it is valid in the air (a range
    # finder), else the altitude above where the vehicle stood
    height, height_source = z_up.copy(), "z"
    if "dist_bottom" in lp and "dist_bottom_valid" in lp:
        t_b, db, db_ok = _unique_sorted(_ulog_time(lp), lp["dist_bottom"], lp["dist_bottom_valid"])
        ok_air = _hold(grid, t_b, db_ok, before=0)[~landed] > 0
        if ok_air.size and ok_air.mean() > 0.5:
            height = _interp(grid, t_b[db_ok > 0], db[db_ok > 0], gap(t_b))
            height_source = "dist_bottom"
    ground = height[landed & np.isfinite(height)]
    ground_level = float(np.median(ground)) if len(ground) else float(np.nanpercentile(height, 5))
    in_air = ~landed & (height > ground_level + min_height_m)
    if not in_air.any():
        raise RetrainError(f"px4 log {path}: the vehicle is never in the air "
                           f"(not landed and {min_height_m:g} m above the ground)")

    hover_source = "argument"
    if hover_thrust is None:
        th = _ulog_time(hte)
        in_air_h = np.ones(len(th), dtype=bool)
        if ld is not None:
            in_air_h = _hold(th, t_ld, landed_v, before=1) == 0
        hover_thrust = converged_hover_thrust(th, hte["hover_thrust"], hte["hover_thrust_var"],
                                              hte.get("valid"), in_air_h)
        if not math.isfinite(hover_thrust):
            raise RetrainError(f"px4 log {path}: topic hover_thrust_estimate has no valid in-air estimate; "
                               f"give the hover thrust (--hover-thrust)")
        hover_source = "hover_thrust_estimate (converged median)"
    if not 0 < hover_thrust < 1:
        raise RetrainError(f"px4 log {path}: hover thrust {hover_thrust} is not in (0, 1)")
    thrust_up = thrust_up_from_norm(thrust_up_norm, hover_thrust, mass_kg, 1.0)

    # the specific force's world-up component, gravity removed
    az_up = enu.up["specific_force"] - G_M_S2 if va is not None else np.full(n, np.nan)
    res = np.full(n, np.nan)
    if residual == "velocity":
        res[:-1] = residual_velocity_difference(vz_up[:-1], vz_up[1:], thrust_up[:-1], mass_kg, dt)
    else:
        res = residual_accelerometer(az_up, thrust_up, mass_kg)
    cols = {"t_s": grid, "z_up_m": z_up, "vz_up_m_s": vz_up, "az_up_m_s2": az_up,
            "thrust_norm": thrust_norm, "thrust_up_N": thrust_up,
            # PX4 flew its own setpoints: no feedforward, the feedback's thrust is the total
            "thrust_fb_up_N": thrust_up, TARGET_COLUMN: res}
    meta = {"source": str(path), "kind": "ulog", "mass_kg": mass_kg, "hover_thrust_norm": hover_thrust,
            "hover_thrust_source": hover_source, "residual_method": residual, "rate_hz": rate_hz,
            "in_air_height_source": height_source, "ground_level_m": ground_level,
            "min_height_m": min_height_m}
    return _select(Dataset(_full_columns(cols, n), meta), in_air)


# ----------------------------------------------------------------- all of them

def load_training_set(
    paths: Iterable[str | os.PathLike],
    *,
    mass_kg: float = DEFAULT_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
) -> Dataset:
    """One dataset from any mix of .csv, .tlog and .ulg files, in the given order.

    The result's ``meta["sources"]`` lists each file with its kind, rows,
    hover thrust and residual statistics. No target spans two files.
    """
    paths = list(paths)
    if not paths:
        raise RetrainError("no logs given")
    parts, sources = [], []
    for p in paths:
        kind = source_kind(p)
        if not Path(p).is_file():
            raise RetrainError(f"{p}: no such file")
        if kind == "csv":
            try:
                ds = from_csv(p)
            except DatasetError as exc:
                raise RetrainError(str(exc)) from None
            except UnicodeDecodeError:
                raise RetrainError(f"{p}: not a dataset CSV (binary, not UTF-8 text)") from None
            except ValueError as exc:
                raise RetrainError(f"{p}: not a readable dataset CSV ({exc})") from None
        elif kind == "tlog":
            ds = from_tlog(p, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual)
        else:
            ds = from_ulog(p, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual,
                           rate_hz=rate_hz, min_height_m=min_height_m)
        if len(ds) == 0:
            raise RetrainError(f"{p}: no usable rows (in the air, with finite inputs)")
        ds.columns[TARGET_COLUMN][0] = np.nan  # the previous file's last row has no target here
        info = {"path": str(p), "kind": kind, "rows": len(ds)}
        for k in ("mass_kg", "hover_thrust_norm", "hover_thrust_source", "residual_method", "rows_dropped", "segments"):
            if k in ds.meta:
                info[k] = ds.meta[k]
        info.update(_residual_stats(ds))
        parts.append(ds)
        sources.append(info)
    out = Dataset.concat(parts) if len(parts) > 1 else parts[0]
    out.meta = {"sources": sources, "mass_kg": parts[0].meta.get("mass_kg", mass_kg)}
    return out


def retrain(
    paths: Iterable[str | os.PathLike] | None = None,
    out: str | os.PathLike | None = None,
    *,
    dataset: Dataset | None = None,
    predictor: str = "prc",
    train_fraction: float = 2.0 / 3.0,
    fit_all: bool = False,
    mass_kg: float = DEFAULT_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
    alpha: float | str | None = None,
    check: bool = False,
    force: bool = False,
    max_nrmse: float = 1.0,
) -> dict:
    """Fit the readout of ``predictor``'s default reservoir and validate it.

    The first ``train_fraction`` of the rows (time order) train, the rest
    validate (``alpha``: the ridge penalty, default the predictor's): the reservoir runs through all rows from rest, so the
    validation rows see the state the training rows left. The saved model
    (``out``) is the one validated, or, with ``fit_all``, one refitted on all
    rows afterwards. Returns a report: n_samples (rows), n_train and
    n_validate (fitted / scored pairs), nrmse and rmse_N on validation,
    rmse_train_N, nrmse_last_known (predicting the last residual known at
    t_k, for comparison), fit_s, source kinds and the sources.

    With ``check``, the model must pass its own validation before it is
    written: validation NRMSE below ``max_nrmse`` (1: no better than the
    mean) and the checks the companion makes when it loads a model
    (:func:`companion.modelcheck.validate_model`: finite weights, predictions
    inside the vehicle's weight). A failure raises :class:`ModelRejected`
    and writes nothing, unless ``force``; ``report["validation"]`` lists the
    failures ([] when it passed).
    """
    from reservoir.registry import make_predictor
    from reservoir.tasks import nrmse as _nrmse

    if predictor not in MODEL_FILE_PREDICTORS:
        raise RetrainError(f"predictor must be {' or '.join(MODEL_FILE_PREDICTORS)}, not {predictor!r}")
    if not 0 < train_fraction < 1:
        raise RetrainError("train_fraction must be in (0, 1)")
    if dataset is None:
        if paths is None:
            raise RetrainError("give the logs (paths) or a dataset")
        dataset = load_training_set(paths, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual,
                                    rate_hz=rate_hz, min_height_m=min_height_m)
    cols = dataset.columns
    with np.errstate(invalid="ignore"):
        wild = np.zeros(len(dataset), dtype=bool)
        for k, lim in PHYSICAL_LIMITS.items():
            if k in cols:
                wild |= np.abs(cols[k]) > lim
    if wild.any():
        dataset = _select(dataset, ~wild)
        dataset.meta["rows_out_of_physical_range"] = int(wild.sum())
    U, y, valid = training_pairs(dataset)
    if not np.all(np.isfinite(U)):
        dataset = _select(dataset, np.ones(len(dataset), dtype=bool))
        U, y, valid = training_pairs(dataset)
    n = len(U)
    n_tr = int(round(n * train_fraction))
    y_fit = np.where(valid, y, np.nan)
    pred = make_predictor(predictor) if alpha is None else make_predictor(predictor, alpha=alpha)
    washout = pred.washout
    fit_rows = valid[:n_tr].copy()
    fit_rows[:washout] = False
    val_rows = valid[n_tr:]
    if fit_rows.sum() < 10 or val_rows.sum() < 2:
        wild_n = dataset.meta.get("rows_out_of_physical_range", 0)
        raise RetrainError(f"too few usable rows to fit and validate ({int(valid.sum())} pairs of {n} rows"
                           + (f"; {wild_n} rows dropped with values out of any physical range" if wild_n else "")
                           + ")")
    t0 = time.perf_counter()
    pred.fit(U[:n_tr], y_fit[:n_tr])
    fit_s = time.perf_counter() - t0
    R = pred.collect_features(U)
    yhat = pred.readout.predict(R).reshape(-1)
    yv, pv = y[n_tr:][val_rows], yhat[n_tr:][val_rows]
    yt, pt = y[:n_tr][fit_rows], yhat[:n_tr][fit_rows]
    # the last residual known when predicting at t_k is residual_N[k-1]
    r = dataset.columns[TARGET_COLUMN]
    last = np.full(n, np.nan)
    last[1:] = r[:-1]
    lv = last[n_tr:][val_rows]
    okl = np.isfinite(lv)
    report = {
        "predictor": predictor,
        "alpha": pred.alpha,
        "residual": residual,
        "n_samples": int(n),
        "n_pairs": int(valid.sum()),
        "n_train": int(fit_rows.sum()),
        "n_validate": int(val_rows.sum()),
        "nrmse": _nrmse(yv, pv),
        "rmse_N": float(np.sqrt(np.mean((yv - pv) ** 2))),
        "rmse_train_N": float(np.sqrt(np.mean((yt - pt) ** 2))),
        "nrmse_last_known": _nrmse(yv[okl], lv[okl]) if okl.sum() > 1 else math.nan,
        "target_std_validate_N": float(np.std(yv)),
        # NRMSE 1 is what predicting the validation mean scores
        "better_than_mean": bool(_nrmse(yv, pv) < 1.0),
        "fit_s": fit_s,
        "source_kinds": sorted({s["kind"] for s in dataset.meta.get("sources", [])}),
        "sources": dataset.meta.get("sources", []),
        "saved_fit": "all" if fit_all else "train",
        "model": None,
    }
    if fit_all:
        t0 = time.perf_counter()
        pred.fit(U, y_fit)
        report["fit_all_s"] = time.perf_counter() - t0
    if check:
        from .modelcheck import ModelError, validate_model

        problems = []
        if not report["nrmse"] < max_nrmse:
            problems.append(f"validation NRMSE {report['nrmse']:.3g} >= {max_nrmse:g}"
                            + (", no better than predicting the mean" if max_nrmse == 1.0 else ""))
        try:
            validate_model(pred, mass_kg, "(the fitted model)")
        except ModelError as exc:
            problems.append(str(exc).replace("cannot load model (the fitted model): ", ""))
        report["validation"] = problems
        if problems and not force:
            raise ModelRejected(f"the model fails its validation ({'; '.join(problems)}); not written to {out} "
                                f"(--force writes it anyway; more or more varied data, or a larger --alpha)")
    if out is not None:
        report["model"] = str(pred.save(out))
    return report


# ----------------------------------------------------------------- command line

def _alpha(text: str) -> float | str:
    if text == "gcv":
        return text
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number > 0 or 'gcv', got {text!r}") from None
    if not v > 0:
        raise argparse.ArgumentTypeError("must be > 0")
    return v


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="companion retrain",
        description="Fit the PRC readout from recorded flights (dataset .csv, MAVLink .tlog, PX4 .ulg) "
                    "and write a model file the companion loads.",
    )
    ap.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="dataset .csv, MAVLink .tlog or PX4 .ulg")
    ap.add_argument("--out", type=Path, required=True, metavar="MODEL.npz", help="model file to write")
    ap.add_argument("--predictor", choices=list(MODEL_FILE_PREDICTORS), default="prc",
                    help="reservoir (default prc: the map; prc-laser: the laser model, slower)")
    ap.add_argument("--residual", choices=RESIDUAL_METHODS, default="velocity",
                    help="target reconstructed from logs: velocity difference (default) or accelerometer")
    ap.add_argument("--mass", type=float, default=DEFAULT_MASS_KG, metavar="KG",
                    help=f"vehicle mass for .tlog/.ulg (default {DEFAULT_MASS_KG} kg)")
    ap.add_argument("--hover-thrust", type=float, default=None, metavar="NORM",
                    help="normalised hover thrust; default: the log's (MPC_THR_HOVER in a .tlog, else 0.5; "
                         "the converged hover_thrust_estimate in a .ulg)")
    ap.add_argument("--rate", type=float, default=100.0, metavar="HZ", help="grid a .ulg is resampled onto (default 100)")
    ap.add_argument("--min-height", type=float, default=0.05, metavar="M",
                    help="a .ulg row counts as in the air this far above the ground (default 0.05 m)")
    ap.add_argument("--alpha", type=_alpha, default=None, metavar="A",
                    help="ridge penalty, a number or 'gcv' (default: the predictor's, 1e-4)")
    ap.add_argument("--fit-all", action="store_true",
                    help="after validating, refit on all rows and save that (default: save the validated fit)")
    ap.add_argument("--force", action="store_true",
                    help="write the model even when it fails its validation (validation NRMSE >= 1, no better "
                         "than predicting the mean, or predictions beyond the vehicle's weight); without it such "
                         "a model is not written and the exit status is 3")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    for name, v, ok in (("--mass", args.mass, 0 < args.mass <= 1000), ("--rate", args.rate, 1 <= args.rate <= 10000),
                        ("--min-height", args.min_height, 0 <= args.min_height <= 100),
                        ("--hover-thrust", args.hover_thrust, args.hover_thrust is None or 0 < args.hover_thrust < 1)):
        if not ok:  # (NaN fails too)
            print(f"companion retrain: error: {name} {v}: out of range", file=sys.stderr)
            return 2
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            rep = retrain(args.logs, args.out, predictor=args.predictor, fit_all=args.fit_all, mass_kg=args.mass,
                          hover_thrust=args.hover_thrust, residual=args.residual, rate_hz=args.rate,
                          min_height_m=args.min_height, alpha=args.alpha, check=True, force=args.force)
    except ModelRejected as exc:
        print(f"companion retrain: error: {exc}", file=sys.stderr)
        return 3
    except (RetrainError, DatasetError, OSError) as exc:
        print(f"companion retrain: error: {exc}", file=sys.stderr)
        return 2
    except (ValueError, ArithmeticError, np.linalg.LinAlgError, MemoryError) as exc:
        # a log whose numbers the fit cannot use: one line, not a traceback
        print(f"companion retrain: error: cannot fit a readout on these logs ({type(exc).__name__}: "
              f"{' '.join(str(exc).split())})", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(rep, indent=2, default=float))
    else:
        for s in rep["sources"]:
            hov = f", hover thrust {s['hover_thrust_norm']:.4f} ({s['hover_thrust_source']})" if "hover_thrust_norm" in s else ""
            print(f"{s['path']}: {s['kind']}, {s['rows']} rows{hov}, residual "
                  f"{s['residual_mean_m_s2']:+.3f} ± {s['residual_std_m_s2']:.3f} m/s²")
        print(f"{rep['predictor']}: {rep['n_train']} rows fitted in {rep['fit_s']:.2f} s, "
              f"{rep['n_validate']} validated: NRMSE {rep['nrmse']:.3f} (RMSE {rep['rmse_N']:.3f} N; "
              f"last known residual: NRMSE {rep['nrmse_last_known']:.3f})")
        print(f"model written to {rep['model']} ({rep['saved_fit']} rows)")
    if rep.get("validation"):
        print(f"companion retrain: warning: written with --force although it fails its validation "
              f"({'; '.join(rep['validation'])}); do not fly this readout", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
