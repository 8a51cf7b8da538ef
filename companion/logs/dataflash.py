"""ArduPilot DataFlash logs: binary ``.bin`` and text ``.log``, through
pymavlink's ``DFReader`` (a core dependency).

A DataFlash log describes itself: ``FMT`` messages give each message's
name, field types and names, then the data follow. Each signal comes from
the first candidate the log has:

- thrust: ``CTUN.ThO`` (the collective thrust demand, 0..1 of full thrust,
  angle boost included), else the motor outputs ``RCOU`` through the
  inverted thrust curve (:mod:`.ardupilot`, with ``MOT_THST_EXPO``,
  ``MOT_SPIN_MIN/MAX``, ``MOT_PWM_MIN/MAX`` and ``SERVOn_FUNCTION`` from the
  log's ``PARM``);
- hover thrust: ``CTUN.ThH`` (the learned ``MOT_THST_HOVER``, the median
  over the airborne rows), else the parameter ``MOT_THST_HOVER``;
  the thrust along body up is ``ThO / ThH`` times the weight (:mod:`.ardupilot`);
- attitude: ``ATT`` (Roll, Pitch, Yaw in degrees);
- altitude and climb rate: the EKF's ``XKF1`` (EKF3: PD, VD, NED), else
  ``NKF1`` (EKF2), else ``CTUN`` (Alt, m up; CRt, cm/s up); of a
  multi-core EKF the lowest core;
- specific force: ``IMU`` (AccX/Y/Z, body FRD; instance 0);
- where the vehicle is: the ``EV`` events ARMED / DISARMED,
  LAND_COMPLETE / LAND_COMPLETE_MAYBE / NOT_LANDED (ArduCopter's land
  detector), ``ARM`` messages, and the range finder ``RFND`` (facing down,
  status good) for the distance to the ground.
- whether the estimate is valid: the EKF's solution status, ``XKF4.SS``
  (EKF3), else ``NKF4.SS`` (EKF2), the one of the EKF the altitude came
  from first; of several cores the primary's (the messages whose core ``C``
  is the primary index ``PI`` they carry). ``SS`` is ArduPilot's
  ``nav_filter_status`` word (``libraries/AP_NavEKF/AP_Nav_Common.h``,
  logged by ``AP_NavEKF3_Logging.cpp`` ``Log_Write_XKF4``); the rows where
  the latest status lacks ``vert_vel`` (bit 2) or ``vert_pos`` (bit 5), or
  is older than three of its own steps, are dropped (:func:`.airborne.status_rules`).
  A log without either message is read as before, with a note that the
  estimate's validity was not checked.

Times are the messages' ``TimeUS`` (µs since boot). Everything is
interpolated onto a uniform grid (``rate_hz``) over the span where position,
attitude and thrust overlap; the report gives the firmware (from the log's
``MSG`` or ``VER``), the sources, the native rates and the rows dropped.
"""
from __future__ import annotations

import contextlib
import io
import math
import os
import sys
from pathlib import Path

import numpy as np

from flightcore.constants import G_M_S2
from flightcore.dataset import TARGET_COLUMN, Dataset
from flightcore.residual import thrust_up_from_norm
from flightcore.vehicle import P600_MASS_KG

from . import airborne as ab
from . import ardupilot as ap
from .base import LogReport, RetrainError, check_reader_args, common_grid, finish, log_ned_to_enu, residual_column
from .signals import gap_s, hold, interp, interp_quat, quat_ned_frd_from_euler, unique_sorted

__all__ = ["from_dataflash", "read_dataflash"]

