"""PX4 ULog (``.ulg``) across versions: v1.6 to today's topic layouts.

Each signal comes from the first of its candidates the log has (topic with
the fields and at least two samples; of a multi-instance topic the lowest
instance, the multicopter's on a VTOL):

- thrust command, body FRD, normalised: ``vehicle_thrust_setpoint.xyz``
  (v1.12+, the only one since v1.14), else ``actuator_controls_0.control[3]``
  (up to v1.13: the collective the mixer got, along body -z), else
  ``vehicle_attitude_setpoint.thrust_body`` (v1.9+), else its ``thrust``
  (before v1.9). PX4 maps this normalised command linearly to thrust (its
  mixer's ``THR_MDL_FAC`` makes the motors so), so the thrust is the command
  over the hover thrust times the weight.
- hover thrust: ``hover_thrust_estimate`` (v1.11+) where it has a valid
  in-air estimate, the median of the converged ones
  (:func:`converged_hover_thrust`); else the parameter ``MPC_THR_HOVER``,
  with its changes during the log applied from when they were made.
- attitude: ``vehicle_attitude.q``, else ``control_state.q`` (v1.5-v1.7).
- altitude and climb rate: ``vehicle_local_position.z``, ``.vz`` (NED).
- specific force (the accelerometer variant; filled in when there):
  ``vehicle_acceleration.xyz`` (bias-corrected, v1.10+), else
  ``sensor_combined.accelerometer_m_s2``; else ``vehicle_local_position.az``
  (the estimator's kinematic acceleration, NED).
- where the vehicle is: ``vehicle_status.arming_state``,
  ``vehicle_land_detected`` (``landed``, ``maybe_landed``, ``ground_contact``),
  ``vehicle_local_position.dist_bottom`` where PX4 flags it valid, and the
  estimator's ``z_valid`` / ``v_z_valid``.

Appended data (a log PX4 kept writing after a crash dump) and the
multi-instance topics are pyulog's to join and separate: the report says
which were there. All topics are interpolated onto a uniform grid
(``rate_hz``); the report gives the version, the sources and the rows dropped.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
from pathlib import Path
from typing import Sequence

import numpy as np

from flightcore.constants import G_M_S2
from flightcore.dataset import TARGET_COLUMN, Dataset
from flightcore.extras import require
from flightcore.residual import thrust_up_from_norm
from flightcore.vehicle import P600_MASS_KG

from . import airborne as ab
from .base import LogReport, RetrainError, check_reader_args, common_grid, finish, log_ned_to_enu, residual_column
from .signals import gap_s, hold, interp, interp_quat, unique_sorted

__all__ = ["from_ulog", "converged_hover_thrust", "px4_version", "HOVER_VAR_CONVERGED"]

# hover_thrust_estimate counts as converged below this variance (or twice the
# smallest variance the log reaches, whichever is larger)
HOVER_VAR_CONVERGED = 1e-5
ARMING_STATE_ARMED = 2  # vehicle_status.arming_state, the same value from v1.6 to today
RELATIVE_TIMESTAMP_INVALID = 2147483647  # sensor_combined's *_timestamp_relative when not set

TOPICS = ["vehicle_local_position", "vehicle_attitude", "control_state", "vehicle_thrust_setpoint",
          "actuator_controls_0", "vehicle_attitude_setpoint", "hover_thrust_estimate", "vehicle_acceleration",
          "sensor_combined", "vehicle_land_detected", "vehicle_status"]
_XYZ = [f"xyz[{i}]" for i in range(3)]
_Q = [f"q[{i}]" for i in range(4)]
_RELEASE_TYPES = {0: "development", 64: "alpha", 128: "beta", 192: "release candidate", 255: "release"}


def px4_version(info: dict) -> str:
    """``v1.14.0 (release)``-style text from a ULog's info messages
    (``ver_sw_release`` is 0xAABBCCTT: major, minor, patch, type), with the
    git hash and board when the log has them."""
    rel = info.get("ver_sw_release")
    parts = []
    if isinstance(rel, (int, np.integer)) and rel > 0:
        rel = int(rel)
        typ = rel & 0xFF
        name = _RELEASE_TYPES.get(max((k for k in _RELEASE_TYPES if k <= typ), default=0))
        parts.append(f"v{(rel >> 24) & 0xFF}.{(rel >> 16) & 0xFF}.{(rel >> 8) & 0xFF} ({name})")
    sw = info.get("ver_sw")
    if isinstance(sw, str) and sw:
        parts.append(f"git {sw[:8]}")
    hw = info.get("ver_hw")
    if isinstance(hw, str) and hw:
        parts.append(hw)
    return ", ".join(parts) if parts else "unknown"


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


class _Log:
    """The topics of one ULog, looked up by name (lowest instance)."""

    def __init__(self, ulog, path):
        self.ulog, self.path = ulog, path
        self.by_name: dict[str, list] = {}
        for d in ulog.data_list:
            self.by_name.setdefault(d.name, []).append(d)

    def topic(self, name: str, fields: Sequence[str], min_samples: int = 2):
        """(data, label) of topic ``name`` with ``fields`` and ``min_samples``, else None."""
        ds = self.by_name.get(name)
        if not ds:
            return None
        d = min(ds, key=lambda d: d.multi_id)
        data = d.data
        if any(f not in data for f in fields) or len(data["timestamp"]) < min_samples:
            return None
        label = name if len(ds) == 1 else f"{name}[{d.multi_id}]"
        return data, label

    def first(self, report: LogReport, signal: str, candidates, required: bool = True):
        """The first candidate (topic, fields, field label) the log has: (data, label, index)."""
        tried = []
        for i, (name, fields, what) in enumerate(candidates):
            tried.append(f"{name}.{what}")
            got = self.topic(name, fields)
            if got is not None:
                data, label = got
                report.use(signal, f"{label}.{what}", tried if i else ())
                if label != name:
                    report.notes.append(f"{name} has {len(self.by_name[name])} instances: "
                                        f"instance {label[len(name) + 1:-1]} used for the {signal}")
                return data, label, i
        if required:
            report.tried[signal] = tried
            raise RetrainError(f"px4 log {self.path} has no {signal}: tried {', '.join(tried)}; "
                               f"none is in the log (with its fields and 2 samples or more)", report)
        report.tried[signal] = tried
        return None, None, None


def _time_s(d: dict) -> np.ndarray:
    """Sample time in seconds: ``timestamp_sample`` where the topic has it."""
    ts = d.get("timestamp_sample")
    t = d["timestamp"] if ts is None or not np.all(ts > 0) else ts
    return np.asarray(t, dtype=np.float64) * 1e-6


def _accel_time_s(d: dict) -> np.ndarray:
    """sensor_combined: the accelerometer's own time (timestamp + its relative offset)."""
    t = np.asarray(d["timestamp"], dtype=np.float64)
    rel = d.get("accelerometer_timestamp_relative")
    if rel is not None:
        rel = np.asarray(rel, dtype=np.float64)
        t = t + np.where(rel != RELATIVE_TIMESTAMP_INVALID, rel, 0.0)
    return t * 1e-6


