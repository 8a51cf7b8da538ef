"""What every log reader shares: the error, the per-log report, the NED->ENU
step, and the assembly of the dataset's columns from a log's signals.

A reader (:mod:`.ulog`, :mod:`.tlog`, :mod:`.dataflash`, :mod:`.csvlog`)
finds each signal in whichever message or topic its log has, writes down in a
:class:`LogReport` which one it used and which it tried, resamples them,
converts them once from NED/FRD (:func:`log_ned_to_enu`), drops the rows that
are not airborne (:mod:`.airborne`) and hands the result to
:func:`residual_column` and :func:`finish`.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from flightcore import frames
from flightcore.dataset import COLUMNS, TARGET_COLUMN, Dataset
from flightcore.residual import residual_accelerometer, residual_velocity_difference

from .signals import median_rate_hz, uniform_grid

__all__ = ["RetrainError", "NeverAirborne", "LogReport", "LogENU", "log_ned_to_enu", "RESIDUAL_METHODS",
           "check_method", "check_reader_args", "full_columns", "select", "common_grid", "residual_column", "finish", "residual_stats"]

RESIDUAL_METHODS = ("velocity", "accel")


class RetrainError(ValueError):
    """A log cannot be turned into a training set (names the file and what it lacks).

    ``report`` is the :class:`LogReport` of what was read before the refusal,
    when there is one (``companion retrain --report`` prints it)."""

    def __init__(self, message: str, report: "LogReport | None" = None):
        super().__init__(message)
        self.report = report


class NeverAirborne(RetrainError):
    """The log was read, but no sample of it is in the air (a bench run, a
    log of the vehicle on the ground): refused as such, with its report."""


@dataclass
class LogReport:
    """What one log gave and how: the lines of ``companion retrain --report``
    and the object of ``--json``, per log.

    ``sources`` maps each signal to the message/topic and field it came from;
    ``tried`` lists, per signal, the candidates looked for in order;
    ``dropped`` counts the rows dropped per reason (each row once, under the
    first rule that drops it); ``notes`` says what else is worth knowing
    (appended data, a multi-instance topic, a corrupt tail)."""

    path: str
    kind: str
    autopilot: str = "unknown"
    version: str = "unknown"
    duration_s: float = math.nan
    rate_hz: float = math.nan
    samples: int = 0
    rows: int = 0
    airborne_s: float = 0.0
    dropped: dict = field(default_factory=dict)
    sources: dict = field(default_factory=dict)
    tried: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    mass_kg: float = math.nan
    hover_thrust_norm: float = math.nan
    hover_thrust_source: str = ""
    residual_method: str = ""
    residual_mean_m_s2: float = math.nan
    residual_std_m_s2: float = math.nan
    validation: dict | None = None
    refused: str | None = None

    def use(self, signal: str, source: str, tried=()) -> str:
        """Record that ``signal`` comes from ``source`` (after ``tried``)."""
        self.sources[signal] = source
        if tried:
            self.tried[signal] = list(tried)
        return source

    def to_json(self) -> dict:
        d = asdict(self)
        for k, v in d.items():
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None
        return d


def check_method(residual: str) -> None:
    if residual not in RESIDUAL_METHODS:
        raise RetrainError(f"residual method must be one of {RESIDUAL_METHODS}, not {residual!r}")


def check_reader_args(path, residual: str, rate_hz: float = 100.0) -> Path:
    """A reader's arguments checked: the file exists, the method and the rate are valid."""
    check_method(residual)
    path = Path(path)
    if not path.is_file():
        raise RetrainError(f"{path}: no such file")
    if not rate_hz > 0:
        raise RetrainError("rate_hz must be > 0")
    return path


@dataclass(frozen=True)
class LogENU:
    """A log's kinematics in the dataset's frame (world ENU, body FLU), per row."""

    z_up_m: np.ndarray
    vz_up_m_s: np.ndarray
    r33_enu_flu: np.ndarray  # world-up component of body up: cos of the tilt
    up: dict  # name -> world-up component of that body-FRD vector


def log_ned_to_enu(z_ned_m, vz_ned_m_s, q_ned_frd, **frd_vectors) -> LogENU:
    """The one place where a log's NED/FRD quantities (a .tlog's MAVLink
    messages, a .ulg's uORB topics, a DataFlash log's EKF and IMU messages:
    NED by definition) become the dataset's world-ENU ones: the altitude and
    climb rate up, ``r33_enu_flu`` of the attitude quaternions ``q_ned_frd``
    (T, 4), and the world-up component of each body-FRD vector given by name,
    (T, 3) each (the accelerometer's specific force, PX4's thrust setpoint)."""
    q = np.asarray(q_ned_frd, dtype=np.float64)
    return LogENU(z_up_m=-np.asarray(z_ned_m, dtype=np.float64), vz_up_m_s=-np.asarray(vz_ned_m_s, dtype=np.float64),
                  r33_enu_flu=frames.r33_enu_flu(q),
                  up={name: frames.frd_to_up(q, v) for name, v in frd_vectors.items()})


