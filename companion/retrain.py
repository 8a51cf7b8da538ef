"""``companion retrain LOG... --out MODEL.npz``: fit a readout from recorded flights.

The training set comes from any mix of logs, one reader per kind
(:mod:`companion.logs`):

- the companion's own dataset CSV (``flightcore.dataset`` format, ``.csv``),
- a MAVLink telemetry log (``.tlog``): the companion's, PX4's or ArduPilot's,
- a PX4 ULog (``.ulg``, the ``ulog`` extra), v1.6 to today's topic layout,
- an ArduPilot DataFlash log (``.bin``, or its text form ``.log``).

Each log is turned into the dataset's columns (world ENU, z up, SI; the logs
are NED/FRD by definition, converted in one place, :func:`log_ned_to_enu`),
only its airborne rows kept (:mod:`companion.logs.airborne`: armed, off the
ground and, where the log carries the estimator's own status, with a valid
and fresh vertical estimate: a ULog's ``z_valid`` / ``v_z_valid``, a DataFlash
log's ``XKF4`` / ``NKF4`` ``SS``, a tlog's ``ESTIMATOR_STATUS`` /
``EKF_STATUS_REPORT`` flags; without one the report notes it was not
checked), and the
residual target is reconstructed by the same formulas the companion uses in
flight (:mod:`flightcore.residual`): the velocity difference
``m((vz[k+1] - vz[k])/Ts + g) - f_u[k]`` or the accelerometer variant
``m(a_z + g) - f_u``, ``f_u`` the thrust command over the hover thrust times
the weight, rotated to world up. The readout is fitted through the default
reservoir of the chosen predictor on the first two thirds of the rows (time
order) and validated on the last third; the saved ``.npz`` loads with
``PRCPredictor.load`` (and so in the daemon). ``--report`` prints, per log,
its kind and version, duration, airborne seconds, the rate used, the source
of each signal, the rows dropped and why, the residual's mean and spread and
the fitted readout's error on that log's validation rows; ``--json`` the same
as one object per log (``sources``).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from flightcore.dataset import TARGET_COLUMN, Dataset, DatasetError, training_pairs
from flightcore.extras import MissingExtraError
from flightcore.vehicle import P600_MASS_KG
from reservoir.registry import MODEL_FILE_PREDICTORS

from .logs.base import (RESIDUAL_METHODS, LogENU, NeverAirborne, RetrainError, log_ned_to_enu,
                        residual_stats as _residual_stats, select as _select)
from .logs.csvlog import TRAIN_PHASES, from_csv as _from_csv
from .logs.dataflash import from_dataflash
from .logs.report import format_log_report
from .logs.tlog import DEFAULT_HOVER_THRUST, from_tlog
from .logs.ulog import HOVER_VAR_CONVERGED, converged_hover_thrust, from_ulog

__all__ = [
    "RetrainError",
    "NeverAirborne",
    "ModelRejected",
    "SOURCE_KINDS",
    "source_kind",
    "from_csv",
    "from_tlog",
    "from_ulog",
    "from_dataflash",
    "log_ned_to_enu",
    "LogENU",
    "converged_hover_thrust",
    "HOVER_VAR_CONVERGED",
    "TRAIN_PHASES",
    "load_training_set",
    "retrain",
    "main",
]

SOURCE_KINDS = {".csv": "csv", ".tlog": "tlog", ".ulg": "ulog", ".bin": "dataflash", ".log": "dataflash"}
DEFAULT_MASS_KG = P600_MASS_KG


class ModelRejected(RetrainError):
    """The fitted model failed its own validation; it was not written (``force`` writes it anyway)."""


# inputs and targets beyond these are no flight of a multicopter (a log's
# garbage, e.g. 1e308): such rows are dropped like NaN ones
PHYSICAL_LIMITS = {"vz_up_m_s": 100.0, "thrust_up_N": 1e5, "z_up_m": 1e5, TARGET_COLUMN: 1e5}


def source_kind(path: str | os.PathLike) -> str:
    """"csv", "tlog", "ulog" or "dataflash" from the file name; RetrainError otherwise."""
    suffix = Path(path).suffix.lower()
    try:
        return SOURCE_KINDS[suffix]
    except KeyError:
        raise RetrainError(
            f"{path}: unknown log type {suffix or '(no extension)'!r}; expected a dataset .csv, a MAVLink "
            f".tlog, a PX4 .ulg or an ArduPilot DataFlash .bin (.log in its text form)"
        ) from None


def from_csv(path: str | os.PathLike) -> Dataset:
    """The companion's (or flowsim's) dataset CSV, its in-air training rows
    (:func:`companion.logs.csvlog.from_csv`; the P600's mass where the file does not give one)."""
    return _from_csv(path, default_mass_kg=DEFAULT_MASS_KG)


# ----------------------------------------------------------------- all of them

def _read_one(p, kind: str, *, mass_kg, hover_thrust, residual, rate_hz, min_height_m) -> Dataset:
    if kind == "csv":
        try:
            return from_csv(p)
        except DatasetError as exc:
            raise RetrainError(str(exc)) from None
        except UnicodeDecodeError:
            raise RetrainError(f"{p}: not a dataset CSV (binary, not UTF-8 text)") from None
        except ValueError as exc:
            raise RetrainError(f"{p}: not a readable dataset CSV ({exc})") from None
    if kind == "tlog":
        return from_tlog(p, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual, min_height_m=min_height_m)
    reader = from_ulog if kind == "ulog" else from_dataflash
    return reader(p, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual, rate_hz=rate_hz,
                  min_height_m=min_height_m)


def load_training_set(
    paths: Iterable[str | os.PathLike],
    *,
    mass_kg: float = DEFAULT_MASS_KG,
    hover_thrust: float | None = None,
    residual: str = "velocity",
    rate_hz: float = 100.0,
    min_height_m: float = 0.05,
    motor_tau_s: float | None = None,
) -> Dataset:
    """One dataset from any mix of .csv, .tlog, .ulg and .bin/.log files, in the given order.

    ``motor_tau_s``: the target of every file made again with the thrust the
    motors deliver, lagging the command by this time constant (s), as the
    companion computes it in flight with ``[vehicle] motor_tau_s``; None:
    each file's as it is (a companion's dataset: as it was flown; a PX4 or
    ArduPilot log: the commanded thrust, the paper's target).

    The result's ``meta["sources"]`` lists each file with its report (kind,
    version, rows, sources of each signal, rows dropped and why, hover
    thrust, residual statistics); its ``source_index`` column says which
    file each row came from. No target spans two files. A file that cannot
    be used raises :class:`RetrainError` (:class:`NeverAirborne` for one
    that never leaves the ground) whose ``reports`` holds the reports of the
    files read so far and of that one.
    """
    paths = list(paths)
    if not paths:
        raise RetrainError("no logs given")
    parts, sources = [], []
    for i, p in enumerate(paths):
        try:
            kind = source_kind(p)
            if not Path(p).is_file():
                raise RetrainError(f"{p}: no such file")
            ds = _read_one(p, kind, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual,
                           rate_hz=rate_hz, min_height_m=min_height_m)
            if len(ds) == 0:
                rep = ds.meta.get("log_report")
                why = "; ".join(f"{k}: {v}" for k, v in rep.dropped.items()) if rep is not None else ""
                raise RetrainError(f"{p}: no usable rows (in the air, with finite inputs)"
                                   + (f": of {rep.samples} rows, {why}" if why else ""), rep)
        except RetrainError as exc:
            exc.reports = [s for s in sources] + ([exc.report.to_json()] if exc.report is not None else [])
            raise
        if motor_tau_s is not None:
            from .identify import residual_with_lag

            ds.columns[TARGET_COLUMN] = residual_with_lag(ds.columns, motor_tau_s,
                                                          float(ds.meta.get("mass_kg", mass_kg)), residual)
            ds.meta["motor_tau_s"] = float(motor_tau_s)
        ds.columns[TARGET_COLUMN][0] = np.nan  # the previous file's last row has no target here
        ds.columns["source_index"] = np.full(len(ds), float(i))
        report = ds.meta.pop("log_report")
        info = report.to_json()
        for k in ("mass_kg", "hover_thrust_norm", "hover_thrust_source", "residual_method", "rows_dropped", "segments"):
            if k in ds.meta:
                info[k] = ds.meta[k]
        # the target's motor lag: a companion's dataset says what it flew with, other logs the command's (0)
        info["motor_tau_s"] = float(ds.meta.get("motor_tau_s", 0.0) or 0.0)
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
    split: str = "time",
    motor_tau_s: float | None = None,
) -> dict:
    """Fit the readout of ``predictor``'s default reservoir and validate it.

    The first ``train_fraction`` of the rows (time order) train, the rest
    validate (``alpha``: the ridge penalty, default the predictor's): the reservoir runs through all rows from rest, so the
    validation rows see the state the training rows left. With ``split="per-log"``
    the first ``train_fraction`` of each log trains and the rest of it
    validates, so that every log of a combined set is both fitted and
    scored (the input scaling then comes from the training rows). The saved model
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
    if split not in SPLITS:
        raise RetrainError(f"split must be one of {SPLITS}, not {split!r}")
    if dataset is None:
        if paths is None:
            raise RetrainError("give the logs (paths) or a dataset")
        dataset = load_training_set(paths, mass_kg=mass_kg, hover_thrust=hover_thrust, residual=residual,
                                    rate_hz=rate_hz, min_height_m=min_height_m, motor_tau_s=motor_tau_s)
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
    y_fit = np.where(valid, y, np.nan)
    pred = make_predictor(predictor) if alpha is None else make_predictor(predictor, alpha=alpha)
    washout = pred.washout
    fit_mask, val_mask = _split(dataset, valid, train_fraction, split, washout)
    if fit_mask.sum() < 10 or val_mask.sum() < 2:
        wild_n = dataset.meta.get("rows_out_of_physical_range", 0)
        raise RetrainError(f"too few usable rows to fit and validate ({int(valid.sum())} pairs of {n} rows"
                           + (f"; {wild_n} rows dropped with values out of any physical range" if wild_n else "")
                           + ")")
    t0 = time.perf_counter()
    if split == "time":  # the reservoir runs from rest through the training rows, then on
        n_tr = int(round(n * train_fraction))
        pred.fit(U[:n_tr], y_fit[:n_tr])
    else:  # through all rows; the input scaling from the training rows only
        pred.reservoir.fit_scaling(U[fit_mask])
        pred.fit(U, np.where(fit_mask, y, np.nan), fit_scaling=False)
    fit_s = time.perf_counter() - t0
    taus = sorted({s.get("motor_tau_s", 0.0) for s in dataset.meta.get("sources", [])})
    R = pred.collect_features(U)
    yhat = pred.readout.predict(R).reshape(-1)
    yv, pv = y[val_mask], yhat[val_mask]
    yt, pt = y[fit_mask], yhat[fit_mask]
    # the last residual known when predicting at t_k is residual_N[k-1]
    r = dataset.columns[TARGET_COLUMN]
    last = np.full(n, np.nan)
    last[1:] = r[:-1]
    lv = last[val_mask]
    okl = np.isfinite(lv)
    report = {
        "predictor": predictor,
        "alpha": pred.alpha,
        "residual": residual,
        "motor_tau_s": taus[0] if len(taus) == 1 else None,
        "n_samples": int(n),
        "n_pairs": int(valid.sum()),
        "n_train": int(fit_mask.sum()),
        "n_validate": int(val_mask.sum()),
        "split": split,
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
    _per_log_validation(dataset, report, y, yhat, fit_mask, val_mask)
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
            rejected = ModelRejected(f"the model fails its validation ({'; '.join(problems)}); not written to {out} "
                                f"(--force writes it anyway; more or more varied data, or a larger --alpha)")
            rejected.fit_report = report
            raise rejected
    if out is not None:
        if len(taus) == 1:  # which target the model predicts: the daemon compares it with its own
            pred.readout.meta["target_motor_tau_s"] = taus[0]
        report["model"] = str(pred.save(out))
    return report


SPLITS = ("time", "per-log")


def _split(dataset: Dataset, valid: np.ndarray, train_fraction: float, split: str, washout: int):
    """(rows fitted, rows validated), full-length masks. "time": the first
    ``train_fraction`` of all rows train, the rest validate; "per-log": of
    each log, its first ``train_fraction`` train and the rest validate. The
    first ``washout`` rows of the sequence (of each log, per log) are the
    reservoir's start-up and fit nothing."""
    n = len(valid)
    fit = np.zeros(n, dtype=bool)
    val = np.zeros(n, dtype=bool)
    idx = dataset.columns.get("source_index")
    if split == "time" or idx is None:
        n_tr = int(round(n * train_fraction))
        fit[:n_tr] = valid[:n_tr]
        fit[:washout] = False
        val[n_tr:] = valid[n_tr:]
        return fit, val
    for i in np.unique(idx):
        rows = np.flatnonzero(idx == i)
        k = int(round(len(rows) * train_fraction))
        fit[rows[washout:k]] = True
        val[rows[max(k, washout):]] = True
    return fit & valid, val & valid


