"""The one dataset format shared by flowsim, the companion and the predictors.

A dataset is a plain CSV file with a header row of named columns, one row per
100 Hz control tick, plus an optional JSON sidecar ``<file>.meta.json`` with
the units, the vehicle mass and where the data came from. Anything that reads
CSV reads it (``numpy.genfromtxt(names=True)``, pandas, a spreadsheet); the
project's own code is not needed.

Frames and timing
-----------------
All vectors are world ENU, z up, SI units. Row ``k`` is the control tick at
vehicle time ``t_s[k]``:

- ``z_up_m``, ``vz_up_m_s``: the state at ``t_k`` (from LOCAL_POSITION_NED).
- ``thrust_up_N``: the world-z component of the thrust commanded at ``t_k``
  (held over ``[t_k, t_k+1]``).
- ``residual_N``: the residual force over ``[t_k, t_k+1]`` reconstructed from
  telemetry, ``m((vz[k+1] - vz[k])/Ts + g) - thrust_up_N[k]`` (the paper's
  formula) or its accelerometer variant; known only at ``t_k+1``, so writers
  fill it one tick late.
- ``residual_true_N``: what the simulator really applied over the same
  interval (flowsim only; NaN where unknown). Evaluation only.
- ``prediction_N``: the predictor's estimate, made at ``t_k``, of
  ``residual_N[k + 1]``, the interval over which a setpoint sent at ``t_k``
  acts on the vehicle (one tick of transport delay).

A one-step-ahead predictor is therefore trained on pairs
``(inputs[k], residual_N[k + 1])``: see :func:`training_pairs`.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np

# Column name -> (unit, meaning). The order is the file's column order.
COLUMNS: dict[str, tuple[str, str]] = {
    "t_s": ("s", "vehicle time (time_boot_ms / time_usec of the telemetry)"),
    "z_up_m": ("m", "altitude, world ENU z"),
    "vz_up_m_s": ("m/s", "vertical velocity, world ENU z"),
    "az_up_m_s2": ("m/s^2", "accelerometer, rotated to world ENU, gravity removed"),
    "thrust_norm": ("1", "normalised collective thrust command (ATTITUDE_TARGET.thrust)"),
    "thrust_up_N": ("N", "commanded thrust, world ENU z component"),
    "thrust_fb_up_N": ("N", "the part of thrust_up_N the autopilot's feedback asked for: thrust_up_N minus the feedforward's share (m a_ff of the setpoint it flew)"),
    "z_ref_up_m": ("m", "altitude reference"),
    "vz_ref_up_m_s": ("m/s", "vertical velocity reference"),
    "az_ref_up_m_s2": ("m/s^2", "vertical acceleration reference (before feedforward)"),
    "residual_N": ("N", "residual force over [t_k, t_k+1] from telemetry"),
    "residual_true_N": ("N", "residual the simulator applied (flowsim only, NaN otherwise)"),
    "prediction_N": ("N", "predicted residual_N[k+1], made at t_k"),
    "ff_acc_up_m_s2": ("m/s^2", "feedforward acceleration sent at t_k (-prediction/m, clamped)"),
    "readout_version": ("1", "version of the readout that made the prediction (0: none)"),
    # across the flow (beyond the paper, which models z only); world ENU
    "x_enu_m": ("m", "position, world ENU x"),
    "y_enu_m": ("m", "position, world ENU y"),
    "vx_enu_m_s": ("m/s", "velocity, world ENU x"),
    "vy_enu_m_s": ("m/s", "velocity, world ENU y"),
    "thrust_x_N": ("N", "commanded thrust, world ENU x component"),
    "thrust_y_N": ("N", "commanded thrust, world ENU y component"),
    "residual_x_N": ("N", "residual force along world ENU x over [t_k, t_k+1] from telemetry"),
    "residual_y_N": ("N", "residual force along world ENU y over [t_k, t_k+1] from telemetry"),
    "residual_true_x_N": ("N", "residual the simulator applied along x (flowsim only, NaN otherwise)"),
    "residual_true_y_N": ("N", "residual the simulator applied along y (flowsim only, NaN otherwise)"),
}

# The three reservoir inputs, in the paper's order xi = [v_z, f_z, p_z]. The
# thrust input is the feedback's thrust, not the total: with the feedforward
# in the loop, the total carries the prediction back into the input (the
# residual is largely what the thrust compensates) and the loop runs away.
# Without feedforward both are the same; datasets without the column use
# thrust_up_N.
INPUT_COLUMNS: tuple[str, str, str] = ("vz_up_m_s", "thrust_fb_up_N", "z_up_m")
TARGET_COLUMN = "residual_N"


class DatasetError(ValueError):
    """A dataset file is missing, malformed or lacks required columns."""


@dataclass
class Dataset:
    """Columns of a recorded flight as float64 arrays of equal length."""

    columns: dict[str, np.ndarray]
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        lengths = {len(v) for v in self.columns.values()}
        if len(lengths) > 1:
            raise DatasetError(f"columns have different lengths: {sorted(lengths)}")

    def __len__(self) -> int:
        return len(next(iter(self.columns.values()))) if self.columns else 0

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self.columns[name]
        except KeyError:
            raise DatasetError(
                f"dataset has no column {name!r}; it has {sorted(self.columns)}"
            ) from None

    def require(self, names: Iterable[str]) -> None:
        missing = [n for n in names if n not in self.columns]
        if missing:
            raise DatasetError(
                f"dataset lacks the column(s) {missing}; it has {sorted(self.columns)}"
            )

    @property
    def inputs(self) -> np.ndarray:
        """The reservoir inputs xi_k = [vz, f_z, z], shape (T, 3)."""
        self.require(("vz_up_m_s", "thrust_up_N", "z_up_m"))
        thrust = self.columns["thrust_up_N"]
        fb = self.columns.get("thrust_fb_up_N")
        if fb is not None:  # rows without the feedback's thrust fall back to the total
            thrust = np.where(np.isfinite(fb), fb, thrust)
        return np.column_stack([self.columns["vz_up_m_s"], thrust, self.columns["z_up_m"]])

    def slice(self, start: int | None = None, stop: int | None = None) -> "Dataset":
        return Dataset({k: v[start:stop] for k, v in self.columns.items()}, dict(self.meta))

    @staticmethod
    def concat(parts: Sequence["Dataset"]) -> "Dataset":
        if not parts:
            raise DatasetError("no datasets to concatenate")
        names = [n for n in parts[0].columns if all(n in p.columns for p in parts)]
        return Dataset(
            {n: np.concatenate([p.columns[n] for p in parts]) for n in names},
            dict(parts[0].meta),
        )


def training_pairs(ds: Dataset, horizon: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inputs ``xi[k]`` and targets ``residual_N[k + horizon]``.

    Returns ``(U, y, valid)`` with ``U`` of shape (T, 3) (every row, so a
    stateful predictor can be driven through the whole sequence), ``y`` of
    shape (T,) (NaN where the target is unknown) and ``valid`` a boolean mask
    of the rows with a finite input and target.
    """
    U = ds.inputs
    y = ahead(ds[TARGET_COLUMN], horizon)
    valid = np.isfinite(y) & np.all(np.isfinite(U), axis=1)
    return U, y, valid


