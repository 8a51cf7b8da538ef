"""``companion identify-lag LOG...``: the motors' time constant from recorded flights.

    companion identify-lag flight.csv [more logs] [--mass KG] [--json]

Reads the logs as ``companion retrain`` does (the companion's CSV, MAVLink
.tlog, PX4 .ulg, ArduPilot .bin/.log; airborne part only) and identifies,
per log, the first-order lag between the commanded thrust and what the
accelerometer shows (:func:`companion.identify.identify_motor_tau`). The
value goes into ``companion retrain --motor-tau`` and ``[vehicle]
motor_tau_s``, the residual target a retrained model and its in-flight
refits fit (flown in cold starts, without a model, it did no better than
the paper's ``0``: CHANGELOG, 2026-12-24). A flight whose thrust hardly moves (hover, a
slow multisine) cannot tell the lags apart and is reported as not
identified: fly ``companion run --trajectory random --no-feedforward`` for
it. Exit status 0 when at least one log identified the lag, 3 when none
did, 2 on a bad file or flag.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Sequence

import numpy as np

from .identify import identify_motor_tau

MIN_ROWS = 1000  # 10 s at 100 Hz


def build_parser() -> argparse.ArgumentParser:
    from .retrain import add_log_reading_args

    ap = argparse.ArgumentParser(prog="companion identify-lag", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("logs", nargs="+", type=Path, metavar="LOG", help="flight logs (.csv, .tlog, .ulg, .bin, .log)")
    add_log_reading_args(ap)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def identify_logs(dataset, rate_hz: float) -> list[dict]:
    """Per source of ``dataset`` (a :func:`companion.retrain.load_training_set`
    result): the lag fit on that log's rows."""
    cols = dataset.columns
    src = np.asarray(cols["source_index"]) if "source_index" in cols else np.zeros(len(dataset))
    mass = float(dataset.meta.get("mass_kg"))
    out = []
    for i, info in enumerate(dataset.meta.get("sources", [{}])):
        rows = src == i
        if "tracking" in cols:  # the companion's own CSV: the trajectory's rows
            rows &= np.asarray(cols["tracking"]) == 1
        fit = identify_motor_tau(np.asarray(cols["thrust_up_N"])[rows], np.asarray(cols["az_up_m_s2"])[rows],
                                 float(info.get("mass_kg", mass)), dt_s=1.0 / rate_hz, min_samples=MIN_ROWS)
        out.append({"path": info.get("path"), "kind": info.get("kind"), **fit.as_dict()})
    return out


def main(argv: Sequence[str] | None = None) -> int:
    from flightcore.dataset import DatasetError
    from flightcore.extras import MissingExtraError

    from .retrain import RetrainError, load_training_set, log_flag_error

    args = build_parser().parse_args(argv)
    bad = log_flag_error(args)
    if bad:
        print(f"companion identify-lag: error: {bad}", file=sys.stderr)
        return 2
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            ds = load_training_set(args.logs, mass_kg=args.mass, hover_thrust=args.hover_thrust,
                                   rate_hz=args.rate, min_height_m=args.min_height)
            fits = identify_logs(ds, args.rate)
    except (RetrainError, DatasetError, OSError, MissingExtraError, ValueError) as exc:
        print(f"companion identify-lag: error: {exc}", file=sys.stderr)
        return 2
    found = [f["motor_tau_s"] for f in fits if f["identified"]]
    tau = float(np.median(found)) if found else None
    if args.json:
        print(json.dumps({"logs": fits, "motor_tau_s": tau}, indent=2, default=float))
    else:
        for f in fits:
            if f["identified"]:
                what = f"{1e3 * f['motor_tau_s']:.1f} ms (fast-varying variance {f['contrast']:.2f} of the command's)"
            elif f["contrast"] != f["contrast"]:  # NaN: too short to try
                what = f"not identified (too short: at least {MIN_ROWS} rows in the air)"
            else:
                what = (f"not identified (the thrust hardly moves: fly the random trajectory; fast-varying "
                        f"variance {f['contrast']:.2f} of the command's)")
            print(f"{f['path']}: {f['kind']}, {f['samples']} rows: motor time constant {what}")
        if tau is not None:
            print(f"[vehicle] motor_tau_s = {tau:.4f}")
    if tau is None:
        print("companion identify-lag: no log identified the motors' lag", file=sys.stderr)
        return 3
    return 0