def _per_log_validation(dataset: Dataset, report: dict, y, yhat, fit_mask, val_mask) -> None:
    """Each log's share of the fit: its rows' error in the validation part
    (NRMSE against that log's own spread) and in the training part."""
    from reservoir.tasks import nrmse as _nrmse

    idx = dataset.columns.get("source_index")
    if idx is None:
        return
    m = float(dataset.meta.get("mass_kg", math.nan))
    for i, info in enumerate(report["sources"]):
        mine = idx == i
        v = val_mask & mine
        f = fit_mask & mine
        out = {"n_validate": int(v.sum()), "n_train": int(f.sum()),
               "rmse_train_N": float(np.sqrt(np.mean((y[f] - yhat[f]) ** 2))) if f.any() else math.nan}
        if v.sum() >= 2:
            rmse = float(np.sqrt(np.mean((y[v] - yhat[v]) ** 2)))
            out.update(nrmse=_nrmse(y[v], yhat[v]), rmse_N=rmse, rmse_m_s2=rmse / m)
        info["validation"] = {k: (None if isinstance(x, float) and not math.isfinite(x) else x) for k, x in out.items()}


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


def add_log_reading_args(ap: argparse.ArgumentParser) -> None:
    """The flags of how logs are read (--mass, --hover-thrust, --rate,
    --min-height), shared by retrain and identify-lag; :func:`log_flag_error`
    checks them."""
    ap.add_argument("--mass", type=float, default=DEFAULT_MASS_KG, metavar="KG",
                    help=f"vehicle mass for .tlog/.ulg/.bin (default {DEFAULT_MASS_KG} kg)")
    ap.add_argument("--hover-thrust", type=float, default=None, metavar="NORM",
                    help="normalised hover thrust; default: the log's (.ulg: the converged hover_thrust_estimate, "
                         "else MPC_THR_HOVER; .bin: CTUN.ThH, else MOT_THST_HOVER; .tlog: MPC_THR_HOVER or "
                         f"MOT_THST_HOVER, else {DEFAULT_HOVER_THRUST} for PX4)")
    ap.add_argument("--rate", type=float, default=100.0, metavar="HZ",
                    help="grid a .ulg or .bin is resampled onto (default 100)")
    ap.add_argument("--min-height", type=float, default=0.05, metavar="M",
                    help="a row of a .ulg, .bin or .tlog counts as in the air this far above where the vehicle "
                         "stood (default 0.05 m)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="companion retrain",
        description="Fit the PRC readout from recorded flights (the companion's dataset .csv, a MAVLink .tlog "
                    "of PX4 or ArduPilot, a PX4 .ulg, an ArduPilot DataFlash .bin/.log), several of them and "
                    "of different kinds combined, and write a model file the companion loads. Only the "
                    "airborne part of each log is used.",
    )
    ap.add_argument("logs", nargs="+", type=Path, metavar="LOG",
                    help="dataset .csv, MAVLink .tlog, PX4 .ulg, ArduPilot .bin (or text .log)")
    ap.add_argument("--out", type=Path, required=True, metavar="MODEL.npz", help="model file to write")
    ap.add_argument("--predictor", choices=list(MODEL_FILE_PREDICTORS), default="prc",
                    help="reservoir (default prc: the map; prc-laser: the laser model, slower)")
    ap.add_argument("--residual", choices=RESIDUAL_METHODS, default="velocity",
                    help="target reconstructed from logs: velocity difference (default) or accelerometer")
    add_log_reading_args(ap)
    ap.add_argument("--motor-tau", type=float, default=None, metavar="S",
                    help="the motors' time constant: every log's target made with the thrust the motors deliver, "
                         "lagging the command by S seconds, as the companion computes it in flight with "
                         "[vehicle] motor_tau_s = S (`companion identify-lag` finds it); the model records it. "
                         "Default: each log's target as it is (a companion dataset: as flown; other logs: the "
                         "commanded thrust, the paper's target)")
    ap.add_argument("--alpha", type=_alpha, default=None, metavar="A",
                    help="ridge penalty, a number or 'gcv' (default: the predictor's, 1e-4)")
    ap.add_argument("--split", choices=SPLITS, default="time",
                    help="validation rows: 'time' (default) the last third of all rows; 'per-log' the last third of "
                         "each log, the rest of each trains (for logs of different kinds or vehicles)")
    ap.add_argument("--fit-all", action="store_true",
                    help="after validating, refit on all rows and save that (default: save the validated fit)")
    ap.add_argument("--force", action="store_true",
                    help="write the model even when it fails its validation (validation NRMSE >= 1, no better "
                         "than predicting the mean, or predictions beyond the vehicle's weight); without it such "
                         "a model is not written and the exit status is 3")
    ap.add_argument("--report", action="store_true",
                    help="print, per log: kind and version, duration, airborne seconds, the rate used, the source "
                         "of each signal, the rows dropped and why, the residual's mean and spread (m/s^2) and "
                         "the readout's validation error on its rows (also for a log that is refused)")
    ap.add_argument("--json", action="store_true",
                    help="print one JSON object; its 'sources' has one object per log with what --report prints")
    return ap