# the messages read and, of each, the fields used (reading only those is most of the speed)
FIELDS = {
    "CTUN": ("TimeUS", "ThO", "ThH", "Alt", "CRt"),
    "ATT": ("TimeUS", "Roll", "Pitch", "Yaw"),
    "IMU": ("TimeUS", "I", "AccX", "AccY", "AccZ"),
    "XKF1": ("TimeUS", "C", "PD", "VD"),
    "NKF1": ("TimeUS", "PD", "VD"),
    # the EKF's solution status (nav_filter_status) and the primary core's index
    "XKF4": ("TimeUS", "C", "SS", "PI"),
    "NKF4": ("TimeUS", "C", "SS", "PI"),
    "RFND": ("TimeUS", "Instance", "Dist", "Stat", "Orient"),
    "EV": ("TimeUS", "Id"),
    "ARM": ("TimeUS", "ArmState"),
    "PARM": ("TimeUS", "Name", "Value"),
    "MSG": ("TimeUS", "Message"),
    "VER": ("FWS",),
    "RCOU": ("TimeUS",) + tuple(f"C{i}" for i in range(1, 15)),
}
WANTED = list(FIELDS)
DF_HEAD = b"\xa3\x95"
# fields read leniently (a value that does not parse is NaN, not a refusal of the log)
LENIENT = {"XKF4", "NKF4"}
RFND_STATUS_GOOD = 4
ROTATION_PITCH_270 = 25  # facing down


@contextlib.contextmanager
def _quiet(sink: io.StringIO):
    """What DFReader prints about the bytes it skips goes to ``sink``, not
    to the terminal: its Python prints and its C indexer's (file descriptor 2)."""
    import tempfile

    sys.stderr.flush()
    with tempfile.TemporaryFile() as tmp, contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        saved = os.dup(2)
        os.dup2(tmp.fileno(), 2)
        try:
            yield
        finally:
            os.dup2(saved, 2)
            os.close(saved)
            tmp.seek(0)
            sink.write(tmp.read().decode(errors="replace"))


def read_dataflash(path: Path, wanted=WANTED) -> dict[str, list[dict]]:
    """The log's messages of the ``wanted`` types as dicts of their fields
    (DFReader's scaling of its format characters applied), by type."""
    from pymavlink import DFReader

    with open(path, "rb") as fh:
        head = fh.read(8000)
    text = b"FMT," in head and DF_HEAD not in head[:16]
    if not text and DF_HEAD not in head[:528]:
        raise RetrainError(f"ardupilot log {path}: not a DataFlash log (no A3 95 message header, no text FMT line)")
    if text:
        try:
            head.decode("utf-8")
        except UnicodeDecodeError:
            raise RetrainError(f"ardupilot log {path}: not a DataFlash text log (not UTF-8)") from None
    sink = io.StringIO()  # DFReader prints what it skips; the report counts it
    out: dict[str, list[dict]] = {k: [] for k in wanted}
    try:
        with _quiet(sink):
            reader = DFReader.DFReader_text(str(path)) if text else DFReader.DFReader_binary(str(path))
            try:
                while True:
                    m = reader.recv_match(type=list(wanted))
                    if m is None:
                        break
                    name = m.get_type()
                    have = m.fmt.colhash
                    if name in LENIENT:
                        out[name].append({f: _lenient(m, f) for f in FIELDS[name] if f in have})
                    else:
                        out[name].append({f: getattr(m, f) for f in FIELDS.get(name, ()) if f in have})
            finally:
                reader.close()
    except RetrainError:
        raise
    except MemoryError:
        raise RetrainError(f"ardupilot log {path}: not a readable DataFlash log (too large for memory)") from None
    except Exception as exc:
        msg = " ".join(str(exc).split()) or type(exc).__name__
        raise RetrainError(f"ardupilot log {path}: not a readable DataFlash log ({msg})") from None
    skipped = sum(1 for ln in sink.getvalue().splitlines() if ln.startswith("bad header"))
    out["_skipped_bytes"] = skipped  # type: ignore[assignment]
    return out


def _lenient(m, field: str):
    """A field's value, NaN where it does not parse (a text log's ``nan`` in an integer field)."""
    try:
        return getattr(m, field)
    except (TypeError, ValueError, OverflowError):
        return math.nan


def _col(msgs: list[dict], *fields, scale=1.0) -> np.ndarray:
    return np.array([[float(m.get(f, math.nan)) for f in fields] for m in msgs], dtype=np.float64) * scale


