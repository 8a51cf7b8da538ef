#!/usr/bin/env python
"""Recompute a recorded flight's residual target with the motors' lag.

    python research/tools/retarget_motor_lag.py IN.csv OUT.csv [--motor-tau 0.03] [--mass 3.3]

Reads a dataset CSV (the companion's or record_flight's), replaces
``residual_N`` (row k: the residual over [t_k, t_k+1]) by
``m((vz[k+1] - vz[k])/dt + g) - T_felt[k]``, ``T_felt`` the thrust a
first-order motor of time constant ``--motor-tau`` delivers over the tick
while the commanded ``thrust_up_N[k]`` is held (what the companion computes in
flight with ``[vehicle] motor_tau_s``), and writes the CSV and its
``.meta.json`` beside it. Rows whose target was unknown stay unknown; a
telemetry gap (> 50 ms) restarts the motor settled on the next command.
Only meaningful for flights without feedforward, where the target did not
shape the flight. ``--motor-tau 0`` reproduces the paper's target.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path

import numpy as np

from companion.identify import SAMPLE_COLUMNS, residual_with_lag


def retarget(rows: list[dict], motor_tau_s: float, mass_kg: float) -> int:
    """Rewrite ``residual_N`` in ``rows`` (in place) with the companion's own
    estimator, fed the rows as its ticks (:func:`companion.identify.residual_with_lag`);
    returns how many changed."""
    cols = {c: np.array([float(r.get(c) or math.nan) for r in rows]) for c in SAMPLE_COLUMNS}
    new = residual_with_lag(cols, motor_tau_s, mass_kg)
    changed = 0
    for r, v in zip(rows, new):
        old = r.get("residual_N", "")
        if old not in ("", "nan") and math.isfinite(float(old)):
            r["residual_N"] = repr(float(v))
            changed += 1
    return changed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("input", type=Path)
    ap.add_argument("output", type=Path)
    ap.add_argument("--motor-tau", type=float, default=0.03, help="motor time constant, s (default 0.03: P600)")
    ap.add_argument("--mass", type=float, default=3.3, help="vehicle mass, kg (default 3.3: P600)")
    a = ap.parse_args(argv)
    if not (a.motor_tau >= 0 and a.mass > 0):
        ap.error("--motor-tau must be >= 0 and --mass > 0")
    if a.output.resolve() == a.input.resolve():
        ap.error("OUT must not be IN (the recorded target would be lost)")
    try:
        with open(a.input, newline="") as f:
            rows = list(csv.DictReader(f))
    except OSError as exc:
        ap.error(f"cannot read {a.input}: {exc}")
    need = {"t_s", "vz_up_m_s", "thrust_up_N", "residual_N"}
    if not rows or not need <= set(rows[0]):
        ap.error(f"{a.input}: not a dataset CSV with columns {sorted(need)}")
    n = retarget(rows, a.motor_tau, a.mass)
    a.output.parent.mkdir(parents=True, exist_ok=True)
    with open(a.output, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
        w.writeheader()
        w.writerows(rows)
    meta_in = Path(str(a.input) + ".meta.json")
    meta = json.loads(meta_in.read_text()) if meta_in.exists() else {}
    meta["residual_target"] = {"motor_tau_s": a.motor_tau, "mass_kg": a.mass, "from": str(a.input),
                               "by": "research/tools/retarget_motor_lag.py"}
    Path(str(a.output) + ".meta.json").write_text(json.dumps(meta, indent=1))
    print(f"{a.output}: {n} targets recomputed with motor tau {a.motor_tau:g} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