def _print_reports(reports: list[dict], as_json: bool, error: str | None = None, fit: dict | None = None) -> None:
    if as_json:
        out = dict(fit) if fit is not None else {"sources": reports}
        if error is not None:
            out["error"] = error
        print(json.dumps(out, indent=2, default=float))
        return
    for r in reports:
        print("\n".join(format_log_report(r)))


def log_flag_error(args) -> str | None:
    """The first of the log-reading flags (--mass, --rate, --min-height,
    --hover-thrust) out of its range, as "NAME VALUE: out of range" (NaN is
    out of every range); None when all are in. Also --motor-tau, where the
    command has it (retrain)."""
    tau = getattr(args, "motor_tau", None)
    for name, v, ok in (("--mass", args.mass, 0 < args.mass <= 1000), ("--rate", args.rate, 1 <= args.rate <= 10000),
                        ("--min-height", args.min_height, 0 <= args.min_height <= 100),
                        ("--hover-thrust", args.hover_thrust, args.hover_thrust is None or 0 < args.hover_thrust < 1),
                        ("--motor-tau", tau, tau is None or 0 <= tau <= 1)):
        if not ok:
            return f"{name} {v}: out of range"
    return None


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    bad = log_flag_error(args)
    if bad:
        print(f"companion retrain: error: {bad}", file=sys.stderr)
        return 2
    show = args.report or args.json
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            rep = retrain(args.logs, args.out, predictor=args.predictor, fit_all=args.fit_all, mass_kg=args.mass,
                          hover_thrust=args.hover_thrust, residual=args.residual, rate_hz=args.rate,
                          min_height_m=args.min_height, alpha=args.alpha, check=True, force=args.force,
                          split=args.split, motor_tau_s=args.motor_tau)
    except ModelRejected as exc:
        if show and getattr(exc, "fit_report", None) is not None:
            _print_reports(exc.fit_report["sources"], args.json, str(exc), exc.fit_report)
        print(f"companion retrain: error: {exc}", file=sys.stderr)
        return 3
    except (RetrainError, DatasetError, OSError, MissingExtraError) as exc:
        if show and getattr(exc, "reports", None):
            _print_reports(exc.reports, args.json, str(exc))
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
        if args.report:
            _print_reports(rep["sources"], False)
        else:
            for s in rep["sources"]:
                hov = (f", hover thrust {s['hover_thrust_norm']:.4f} ({s['hover_thrust_source']})"
                       if s.get("hover_thrust_norm") is not None else "")
                print(f"{s['path']}: {s['kind']}, {s['rows']} rows{hov}, residual "
                      f"{s['residual_mean_m_s2']:+.3f} ± {s['residual_std_m_s2']:.3f} m/s²")
        print(f"{rep['predictor']}: {rep['n_train']} rows fitted in {rep['fit_s']:.2f} s, "
              f"{rep['n_validate']} validated: NRMSE {rep['nrmse']:.3f} (RMSE {rep['rmse_N']:.3f} N; "
              f"last known residual: NRMSE {rep['nrmse_last_known']:.3f})")
        tau = rep.get("motor_tau_s")
        lag = f", target with the motors' lag of {tau * 1e3:.1f} ms" if tau else ""
        print(f"model written to {rep['model']} ({rep['saved_fit']} rows{lag})")
    if rep.get("validation"):
        print(f"companion retrain: warning: written with --force although it fails its validation "
              f"({'; '.join(rep['validation'])}); do not fly this readout", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