def _t(msgs: list[dict]) -> np.ndarray:
    if msgs and "TimeUS" in msgs[0]:
        return _col(msgs, "TimeUS")[:, 0] * 1e-6
    if msgs and "TimeMS" in msgs[0]:
        return _col(msgs, "TimeMS")[:, 0] * 1e-3
    return np.full(len(msgs), np.nan)


def _lowest(msgs: list[dict], field: str) -> tuple[list[dict], str]:
    """The messages of the lowest instance/core (``field``), and a note when there were several."""
    ids = sorted({m.get(field) for m in msgs if m.get(field) is not None})
    if len(ids) <= 1:
        return msgs, ""
    return [m for m in msgs if m.get(field) == ids[0]], f"{field} {ids[0]} of {len(ids)}"


def _params(parm: list[dict]) -> tuple[dict[str, float], dict[str, list]]:
    """(last value of each parameter, its (time s, value) changes)."""
    series: dict[str, list] = {}
    for m in parm:
        name = str(m.get("Name", "")).strip("\x00")
        try:
            v = float(m.get("Value"))
        except (TypeError, ValueError):
            continue
        t = float(m.get("TimeUS", math.nan)) * 1e-6 if "TimeUS" in m else math.nan
        series.setdefault(name, []).append((t, v))
    return {k: v[-1][1] for k, v in series.items()}, series