def _param_series(ulog, name: str):
    """(times s, values) of a parameter: its initial value from -inf, then
    each change during the log; None when the log does not have it."""
    v0 = ulog.initial_parameters.get(name)
    changes = [(t * 1e-6, float(v)) for t, n, v in ulog.changed_parameters if n == name]
    if v0 is None and not changes:
        return None
    t = ([-math.inf] if v0 is not None else []) + [c[0] for c in changes]
    v = ([float(v0)] if v0 is not None else []) + [c[1] for c in changes]
    return np.array(t), np.array(v)


def _open(path: Path):
    pyulog = require("pyulog")
    sink = io.StringIO()
    try:
        with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
            return pyulog.ULog(str(path), TOPICS, disable_str_exceptions=True)
    except MemoryError:
        raise RetrainError(f"px4 log {path}: not a readable ULog (it would need more memory than there is)") from None
    except Exception as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise RetrainError(f"px4 log {path}: not a readable ULog ({msg})") from None


def from_ulog(
    path: str | os.PathLike,
    *,
    mass_kg: float = P600_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
) -> Dataset:
    """Rebuild the dataset's columns from a PX4 ULog, airborne rows only.

    The signals come from the topics the module docstring lists, in that
    order of preference; they are interpolated onto a uniform ``rate_hz``
    grid over the span where position, attitude and thrust overlap. The
    thrust's world-up component is scaled by the hover thrust (``hover_thrust``
    when given) times the weight ``mass_kg * g``. Rows are kept while armed,
    not landed (nor in the land detector's ``maybe_landed`` / ``ground_contact``),
    at least ``min_height_m`` above the ground (by distance to ground where
    PX4 flags it valid in the air, else altitude above the landed altitude)
    and with a valid vertical estimate. :class:`~.base.NeverAirborne` when no
    row is; ``ds.meta["log_report"]`` says what was used and dropped.
    """
    path = check_reader_args(path, residual, rate_hz)
    ulog = _open(path)
    log = _Log(ulog, path)
    what = f"px4 log {path}"
    report = LogReport(path=str(path), kind="ulog", autopilot=str(ulog.msg_info_dict.get("sys_name") or "PX4"),
                       version=px4_version(ulog.msg_info_dict))
    if getattr(ulog, "has_data_appended", False):
        report.notes.append("appended data (written after the log's end, e.g. by a crash dump): read")
    if getattr(ulog, "file_corruption", False):
        report.notes.append("the file is corrupt in places: pyulog skipped what it could not read")
    if not ulog.data_list:
        raise RetrainError(f"{what}: not a readable ULog (no data messages)", report)

    lp, _, _ = log.first(report, "altitude and climb rate", [("vehicle_local_position", ["z", "vz"], "z, vz")])
    att, _, _ = log.first(report, "attitude", [("vehicle_attitude", _Q, "q"), ("control_state", _Q, "q")])
    ts, _, k_thrust = log.first(report, "thrust", [
        ("vehicle_thrust_setpoint", _XYZ, "xyz"),
        ("actuator_controls_0", ["control[3]"], "control[3]"),
        ("vehicle_attitude_setpoint", [f"thrust_body[{i}]" for i in range(3)], "thrust_body"),
        ("vehicle_attitude_setpoint", ["thrust"], "thrust"),
    ])
    if k_thrust == 0:
        T_b = np.column_stack([ts[f] for f in _XYZ])
    elif k_thrust == 1:
        T_b = np.column_stack([np.zeros(len(ts["timestamp"])), np.zeros(len(ts["timestamp"])), -ts["control[3]"]])
    elif k_thrust == 2:
        T_b = np.column_stack([ts[f"thrust_body[{i}]"] for i in range(3)])
    else:
        T_b = np.column_stack([np.zeros(len(ts["timestamp"])), np.zeros(len(ts["timestamp"])), -ts["thrust"]])
    va, _, k_acc = log.first(report, "specific force", [
        ("vehicle_acceleration", _XYZ, "xyz"),
        ("sensor_combined", [f"accelerometer_m_s2[{i}]" for i in range(3)], "accelerometer_m_s2"),
        ("vehicle_local_position", ["az"], "az"),
    ], required=residual == "accel")
    # flags are held from their last sample: one sample is enough (a bench log's land detector)
    ld = log.topic("vehicle_land_detected", ["landed"], min_samples=1)
    ld = ld[0] if ld else None
    vs = log.topic("vehicle_status", ["arming_state"], min_samples=1)
    vs = vs[0] if vs else None

    t_lp, z_ned, vz_ned = unique_sorted(_time_s(lp), lp["z"], lp["vz"])
    t_at, q_at = unique_sorted(_time_s(att), np.column_stack([att[f] for f in _Q]))
    t_ts, T_b = unique_sorted(_time_s(ts), T_b)
    grid = common_grid(report, what, rate_hz, t_lp, t_at, t_ts)
    dt = 1.0 / rate_hz
    n = len(grid)

    q = interp_quat(grid, t_at, q_at, gap_s(t_at))
    Tg = np.column_stack([interp(grid, t_ts, T_b[:, i], gap_s(t_ts)) for i in range(3)])
    body = {"thrust": Tg}
    az_kin_up = None
    if va is not None and k_acc < 2:
        cols = _XYZ if k_acc == 0 else [f"accelerometer_m_s2[{i}]" for i in range(3)]
        t_raw = _time_s(va) if k_acc == 0 else _accel_time_s(va)
        t_va, A = unique_sorted(t_raw, np.column_stack([va[c] for c in cols]))
        body["specific_force"] = np.column_stack([interp(grid, t_va, A[:, i], gap_s(t_va)) for i in range(3)])
    elif va is not None:
        t_az, az_ned = unique_sorted(_time_s(va), va["az"])
        az_kin_up = -interp(grid, t_az, az_ned, gap_s(t_az))
    enu = log_ned_to_enu(interp(grid, t_lp, z_ned, gap_s(t_lp)), interp(grid, t_lp, vz_ned, gap_s(t_lp)), q, **body)
    z_up, vz_up = enu.z_up_m, enu.vz_up_m_s
    thrust_norm = np.linalg.norm(Tg, axis=1)  # the collective command
    thrust_up_norm = enu.up["thrust"]  # its world-up component

    # where the vehicle is: armed, landed flags (held), height above the ground
    def flag(d, field, before):
        if d is None or field not in d:
            return None
        t_f, v = unique_sorted(np.asarray(d["timestamp"], dtype=np.float64) * 1e-6, d[field])
        return hold(grid, t_f, v, before=before)

    armed = flag(vs, "arming_state", before=0)
    landed_h = flag(ld, "landed", before=1)
    landed = landed_h > 0 if landed_h is not None else np.zeros(n, dtype=bool)
    if vs is not None:
        report.use("armed", "vehicle_status.arming_state")
    if ld is not None:
        report.use("landed", "vehicle_land_detected.landed"
                   + ", maybe_landed" * ("maybe_landed" in ld) + ", ground_contact" * ("ground_contact" in ld))
    maybe = flag(ld, "maybe_landed", before=1)
    contact = flag(ld, "ground_contact", before=1)
    # distance to ground where PX4 says it is valid in the air (a range
    # finder), else the altitude above where the vehicle stood
    height, height_source = z_up.copy(), "z"
    if "dist_bottom" in lp and "dist_bottom_valid" in lp:
        t_b, db, db_ok = unique_sorted(_time_s(lp), lp["dist_bottom"], lp["dist_bottom_valid"])
        ok_air = hold(grid, t_b, db_ok, before=0)[~landed] > 0
        if ok_air.size and ok_air.mean() > 0.5:
            height = interp(grid, t_b[db_ok > 0], db[db_ok > 0], gap_s(t_b))
            height_source = "dist_bottom"
    report.use("height above ground", {"z": "altitude above where it stood (vehicle_local_position.z)",
                                       "dist_bottom": "vehicle_local_position.dist_bottom (valid)"}[height_source])
    ground = ab.ground_level(height, landed if landed.any() else None)
    with np.errstate(invalid="ignore"):
        near = height <= ground + min_height_m
    stale = None
    if "z_valid" in lp and "v_z_valid" in lp:
        t_v, zv, vzv = unique_sorted(_time_s(lp), lp["z_valid"], lp["v_z_valid"])
        stale = (hold(grid, t_v, zv, before=1) == 0) | (hold(grid, t_v, vzv, before=1) == 0)
        report.use("estimate validity", "vehicle_local_position.z_valid, v_z_valid")
    else:
        report.tried["estimate validity"] = ["vehicle_local_position.z_valid, v_z_valid"]
        report.notes.append("the estimate's validity was not checked: vehicle_local_position has no "
                            "z_valid, v_z_valid")
    ground_rules = [
        (ab.DISARMED, armed != ARMING_STATE_ARMED if armed is not None else None),
        (ab.LANDED, landed if ld is not None else None),
        (ab.MAYBE_LANDED, None if maybe is None else maybe > 0),
        (ab.GROUND_CONTACT, None if contact is None else contact > 0),
        (ab.NEAR_GROUND, near),
        (ab.NO_HEIGHT, ~np.isfinite(height)),
    ]
    in_air = ab.apply_rules(n, ground_rules, report)
    hover_source, hover, no_hover = "argument", hover_thrust, None
    if hover is None:
        try:
            hover, hover_source = _hover_from_log(log, ulog, report, grid, ld, what)
        except RetrainError as exc:  # a log that never flies is refused as such first
            no_hover = exc
    if hover is not None:
        report.use("hover thrust", hover_source)
    if not in_air.any():
        ab.refuse_never_airborne(report, what, n, rate_hz)
    if no_hover is not None:
        raise no_hover
    keep = in_air & ~stale if stale is not None else in_air
    if stale is not None and (in_air & stale).any():
        report.dropped[ab.STALE] = int(np.count_nonzero(in_air & stale))
    if not np.all((0 < np.asarray(hover)) & (np.asarray(hover) < 1)):
        raise RetrainError(f"{what}: hover thrust {hover} is not in (0, 1)", report)
    thrust_up = thrust_up_from_norm(thrust_up_norm, hover, mass_kg, 1.0)

    # the specific force's world-up component, gravity removed
    if "specific_force" in body:
        az_up = enu.up["specific_force"] - G_M_S2
    elif az_kin_up is not None:
        az_up = az_kin_up
    else:
        az_up = np.full(n, np.nan)
    res = residual_column(residual, vz_up, thrust_up, az_up, mass_kg, dt_s=dt)
    cols = {"t_s": grid, "z_up_m": z_up, "vz_up_m_s": vz_up, "az_up_m_s2": az_up,
            "thrust_norm": thrust_norm, "thrust_up_N": thrust_up,
            # PX4 flew its own setpoints: no feedforward, the feedback's thrust is the total
            "thrust_fb_up_N": thrust_up, TARGET_COLUMN: res}
    hover_meta = float(hover) if np.ndim(hover) == 0 else float(np.median(np.asarray(hover)[keep]))
    meta = {"source": str(path), "kind": "ulog", "mass_kg": mass_kg, "hover_thrust_norm": hover_meta,
            "hover_thrust_source": hover_source, "residual_method": residual, "rate_hz": rate_hz,
            "in_air_height_source": height_source, "ground_level_m": ground,
            "min_height_m": min_height_m}
    return finish(report, cols, meta, keep, rate_hz)


