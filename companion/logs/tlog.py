"""MAVLink telemetry logs (``.tlog``): PX4's and the companion's, and ArduPilot's.

A ``.tlog`` is what pymavlink, MAVProxy, QGroundControl, Mission Planner and
the companion (:mod:`companion.link`) record: each frame behind an 8-byte
wall-clock stamp. The rows are the autopilot's position messages (the
companion's tick); every other signal is interpolated onto their vehicle
times. Each signal comes from the first candidate the log has:

- altitude, climb rate: ``LOCAL_POSITION_NED`` (z, vz), else
  ``GLOBAL_POSITION_INT`` (relative_alt mm, vz cm/s, both NED-signed);
- attitude: ``ATTITUDE_QUATERNION``, else ``ATTITUDE`` (Euler angles, ArduPilot);
- thrust: ``ATTITUDE_TARGET.thrust`` (PX4's normalised collective, what the
  companion records), else ``VFR_HUD.throttle`` (ArduPilot: its thrust demand
  in whole percent, truncated, see :mod:`.ardupilot`; PX4: its collective),
  else ``SERVO_OUTPUT_RAW`` through ArduPilot's thrust curve with the
  parameters in the log (ArduPilot only);
- hover thrust: ``--hover-thrust``, else the parameter the log carries
  (``PARAM_VALUE`` ``MPC_THR_HOVER`` for PX4, ``MOT_THST_HOVER`` for
  ArduPilot), else 0.5 for PX4 (ArduPilot's logs are refused without it);
- specific force: ``HIGHRES_IMU``, else ``SCALED_IMU`` (mG), else ArduPilot's
  ``RAW_IMU`` (mG);
- where the vehicle is: ``HEARTBEAT`` (armed flag), ``EXTENDED_SYS_STATE``
  (landed state), ``DISTANCE_SENSOR`` facing down.
- whether the estimate is valid: ``ESTIMATOR_STATUS.flags`` (PX4's, and
  ArduPilot's where it sends it), else ArduPilot's ``EKF_STATUS_REPORT.flags``
  (the ``ardupilotmega`` dialect, which includes ``common``): the rows
  where the latest status lacks ``VELOCITY_VERT`` (4) or ``POS_VERT_ABS``
  (32) (MAVLink's ``ESTIMATOR_STATUS_FLAGS`` / ``EKF_STATUS_FLAGS``), or is
  older than three of its own steps, are dropped
  (:func:`.airborne.status_rules`); without either message the report
  notes that the estimate's validity was not checked.

``EXTENDED_SYS_STATE``, ``VFR_HUD``, ``HEARTBEAT``, ``PARAM_VALUE`` and
``EKF_STATUS_REPORT`` carry no vehicle time (nor, dependably, does
``ESTIMATOR_STATUS``: its ``time_usec`` may be boot or UNIX time): each is placed at the vehicle time of the last timed
message its sender sent before it (the order of the stream), which holds at
any clock speed (a lockstep SITL, a replay), unlike the wall-clock stamps.
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from flightcore.constants import G_M_S2
from flightcore.dataset import TARGET_COLUMN, Dataset
from flightcore.residual import thrust_up_from_norm
from flightcore.vehicle import P600_MASS_KG

from . import airborne as ab
from . import ardupilot as ap
from .base import LogReport, RetrainError, check_reader_args, finish, log_ned_to_enu, residual_column
from .signals import gap_s, hold, interp, interp_quat, median_rate_hz, quat_ned_frd_from_euler, unique_sorted

__all__ = ["from_tlog", "DEFAULT_HOVER_THRUST"]

DEFAULT_HOVER_THRUST = 0.5
WANTED = ["LOCAL_POSITION_NED", "GLOBAL_POSITION_INT", "ATTITUDE_QUATERNION", "ATTITUDE", "ATTITUDE_TARGET",
          "VFR_HUD", "SERVO_OUTPUT_RAW", "HIGHRES_IMU", "SCALED_IMU", "RAW_IMU", "PARAM_VALUE",
          "EXTENDED_SYS_STATE", "HEARTBEAT", "DISTANCE_SENSOR", "STATUSTEXT", "ESTIMATOR_STATUS",
          "EKF_STATUS_REPORT"]
# the estimator's status, in order of preference: (message, source text)
STATUS = (("ESTIMATOR_STATUS", "ESTIMATOR_STATUS.flags (VELOCITY_VERT, POS_VERT_ABS)"),
          ("EKF_STATUS_REPORT", "EKF_STATUS_REPORT.flags (EKF_VELOCITY_VERT, EKF_POS_VERT_ABS)"))
MG_TO_M_S2 = G_M_S2 / 1000.0  # SCALED_IMU / RAW_IMU (ArduPilot): milli-g
MAV_LANDED_STATE_ON_GROUND = 1
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_AUTOPILOT_PX4 = 12
MAV_SENSOR_ROTATION_PITCH_270 = 25  # a distance sensor facing down


def _read(path: Path):
    """(messages by type, each with ``_vt``: the vehicle time its sender was at)."""
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil

    rows: dict[str, list] = {k: [] for k in WANTED}
    try:
        # ardupilotmega: common and ArduPilot's own messages (EKF_STATUS_REPORT)
        conn = mavutil.mavlink_connection(str(path), dialect="ardupilotmega", robust_parsing=True)
    except Exception as exc:
        raise RetrainError(f"mavlink log {path}: not a readable MAVLink telemetry log ({' '.join(str(exc).split()) or type(exc).__name__})") from None
    last_t: dict[tuple, float] = {}
    failures = 0
    try:
        while True:
            try:
                msg = conn.recv_match(blocking=False)
            except Exception:  # a malformed frame: skip it (a parser stuck on one: stop)
                failures += 1
                if failures > 10000:
                    break
                continue
            if msg is None:
                break
            name = msg.get_type()
            src = (msg.get_srcSystem(), msg.get_srcComponent())
            tb = getattr(msg, "time_boot_ms", None)
            if isinstance(tb, (int, float)) and name != "BAD_DATA":
                last_t[src] = tb * 1e-3
            if name in rows:
                msg._vt = last_t.get(src, math.nan)
                rows[name].append(msg)
    finally:
        conn.close()
    return rows


def _param_name(m) -> str:
    p = m.param_id
    return (p if isinstance(p, str) else p.decode(errors="replace")).rstrip("\x00")


def from_tlog(
    path: str | os.PathLike,
    *,
    mass_kg: float = P600_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    max_gap_s: float = 0.05,
    min_height_m: float = 0.05,
) -> Dataset:
    """Rebuild the companion's columns from a MAVLink .tlog.

    One row per position message of the autopilot (the system and component
    sending the most of them); the other signals (module docstring) are
    interpolated onto those times, NaN farther than ``max_gap_s`` (or three
    of the signal's own steps, if longer) from a sample. Rows are dropped
    while disarmed, while the autopilot reports the vehicle on the ground and,
    where the log gives a ground level (landed rows or a downward distance
    sensor), within ``min_height_m`` of it. The feedback's share of the thrust
    is unknown in a tlog (the setpoints carry reference plus feedforward), so
    ``thrust_fb_up_N`` is NaN and the total thrust is the reservoir's input.
    """
    path = check_reader_args(path, residual)
    rows = _read(path)
    what = f"mavlink log {path}"
    report = LogReport(path=str(path), kind="tlog")

    pos_name = next((k for k in ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT") if rows[k]), None)
    if pos_name is None:
        report.tried["altitude and climb rate"] = ["LOCAL_POSITION_NED (z, vz)", "GLOBAL_POSITION_INT (relative_alt, vz)"]
        raise RetrainError(f"{what} has no altitude and climb rate: tried LOCAL_POSITION_NED (z, vz), "
                           f"GLOBAL_POSITION_INT (relative_alt, vz); none is in the log", report)
    # the autopilot: the (system, component) sending the most position messages
    ids = [(m.get_srcSystem(), m.get_srcComponent()) for m in rows[pos_name]]
    src = max(set(ids), key=ids.count)

    def mine(name):
        return [m for m in rows[name] if (m.get_srcSystem(), m.get_srcComponent()) == src]

    hb = mine("HEARTBEAT")
    kinds = [m.autopilot for m in hb]
    ardupilot = bool(kinds) and max(set(kinds), key=kinds.count) == ap.MAV_AUTOPILOT_ARDUPILOTMEGA
    report.autopilot = "ArduPilot" if ardupilot else ("PX4" if kinds and MAV_AUTOPILOT_PX4 in kinds else
                                                      "PX4 layout (no autopilot heartbeat in the log)")
    for m in mine("STATUSTEXT"):
        v = ap.version_from_text(getattr(m, "text", ""))
        if v:
            report.version = v
            break
    report.notes.append(f"system {src[0]}, component {src[1]}")
    params: dict[str, list] = {}
    for m in mine("PARAM_VALUE"):
        params.setdefault(_param_name(m), []).append((m._vt, float(m.param_value)))
    last_param = {k: v[-1][1] for k, v in params.items()}

    # rows: the position messages
    if pos_name == "LOCAL_POSITION_NED":
        arr = np.array([(m.time_boot_ms * 1e-3, m.z, m.vz) for m in mine(pos_name)], dtype=np.float64)
        report.use("altitude and climb rate", "LOCAL_POSITION_NED.z, vz")
    else:
        arr = np.array([(m.time_boot_ms * 1e-3, -m.relative_alt * 1e-3, m.vz * 1e-2) for m in mine(pos_name)],
                       dtype=np.float64)
        report.use("altitude and climb rate", "GLOBAL_POSITION_INT.relative_alt, vz",
                   ["LOCAL_POSITION_NED (z, vz)", "GLOBAL_POSITION_INT (relative_alt, vz)"])
    t, z_ned, vz_ned = unique_sorted(arr[:, 0], arr[:, 1], arr[:, 2])
    n = len(t)
    if n < 2:
        raise RetrainError(f"{what}: fewer than 2 {pos_name} messages", report)
    row_gap = max(max_gap_s, 3.0 * float(np.median(np.diff(t))))
    rate = median_rate_hz(t)
    report.duration_s = float(t[-1] - t[0])

    def gap(ts):
        return max(max_gap_s, 3.0 * float(np.median(np.diff(ts)))) if len(ts) > 1 else max_gap_s

    # attitude
    att_q, att_e = mine("ATTITUDE_QUATERNION"), mine("ATTITUDE")
    tried_att = ["ATTITUDE_QUATERNION (q1..q4)", "ATTITUDE (roll, pitch, yaw)"]
    if att_q:
        a = np.array([(m.time_boot_ms * 1e-3, m.q1, m.q2, m.q3, m.q4) for m in att_q], dtype=np.float64)
        ta, qa = unique_sorted(a[:, 0], a[:, 1:])
        report.use("attitude", "ATTITUDE_QUATERNION.q1..q4")
    elif att_e:
        a = np.array([(m.time_boot_ms * 1e-3, m.roll, m.pitch, m.yaw) for m in att_e], dtype=np.float64)
        ta, e = unique_sorted(a[:, 0], a[:, 1:])
        qa = quat_ned_frd_from_euler(e[:, 0], e[:, 1], e[:, 2])
        report.use("attitude", "ATTITUDE.roll, pitch, yaw", tried_att)
    else:
        report.tried["attitude"] = tried_att
        raise RetrainError(f"{what} has no attitude from system {src[0]}: tried {', '.join(tried_att)}", report)
    if len(ta) < 2:
        raise RetrainError(f"{what}: fewer than 2 attitude messages", report)
    q = interp_quat(t, ta, qa, gap(ta))

    # thrust, normalised, and its hover value
    thrust_norm, thrust_src, hover_param = _thrust(mine, t, gap, ardupilot, last_param, report, what)
    hover_source = "argument"
    if hover_thrust is None:
        vals = params.get(hover_param)
        if vals:
            hover_thrust = _param_value(vals, t)
            hover_source = f"PARAM_VALUE {hover_param}"
        elif ardupilot:
            report.tried["hover thrust"] = [f"PARAM_VALUE {hover_param}"]
            raise RetrainError(f"{what} has no hover thrust: tried PARAM_VALUE {hover_param}; "
                               f"give it (--hover-thrust)", report)
        else:
            hover_thrust, hover_source = DEFAULT_HOVER_THRUST, "default"
            report.notes.append(f"no {hover_param} in the log: hover thrust {DEFAULT_HOVER_THRUST} assumed")
    report.use("hover thrust", hover_source)
    hv = np.asarray(hover_thrust, dtype=np.float64)
    if not np.all((0 < hv) & (hv < 1)):
        raise RetrainError(f"{what}: hover thrust {hover_thrust} is not in (0, 1)", report)

    # specific force
    body = {}
    acc = _accel(mine, ardupilot, report, residual == "accel", what)
    if acc is not None:
        ti, f = acc
        body["specific_force"] = np.column_stack([interp(t, ti, f[:, i], max_gap_s) for i in range(3)])
    enu = log_ned_to_enu(z_ned, vz_ned, q, **body)
    thrust_up = thrust_up_from_norm(thrust_norm, hover_thrust, mass_kg, enu.r33_enu_flu)
    az_up = enu.up["specific_force"] - G_M_S2 if acc is not None else np.full(n, np.nan)
    vz_up = enu.vz_up_m_s
    res = residual_column(residual, vz_up, thrust_up, az_up, mass_kg, t_s=t, max_gap_s=row_gap)
    cols = {"t_s": t, "z_up_m": enu.z_up_m, "vz_up_m_s": vz_up, "az_up_m_s2": az_up,
            "thrust_norm": thrust_norm, "thrust_up_N": thrust_up, TARGET_COLUMN: res}

    keep = _airborne(mine, t, enu.z_up_m, min_height_m, report, what, n, rate)
    meta = {"source": str(path), "kind": "tlog", "mass_kg": mass_kg,
            "hover_thrust_norm": float(np.median(hv)) if hv.ndim else float(hv),
            "hover_thrust_source": hover_source, "residual_method": residual, "system_id": src[0]}
    if thrust_src:
        meta["thrust_source"] = thrust_src
    return finish(report, cols, meta, keep, rate)


def _param_value(vals, t):
    """A parameter's value per row (its changes from when they were sent), or
    one number when it never changed."""
    v = np.array([x[1] for x in vals])
    if np.all(v == v[-1]):
        return float(v[-1])
    tv = np.array([x[0] for x in vals])
    tv = np.where(np.isfinite(tv), tv, -math.inf)
    order = np.argsort(tv, kind="stable")
    return hold(t, tv[order], v[order], before=v[order][0])


def _thrust(mine, t, gap, ardupilot: bool, params: dict, report: LogReport, what: str):
    """(normalised collective per row, source text, name of the hover parameter)."""
    hover_param = "MOT_THST_HOVER" if ardupilot else "MPC_THR_HOVER"
    tried = ["ATTITUDE_TARGET.thrust", "VFR_HUD.throttle"] + (["SERVO_OUTPUT_RAW (thrust curve)"] if ardupilot else [])
    tgt = mine("ATTITUDE_TARGET")
    if tgt:
        th = np.array([(m.time_boot_ms * 1e-3, m.thrust) for m in tgt], dtype=np.float64)
        tt, thr = unique_sorted(th[:, 0], th[:, 1])
        report.use("thrust", "ATTITUDE_TARGET.thrust")
        return interp(t, tt, thr, gap(tt)), "", hover_param
    hud = [m for m in mine("VFR_HUD") if math.isfinite(m._vt)]
    if hud:
        corr = ap.VFR_HUD_TRUNCATION if ardupilot else 0.0
        th = np.array([(m._vt, (m.throttle + corr) / 100.0) for m in hud], dtype=np.float64)
        tt, thr = unique_sorted(th[:, 0], th[:, 1])
        report.use("thrust", "VFR_HUD.throttle (percent" + (", +0.5 for its truncation)" if corr else ")"),
                   tried[:1])
        return interp(t, tt, thr, gap(tt)), "VFR_HUD.throttle", hover_param
    servo = mine("SERVO_OUTPUT_RAW")
    if ardupilot and servo:
        ch, ch_src = ap.motor_channels(params)
        pw = np.array([[m.time_usec * 1e-6] + [float(getattr(m, f"servo{c}_raw", 0) or 0) for c in ch]
                       for m in servo], dtype=np.float64)
        tt, P = unique_sorted(_unwrap_us32(pw[:, 0]), pw[:, 1:])
        frac, model = ap.thrust_from_pwm(P, params)
        report.use("thrust", f"SERVO_OUTPUT_RAW channels {ch} ({ch_src}): {model}", tried[:2])
        return interp(t, tt, frac, gap(tt)), "SERVO_OUTPUT_RAW", hover_param
    report.tried["thrust"] = tried
    raise RetrainError(f"{what} has no thrust command: tried {', '.join(tried)}; none is in the log", report)


def _unwrap_us32(t_s: np.ndarray) -> np.ndarray:
    """SERVO_OUTPUT_RAW.time_usec is 32 bits: it wraps every 71.6 minutes."""
    period = 2.0 ** 32 * 1e-6
    jumps = np.concatenate([[0.0], np.cumsum(np.diff(t_s) < -period / 2)]) * period
    return t_s + jumps


def _accel(mine, ardupilot: bool, report: LogReport, required: bool, what: str):
    """(times s, specific force FRD m/s^2 (T, 3)) or None."""
    tried = ["HIGHRES_IMU (xacc, yacc, zacc)", "SCALED_IMU (milli-g)"] + (["RAW_IMU (milli-g)"] if ardupilot else [])
    imu = mine("HIGHRES_IMU")
    if imu:
        im = np.array([(m.time_usec * 1e-6, m.xacc, m.yacc, m.zacc) for m in imu], dtype=np.float64)
        report.use("specific force", "HIGHRES_IMU.xacc, yacc, zacc")
    elif mine("SCALED_IMU"):
        im = np.array([(m.time_boot_ms * 1e-3, m.xacc * MG_TO_M_S2, m.yacc * MG_TO_M_S2, m.zacc * MG_TO_M_S2)
                       for m in mine("SCALED_IMU")], dtype=np.float64)
        report.use("specific force", "SCALED_IMU.xacc, yacc, zacc (milli-g)", tried[:1])
    elif ardupilot and mine("RAW_IMU"):
        im = np.array([(m.time_usec * 1e-6, m.xacc * MG_TO_M_S2, m.yacc * MG_TO_M_S2, m.zacc * MG_TO_M_S2)
                       for m in mine("RAW_IMU")], dtype=np.float64)
        report.use("specific force", "RAW_IMU.xacc, yacc, zacc (ArduPilot: milli-g)", tried[:2])
    else:
        report.tried["specific force"] = tried
        if required:
            raise RetrainError(f"{what} has no specific force for --residual accel: tried {', '.join(tried)}",
                               report)
        return None
    ti, acc = unique_sorted(im[:, 0], im[:, 1:])
    return ti, acc


def _airborne(mine, t, z_up, min_height_m: float, report: LogReport, what: str, n: int, rate: float):
    """The rows to keep: armed, not on the ground, clear of the ground level."""
    hb = [m for m in mine("HEARTBEAT") if math.isfinite(m._vt)]
    disarmed = None
    if hb:
        h = np.array([(m._vt, (m.base_mode & MAV_MODE_FLAG_SAFETY_ARMED) != 0) for m in hb], dtype=np.float64)
        order = np.argsort(h[:, 0], kind="stable")
        disarmed = hold(t, h[order, 0], h[order, 1], before=h[order[0], 1]) == 0
        report.use("armed", "HEARTBEAT.base_mode (safety armed)")
    landed = None
    ext = [m for m in mine("EXTENDED_SYS_STATE") if math.isfinite(m._vt)]
    if ext:
        e = np.array([(m._vt, m.landed_state) for m in ext], dtype=np.float64)
        order = np.argsort(e[:, 0], kind="stable")
        landed = hold(t, e[order, 0], e[order, 1], before=0) == MAV_LANDED_STATE_ON_GROUND
        report.use("landed", "EXTENDED_SYS_STATE.landed_state")
    height, ground, height_src = z_up, None, "altitude (no ground reference)"
    ds = [m for m in mine("DISTANCE_SENSOR") if m.orientation == MAV_SENSOR_ROTATION_PITCH_270]
    if len(ds) > 1:
        d = np.array([(m.time_boot_ms * 1e-3, m.current_distance * 1e-2,
                       m.min_distance <= m.current_distance <= m.max_distance) for m in ds], dtype=np.float64)
        td, dist, ok = unique_sorted(d[:, 0], d[:, 1], d[:, 2])
        if ok.sum() > 1:
            height = interp(t, td[ok > 0], dist[ok > 0], gap_s(td))
            height_src = "DISTANCE_SENSOR.current_distance (facing down)"
            ground = ab.ground_level(height, landed if landed is not None and landed.any() else None)
    if ground is None and landed is not None and landed.any():
        ground = ab.ground_level(height, landed)
        height_src = "altitude above where it stood (LOCAL_POSITION_NED, landed rows)"
    near = no_height = None
    if ground is not None:
        with np.errstate(invalid="ignore"):
            near = height <= ground + min_height_m
        no_height = ~np.isfinite(height)
    else:
        report.notes.append("no land detector nor distance sensor in the log: no ground level, "
                            "the near-ground rule is not applied")
    report.use("height above ground", height_src)
    keep = ab.apply_rules(n, [(ab.DISARMED, disarmed), (ab.LANDED, landed), (ab.NEAR_GROUND, near),
                              (ab.NO_HEIGHT, no_height)], report)
    if not keep.any():
        ab.refuse_never_airborne(report, what, n, rate)
    return _estimate_valid(mine, t, keep, report)


def _estimate_valid(mine, t, keep, report: LogReport) -> np.ndarray:
    """``keep`` less the rows whose estimator status lacks the vertical
    bits or is stale (:func:`.airborne.status_rules`; the bound at least the
    interpolation's 50 ms); a note when the log has no status."""
    tried = [f"{name}.flags" for name, _ in STATUS]
    for i, (name, source) in enumerate(STATUS):
        ms = [m for m in mine(name) if math.isfinite(m._vt)]
        if ms:
            break
    else:
        report.tried["estimate validity"] = tried
        report.notes.append(f"the estimate's validity was not checked: the log has no estimator status "
                            f"({', '.join(tried)})")
        return keep
    tv = np.array([m._vt for m in ms], dtype=np.float64)
    words = np.array([ab.flag_word(getattr(m, "flags", None)) for m in ms], dtype=np.float64)
    stale, invalid, bound = ab.status_rules(t, tv, words)
    bound_txt = "no bound: one message" if not math.isfinite(bound) else f"{bound:.3g} s"
    report.use("estimate validity", f"{source}; stale after {bound_txt}", tried[:i])
    return ab.apply_rules(len(t), [(ab.ESTIMATE_STALE, stale), (ab.ESTIMATE_INVALID, invalid)], report, keep)