def from_dataflash(
    path: str | os.PathLike,
    *,
    mass_kg: float = P600_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
) -> Dataset:
    """Rebuild the dataset's columns from an ArduPilot DataFlash log, airborne rows only.

    The signals come from the messages the module docstring lists; the rows
    are kept while armed, not landed nor in the land detector's "maybe
    landed" transient, and at least ``min_height_m`` above where the vehicle
    stood (by range finder where it is good in the air, else by altitude).
    :class:`~.base.NeverAirborne` when no row is; ``ds.meta["log_report"]``
    says what was used and dropped.
    """
    path = check_reader_args(path, residual, rate_hz)
    what = f"ardupilot log {path}"
    msgs = read_dataflash(path)
    report = LogReport(path=str(path), kind="dataflash", autopilot="ArduPilot")
    skipped = msgs.pop("_skipped_bytes")
    if skipped:
        report.notes.append(f"{skipped} corrupt or unknown byte(s) skipped by DFReader")
    for m in msgs["MSG"]:
        v = ap.version_from_text(str(m.get("Message", "")))
        if v:
            report.version = v
            break
    else:
        for m in msgs["VER"]:
            v = ap.version_from_text(str(m.get("FWS", "")))
            if v:
                report.version = v
                break
    if not any(msgs[k] for k in WANTED):
        raise RetrainError(f"{what}: no message of the kinds a retrain reads ({', '.join(WANTED)})", report)
    params, param_series = _params(msgs["PARM"])

    # altitude and climb rate (NED)
    tried = ["XKF1 (PD, VD)", "NKF1 (PD, VD)", "CTUN (Alt, CRt)"]
    pos, pos_ekf = None, None
    for i, name in enumerate(("XKF1", "NKF1")):
        ms = [m for m in msgs[name] if "PD" in m and "VD" in m]
        if len(ms) > 1:
            ms, note = _lowest(ms, "C")
            if note:
                report.notes.append(f"{name}: EKF {note} used")
            pos = (_t(ms), _col(ms, "PD")[:, 0], _col(ms, "VD")[:, 0])
            report.use("altitude and climb rate", f"{name}.PD, VD", tried[:i])
            pos_ekf = name
            break
    if pos is None:
        ms = [m for m in msgs["CTUN"] if "Alt" in m and "CRt" in m]
        if len(ms) > 1:
            # CTUN.CRt is int16 cm/s (its FMTU multiplier 1e-2); Alt metres up
            pos = (_t(ms), -_col(ms, "Alt")[:, 0], -_col(ms, "CRt")[:, 0] * 1e-2)
            report.use("altitude and climb rate", "CTUN.Alt, CRt (cm/s)", tried[:2])
    if pos is None:
        report.tried["altitude and climb rate"] = tried
        raise RetrainError(f"{what} has no altitude and climb rate: tried {', '.join(tried)}", report)
    t_lp, z_ned, vz_ned = unique_sorted(*pos)

    att = [m for m in msgs["ATT"] if all(f in m for f in ("Roll", "Pitch", "Yaw"))]
    if len(att) < 2:
        report.tried["attitude"] = ["ATT (Roll, Pitch, Yaw)"]
        raise RetrainError(f"{what} has no attitude: tried ATT (Roll, Pitch, Yaw)", report)
    e = np.radians(_col(att, "Roll", "Pitch", "Yaw"))
    t_at, q_at = unique_sorted(_t(att), quat_ned_frd_from_euler(e[:, 0], e[:, 1], e[:, 2]))
    report.use("attitude", "ATT.Roll, Pitch, Yaw")

    # thrust (0..1 of full thrust)
    tried = ["CTUN.ThO", "RCOU (thrust curve)"]
    ctun = [m for m in msgs["CTUN"] if "ThO" in m]
    if len(ctun) > 1:
        t_ts, thr = unique_sorted(_t(ctun), _col(ctun, "ThO")[:, 0])
        report.use("thrust", "CTUN.ThO (thrust demand, angle boost included)")
    elif len(msgs["RCOU"]) > 1:
        ch, ch_src = ap.motor_channels(params)
        rc = msgs["RCOU"]
        P = _col(rc, *[f"C{c}" for c in ch])
        frac, model = ap.thrust_from_pwm(P, params)
        t_ts, thr = unique_sorted(_t(rc), frac)
        report.use("thrust", f"RCOU C{ch} ({ch_src}): {model}", tried[:1])
    else:
        report.tried["thrust"] = tried
        raise RetrainError(f"{what} has no thrust command: tried {', '.join(tried)}; none is in the log", report)

    grid = common_grid(report, what, rate_hz, t_lp, t_at, t_ts)
    dt = 1.0 / rate_hz
    n = len(grid)

    q = interp_quat(grid, t_at, q_at, gap_s(t_at))
    thrust_norm = interp(grid, t_ts, thr, gap_s(t_ts))
    body = {}
    imu = [m for m in msgs["IMU"] if all(f in m for f in ("AccX", "AccY", "AccZ"))]
    if len(imu) > 1:
        imu, note = _lowest(imu, "I")
        if note:
            report.notes.append(f"IMU: {note} used")
        t_im, A = unique_sorted(_t(imu), _col(imu, "AccX", "AccY", "AccZ"))
        body["specific_force"] = np.column_stack([interp(grid, t_im, A[:, i], gap_s(t_im)) for i in range(3)])
        report.use("specific force", "IMU.AccX, AccY, AccZ")
    elif residual == "accel":
        report.tried["specific force"] = ["IMU (AccX, AccY, AccZ)"]
        raise RetrainError(f"{what} has no specific force for --residual accel: tried IMU (AccX, AccY, AccZ)",
                           report)
    enu = log_ned_to_enu(interp(grid, t_lp, z_ned, gap_s(t_lp)), interp(grid, t_lp, vz_ned, gap_s(t_lp)), q, **body)
    z_up, vz_up = enu.z_up_m, enu.vz_up_m_s

    keep = _airborne(msgs, grid, z_up, min_height_m, report, what, rate_hz)
    keep = _estimate_valid(msgs, grid, keep, pos_ekf, report)

    hover_source = "argument"
    hover = hover_thrust
    if hover is None:
        hh = [m for m in ctun if "ThH" in m]
        hv = interp(grid, *unique_sorted(_t(hh), _col(hh, "ThH")[:, 0]), gap_s(_t(hh))) if len(hh) > 1 else None
        ok = None if hv is None else keep & np.isfinite(hv) & (hv > 0) & (hv < 1)
        if ok is not None and ok.any():
            hover = float(np.median(hv[ok]))
            hover_source = "CTUN.ThH (learned hover thrust, median in the air)"
            report.notes.append(f"CTUN.ThH in the air: {np.min(hv[ok]):.4f} to {np.max(hv[ok]):.4f}")
        elif param_series.get("MOT_THST_HOVER"):
            hover = params["MOT_THST_HOVER"]
            hover_source = f"parameter MOT_THST_HOVER ({hover:.4g})"
        else:
            tried = ["CTUN.ThH", "parameter MOT_THST_HOVER"]
            report.tried["hover thrust"] = tried
            raise RetrainError(f"{what} has no hover thrust: tried {', '.join(tried)}; give it (--hover-thrust)",
                               report)
    report.use("hover thrust", hover_source)
    if not 0 < hover < 1:
        raise RetrainError(f"{what}: hover thrust {hover} is not in (0, 1)", report)
    thrust_up = thrust_up_from_norm(thrust_norm, hover, mass_kg, enu.r33_enu_flu)
    az_up = enu.up["specific_force"] - G_M_S2 if body else np.full(n, np.nan)
    res = residual_column(residual, vz_up, thrust_up, az_up, mass_kg, dt_s=dt)
    cols = {"t_s": grid, "z_up_m": z_up, "vz_up_m_s": vz_up, "az_up_m_s2": az_up,
            "thrust_norm": thrust_norm, "thrust_up_N": thrust_up,
            # the autopilot flew its own setpoints: the feedback's thrust is the total
            "thrust_fb_up_N": thrust_up, TARGET_COLUMN: res}
    meta = {"source": str(path), "kind": "dataflash", "mass_kg": mass_kg, "hover_thrust_norm": float(hover),
            "hover_thrust_source": hover_source, "residual_method": residual, "rate_hz": rate_hz,
            "min_height_m": min_height_m}
    return finish(report, cols, meta, keep, rate_hz)