def full_columns(cols: dict[str, np.ndarray], n: int) -> dict[str, np.ndarray]:
    """Every dataset column (NaN where unknown), the dataset's order first."""
    out = {k: np.asarray(cols[k], dtype=np.float64) if k in cols else np.full(n, np.nan) for k in COLUMNS}
    for k, v in cols.items():
        if k not in out:
            out[k] = np.asarray(v, dtype=np.float64)
    return out


def select(ds: Dataset, keep: np.ndarray) -> Dataset:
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


def common_grid(report: LogReport, what: str, rate_hz: float, t_position, t_attitude, t_thrust) -> np.ndarray:
    """The uniform ``rate_hz`` grid over the span where position, attitude
    and thrust all have samples; the log's duration and native rates go to
    the report. RetrainError where they do not overlap, or span more than a
    flight could (broken timestamps)."""
    t0 = max(t_position[0], t_attitude[0], t_thrust[0])
    t1 = min(t_position[-1], t_attitude[-1], t_thrust[-1])
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise RetrainError(f"{what}: position, attitude and thrust do not overlap in time", report)
    if (t1 - t0) * rate_hz > 5e7:
        raise RetrainError(f"{what}: spans {t1 - t0:.3g} s: not a flight (broken timestamps)", report)
    report.duration_s = float(t1 - t0)
    report.notes.append(f"native rates: position {median_rate_hz(t_position):.0f} Hz, attitude "
                        f"{median_rate_hz(t_attitude):.0f} Hz, thrust {median_rate_hz(t_thrust):.0f} Hz")
    return uniform_grid(t0, t1, rate_hz)


def residual_column(residual: str, vz_up, thrust_up_N, az_up, mass_kg: float, dt_s=None, t_s=None,
                    max_gap_s: float = math.inf) -> np.ndarray:
    """The residual target per row: the velocity difference over ``[t_k,
    t_k+1]`` (``dt_s`` a uniform grid's step, else the steps of ``t_s``, NaN
    where a step is not in ``(0, max_gap_s]``) or the accelerometer variant."""
    n = len(vz_up)
    res = np.full(n, np.nan)
    if residual == "accel":
        return residual_accelerometer(az_up, thrust_up_N, mass_kg)
    if dt_s is not None:
        res[:-1] = residual_velocity_difference(vz_up[:-1], vz_up[1:], thrust_up_N[:-1], mass_kg, dt_s)
        return res
    dt = np.diff(t_s)
    r = residual_velocity_difference(vz_up[:-1], vz_up[1:], thrust_up_N[:-1], mass_kg, dt)
    r[~((dt > 0) & (dt <= max_gap_s))] = np.nan
    res[:-1] = r
    return res


def residual_stats(ds: Dataset) -> dict:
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


def finish(report: LogReport, cols: dict[str, np.ndarray], meta: dict, keep: np.ndarray,
           rate_hz: float) -> Dataset:
    """The dataset of the kept rows, the report completed: rows, airborne
    seconds, the rows dropped for a gap in an input, the residual's statistics."""
    n = len(keep)
    full = Dataset(full_columns(cols, n), meta)
    finite = np.all(np.isfinite(full.inputs), axis=1)
    gaps = int(np.count_nonzero(keep & ~finite))
    if gaps:
        report.dropped["no fresh sample of an input (a gap in the log, or NaN)"] = gaps
    ds = select(full, keep)
    report.samples = n
    report.rows = len(ds)
    report.rate_hz = float(rate_hz)
    report.airborne_s = len(ds) / rate_hz if rate_hz > 0 else math.nan
    report.mass_kg = float(meta.get("mass_kg", math.nan))
    report.residual_method = str(meta.get("residual_method", ""))
    if "hover_thrust_norm" in meta:
        report.hover_thrust_norm = float(meta["hover_thrust_norm"])
        report.hover_thrust_source = str(meta.get("hover_thrust_source", ""))
    st = residual_stats(ds)
    report.residual_mean_m_s2, report.residual_std_m_s2 = st["residual_mean_m_s2"], st["residual_std_m_s2"]
    ds.meta["log_report"] = report
    return ds