def ahead(values, horizon: int = 1) -> np.ndarray:
    """``values[k + horizon]`` at row k, NaN where that row does not exist."""
    if horizon < 0:
        raise ValueError("horizon must be >= 0")
    r = np.asarray(values, dtype=float)
    y = np.full(len(r), np.nan)
    if len(r) > horizon:
        y[: len(r) - horizon] = r[horizon:]
    return y


#: per axis of world ENU: the inputs (velocity, commanded thrust, position)
#: and the target, the paper's triple carried over to x and y
AXIS_COLUMNS: dict[str, tuple[tuple[str, str, str], str]] = {
    "x": (("vx_enu_m_s", "thrust_x_N", "x_enu_m"), "residual_x_N"),
    "y": (("vy_enu_m_s", "thrust_y_N", "y_enu_m"), "residual_y_N"),
}


def axis_pairs(ds: Dataset, axis: str = "z", horizon: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`training_pairs` for one world axis: ``"z"`` is the paper's
    (inputs [v_z, f_z, p_z], target ``residual_N``); ``"x"``/``"y"`` use that
    axis's velocity, commanded thrust and position and ``residual_x_N`` /
    ``residual_y_N`` (beyond the paper)."""
    if axis == "z":
        return training_pairs(ds, horizon)
    if axis not in AXIS_COLUMNS:
        raise ValueError(f"axis must be x, y or z, not {axis!r}")
    names, target = AXIS_COLUMNS[axis]
    ds.require(names + (target,))
    U = np.column_stack([ds[n] for n in names])
    y = ahead(ds[target], horizon)
    valid = np.isfinite(y) & np.all(np.isfinite(U), axis=1)
    if not valid.any():
        raise DatasetError(f"no row has finite {', '.join(names + (target,))}: this flight was not recorded "
                           "with the lateral columns (the companion logs them since 2026-12-14)")
    return U, y, valid


def write_meta(path: str | os.PathLike, meta: Mapping) -> None:
    meta_path = Path(str(path) + ".meta.json")
    full = {"columns": {k: {"unit": u, "meaning": m} for k, (u, m) in COLUMNS.items()}}
    full.update(meta)
    tmp = meta_path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(full, indent=2, default=float))
    os.replace(tmp, meta_path)


def read(path: str | os.PathLike) -> Dataset:
    """Read a dataset CSV (and its sidecar, when present).

    A truncated last line, as a crash may leave, is dropped.
    """
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path}: no such dataset file")
    text = path.read_text()
    if not text.strip():
        raise DatasetError(f"{path}: empty file")
    lines = text.splitlines()
    if not text.endswith("\n") and len(lines) > 1:
        lines = lines[:-1]  # torn write at a crash
    reader = csv.reader(io.StringIO("\n".join(lines)))
    header = next(reader)
    if not header or any(not h for h in header):
        raise DatasetError(f"{path}: malformed header {header!r}")
    rows = []
    for lineno, row in enumerate(reader, start=2):
        if len(row) != len(header):
            raise DatasetError(
                f"{path}:{lineno}: {len(row)} fields where the header has {len(header)}"
            )
        try:
            rows.append([float(x) if x else math.nan for x in row])
        except ValueError as exc:
            raise DatasetError(f"{path}:{lineno}: {exc}") from None
    data = np.array(rows, dtype=np.float64).reshape(len(rows), len(header))
    meta = {}
    meta_path = Path(str(path) + ".meta.json")
    if meta_path.exists():
        try:
            meta = json.loads(meta_path.read_text())
        except json.JSONDecodeError as exc:
            raise DatasetError(f"{meta_path}: not valid JSON ({exc})") from None
    return Dataset({h: data[:, i].copy() for i, h in enumerate(header)}, meta)


_PLAIN_TYPES = frozenset((float, int, bool))


def _field(v) -> str:
    """One value as :meth:`DatasetWriter.write` writes it."""
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return ""
    return repr(float(v)) if not isinstance(v, int) else str(v)


class DatasetWriter:
    """Append rows to a dataset CSV so that a crash loses at most ``flush_s``.

    Rows are written in the column order of :data:`COLUMNS` (missing values
    become empty fields, read back as NaN). The file is flushed to the OS
    after every ``flush_rows`` rows and fsync'ed every ``fsync_rows`` rows, so
    ``kill -9`` leaves a readable file at most a second behind.

    ``fsync_in_thread``: the fsyncs (and the last one, at :meth:`close`) run
    in a thread of their own, so that a slow storage (an SD card's or
    eMMC's fsync takes 10-100 ms) never holds the caller, a control loop;
    an fsync that failed raises its ``OSError`` from the next :meth:`write`
    or :meth:`close`. ``os.fsync`` releases the interpreter lock.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        meta: Mapping | None = None,
        columns: Sequence[str] = tuple(COLUMNS),
        flush_rows: int = 10,
        fsync_rows: int = 100,
        fsync_in_thread: bool = False,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.columns = tuple(columns)
        self._fh = open(self.path, "w", newline="", buffering=1 << 16)
        self._fh.write(",".join(self.columns) + "\n")
        self._fh.flush()
        self._n = 0
        self._flush_rows = flush_rows
        self._fsync_rows = fsync_rows
        self._fsync_error: OSError | None = None
        self._fsync_thread: threading.Thread | None = None
        if fsync_in_thread:
            self._fsync_wanted = threading.Event()
            self._closing = False
            self._fsync_thread = threading.Thread(target=self._fsync_loop, args=(self._fh,),
                                                  name=f"fsync {self.path.name}", daemon=True)
            self._fsync_thread.start()
        if meta is not None:
            write_meta(self.path, meta)

    def _fsync_loop(self, fh) -> None:
        while True:
            self._fsync_wanted.wait()
            self._fsync_wanted.clear()
            closing = self._closing
            try:
                os.fsync(fh.fileno())
            except OSError as exc:
                self._fsync_error = exc
            if closing:
                try:
                    fh.close()  # (closes the descriptor even when its last flush fails)
                except OSError as exc:
                    self._fsync_error = self._fsync_error or exc
                return

    def _raise_fsync_error(self) -> None:
        if self._fsync_error is not None:
            exc, self._fsync_error = self._fsync_error, None
            raise exc

    def _fsync(self) -> None:
        if self._fsync_thread is None:
            os.fsync(self._fh.fileno())
        else:
            self._raise_fsync_error()
            self._fsync_wanted.set()

    def write(self, row: Mapping[str, float]) -> None:
        """One row: each column's value, empty when missing or NaN; an
        integer as it is, anything else as ``repr(float(v))``."""
        vals = list(map(row.get, self.columns))
        if _PLAIN_TYPES.issuperset(map(type, vals)):
            # Python floats, ints and bools only (a control loop's row, at
            # 100 Hz): their repr is the field, in one pass in C
            line = ",".join(map(repr, vals))
            if "nan" in line:  # (only a NaN's repr has it) -> an empty field; two passes: NaNs side by side
                line = ("," + line + ",").replace(",nan,", ",,").replace(",nan,", ",,")[1:-1]
        else:
            line = ",".join(map(_field, vals))
        self._fh.write(line + "\n")
        self._n += 1
        if self._n % self._flush_rows == 0:
            self._fh.flush()
        if self._n % self._fsync_rows == 0:
            self._fsync()

    @property
    def rows_written(self) -> int:
        return self._n

    def close(self, wait: bool = True) -> None:
        """Flush, fsync and close. With ``fsync_in_thread`` the last fsync
        and the close are the thread's: ``wait=False`` returns at once (a
        control loop rotating its file), ``wait=True`` waits for them."""
        t = self._fsync_thread
        if t is None:
            if not self._fh.closed:
                try:
                    self._fh.flush()
                    os.fsync(self._fh.fileno())
                finally:
                    self._fh.close()
            return
        if not self._closing:
            self._closing = True
            try:
                self._fh.flush()
            except OSError:
                self._fsync_wanted.set()  # the thread still closes the file
                raise
            self._fsync_wanted.set()
        if wait:
            t.join()
            self._raise_fsync_error()

    def __enter__(self) -> "DatasetWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