def _event_state(t_grid, events, codes: dict[int, float], before: float):
    """Held state from events ``(time, id)``: ``codes`` maps an event id to
    the state it sets; None when the log has none of those events."""
    ev = [(t, codes[i]) for t, i in events if i in codes and math.isfinite(t)]
    if not ev:
        return None
    ev.sort(key=lambda x: x[0])
    a = np.array(ev, dtype=np.float64)
    return hold(t_grid, a[:, 0], a[:, 1], before=before)


def _airborne(msgs, grid, z_up, min_height_m: float, report: LogReport, what: str, rate_hz: float):
    n = len(grid)
    events = [(float(m.get("TimeUS", math.nan)) * 1e-6, int(m.get("Id", -1))) for m in msgs["EV"]]
    armed = _event_state(grid, events, {ap.EV_ARMED: 1.0, ap.EV_DISARMED: 0.0}, before=0.0)
    arm_msgs = [m for m in msgs["ARM"] if "ArmState" in m]
    if arm_msgs:  # the arming messages (Copter 4.0+) say it directly
        t_a, s = unique_sorted(_t(arm_msgs), _col(arm_msgs, "ArmState")[:, 0])
        armed = hold(grid, t_a, s, before=0.0)
        report.use("armed", "ARM.ArmState")
    elif armed is not None:
        report.use("armed", "EV ARMED/DISARMED")
    # 1 landed, 2 maybe landed, 0 flying; ArduCopter starts landed
    land = _event_state(grid, events, {ap.EV_LAND_COMPLETE: 1.0, ap.EV_LAND_COMPLETE_MAYBE: 2.0,
                                       ap.EV_NOT_LANDED: 0.0}, before=1.0)
    if land is not None:
        report.use("landed", "EV LAND_COMPLETE/LAND_COMPLETE_MAYBE/NOT_LANDED")
    landed = None if land is None else land == 1.0
    height, height_src = z_up, "altitude above where it stood"
    rf = [m for m in msgs["RFND"] if "Dist" in m]
    if rf and "Orient" in rf[0]:
        rf = [m for m in rf if int(m.get("Orient", ROTATION_PITCH_270)) == ROTATION_PITCH_270]
    if len(rf) > 1:
        rf, _ = _lowest(rf, "Instance")
        good = np.array([int(m.get("Stat", RFND_STATUS_GOOD)) == RFND_STATUS_GOOD for m in rf])
        t_r, dist, g = unique_sorted(_t(rf), _col(rf, "Dist")[:, 0], good)
        air = ~landed if landed is not None else np.ones(n, dtype=bool)
        ok_air = hold(grid, t_r, g.astype(float), before=0)[air] > 0
        if g.sum() > 1 and ok_air.size and ok_air.mean() > 0.5:
            height = interp(grid, t_r[g], dist[g], gap_s(t_r))
            height_src = "RFND.Dist (range finder facing down, status good)"
    report.use("height above ground", height_src)
    ground = ab.ground_level(height, landed if landed is not None and landed.any() else None)
    with np.errstate(invalid="ignore"):
        near = height <= ground + min_height_m
    keep = ab.apply_rules(n, [
        (ab.DISARMED, None if armed is None else armed == 0),
        (ab.LANDED, landed),
        (ab.MAYBE_LANDED, None if land is None else land == 2.0),
        (ab.NEAR_GROUND, near),
        (ab.NO_HEIGHT, ~np.isfinite(height)),
    ], report)
    if not keep.any():
        ab.refuse_never_airborne(report, what, n, rate_hz)
    return keep