def _hover_from_log(log: _Log, ulog, report: LogReport, grid, ld, what: str):
    """(hover thrust: a number, or one per grid row, its source): the
    converged in-air hover_thrust_estimate, else MPC_THR_HOVER as it was at
    each row."""
    tried = ["hover_thrust_estimate.hover_thrust (valid, in the air, converged)", "parameter MPC_THR_HOVER"]
    got = log.topic("hover_thrust_estimate", ["hover_thrust", "hover_thrust_var"])
    if got is not None:
        hte, _ = got
        th = _time_s(hte)
        in_air_h = np.ones(len(th), dtype=bool)
        if ld is not None:
            t_ld, landed_v = unique_sorted(np.asarray(ld["timestamp"], dtype=np.float64) * 1e-6, ld["landed"])
            in_air_h = hold(th, t_ld, landed_v, before=1) == 0
        h = converged_hover_thrust(th, hte["hover_thrust"], hte["hover_thrust_var"], hte.get("valid"), in_air_h)
        if math.isfinite(h):
            return h, "hover_thrust_estimate (converged median)"
        report.notes.append("hover_thrust_estimate has no valid converged in-air estimate: MPC_THR_HOVER used")
    ps = _param_series(ulog, "MPC_THR_HOVER")
    if ps is None:
        report.tried["hover thrust"] = tried
        raise RetrainError(f"{what} has no hover thrust: tried {', '.join(tried)}; give it (--hover-thrust)", report)
    t_p, v_p = ps
    if len(v_p) == 1 or np.all(v_p == v_p[0]):
        return float(v_p[-1]), f"parameter MPC_THR_HOVER ({v_p[-1]:.4g})"
    vals = hold(grid, t_p, v_p, before=v_p[0])
    changes = ", ".join(f"{v:.4g} at {t - grid[0]:.1f} s" for t, v in zip(t_p[1:], v_p[1:]))
    return vals, f"parameter MPC_THR_HOVER ({v_p[0]:.4g}, changed during the log: {changes})"