def _estimate_valid(msgs, grid, keep, pos_ekf: str | None, report: LogReport) -> np.ndarray:
    """``keep`` less the airborne rows whose EKF solution status lacks the
    vertical bits or is stale (:func:`.airborne.status_rules`); a note when
    the log has no status."""
    order = ("NKF4", "XKF4") if pos_ekf == "NKF1" else ("XKF4", "NKF4")
    tried = [f"{k}.SS" for k in order]
    name = next((k for k in order if any("SS" in m for m in msgs[k])), None)
    if name is None:
        report.tried["estimate validity"] = tried
        report.notes.append(f"the estimate's validity was not checked: the log has no EKF solution status "
                            f"({', '.join(tried)})")
        return keep
    ms = [m for m in msgs[name] if "SS" in m]
    cores = sorted({c for c in (ab.flag_word(m.get("C")) for m in ms) if math.isfinite(c)})
    what = f"{name}.SS (EKF{'3' if name == 'XKF4' else '2'} solution status: vert_vel, vert_pos)"
    if len(cores) > 1:
        prim = [m for m in ms if "PI" in m and ab.flag_word(m.get("C")) == ab.flag_word(m.get("PI"))]
        if prim:
            used = sorted({int(ab.flag_word(m["C"])) for m in prim})
            ms = prim
            what += f", the primary core's (C = PI; core {', '.join(map(str, used))} of {len(cores)})"
            alt = sorted({c for c in (ab.flag_word(m.get("C")) for m in msgs.get(pos_ekf or "", []))
                          if math.isfinite(c)})
            if alt and used != [int(alt[0])]:
                report.notes.append(f"{name}: the primary core's status (core {', '.join(map(str, used))}) "
                                    f"checks the altitude of core {int(alt[0])}")
        else:  # no primary index to go by: the lowest core, as for the altitude
            ms = [m for m in ms if ab.flag_word(m.get("C")) == cores[0]]
            what += f", core {int(cores[0])} of {len(cores)} (no message names its primary core)"
    t = np.array([ab.number(m.get("TimeUS")) for m in ms], dtype=np.float64) * 1e-6
    words = np.array([ab.flag_word(m.get("SS")) for m in ms], dtype=np.float64)
    stale, invalid, bound = ab.status_rules(grid, t, words)
    bound_txt = "no bound: one message" if not math.isfinite(bound) else f"{bound:.3g} s"
    report.use("estimate validity", f"{what}; stale after {bound_txt}", tried[:order.index(name)])
    return ab.apply_rules(len(grid), [(ab.ESTIMATE_STALE, stale), (ab.ESTIMATE_INVALID, invalid)], report, keep)
