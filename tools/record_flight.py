#!/usr/bin/env python3
"""Record one flight (no feedforward) as a dataset, with flowsim's truth.

    python -m tools.record_flight --scene ground --trajectory multisine --duration 200 --seed 1 --out ground-ms-1.csv

flowsim runs in lockstep on loopback; the companion flies the trajectory in
the scene's band and records every tick; the true residual from flowsim's
log is merged in (columns residual_true_N and, across the flow,
residual_true_x_N, residual_true_y_N), matched on vehicle time. The
result is one CSV in the shared dataset format, ready for
tools/bench_prediction.py. The paper's regimes: ``--scene open
--amplitudes high`` (high altitude), ``--scene ground`` (near ground).
``--start-y 0.6`` takes off 0.6 m off the centre line (in the confined
scene's culvert: 0.39 m from the near wall, where the flow pulls sideways).
"""
from __future__ import annotations

import argparse
import sys
import tempfile


from companion.flight import DATASET_COLUMNS, Flight, FlightConfig, Phase
from companion.link import VehicleLink
from harness.metrics import merge_truth_columns
from companion.predictors import make_predictor
from harness.sitl import FlowsimProcess
from companion.trajectory import band_above_home, make_trajectory
from flightcore.scenes import SCENES
from flightcore.dataset import DatasetWriter, read
from flightcore.vehicle import P600_MASS_KG


def record(scene: str, trajectory: str, duration_s: float, seed: int, out: str, amplitudes: str = "auto",
           tracking_only: bool = True, start_y_m: float | None = None, motor_tau_s: float = 0.0) -> int:
    lo, hi = band_above_home(scene)
    traj = make_trajectory(trajectory, lo, hi, duration_s, seed=seed, amplitudes=amplitudes)
    extra = [] if start_y_m is None else ["--start-y", repr(float(start_y_m))]
    with tempfile.TemporaryDirectory() as tmp:
        fs = FlowsimProcess(scene, lockstep=True, speed=0.0, seed=seed, log_dir=tmp, extra_args=extra)
        with fs:
            link = VehicleLink(fs.endpoint)
            try:
                res = Flight(link, traj, make_predictor("none"), FlightConfig(feedforward=False, motor_tau_s=motor_tau_s)).run(timeout_s=3600)
            finally:
                link.close()
        if res.phase is not Phase.DONE:
            raise SystemExit(f"record_flight: the flight did not complete: {res.reason}")
        truth = read(fs.log_file())
    cols = res.columns
    merge_truth_columns(cols, truth.columns)
    keep = cols["tracking"] == 1 if tracking_only else slice(None)
    meta = {"source": "companion+flowsim", "scene": scene, "trajectory": trajectory, "amplitudes": amplitudes,
            "duration_s": duration_s, "seed": seed, "mass_kg": P600_MASS_KG, "control_dt_s": 0.01, "start_y_m": start_y_m}
    n = 0
    with DatasetWriter(out, meta=meta, columns=DATASET_COLUMNS) as w:
        for k in range(len(cols["t_s"])) if not tracking_only else [i for i, f in enumerate(keep) if f]:
            w.write({c: float(cols[c][k]) for c in DATASET_COLUMNS})
            n += 1
    return n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", default="ground", choices=sorted(SCENES))
    ap.add_argument("--trajectory", default="multisine", choices=["multisine", "random"])
    ap.add_argument("--amplitudes", default="auto", choices=["auto", "high", "ground"])
    ap.add_argument("--duration", type=float, default=200.0, help="trajectory length in s (paper: 200)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--all-phases", action="store_true", help="keep take-off and landing rows too")
    ap.add_argument("--start-y", type=float, default=None, metavar="M",
                    help="take off M m off the scene's centre line (flowsim --start-y), e.g. near a culvert wall")
    ap.add_argument("--out", required=True, help="output CSV")
    a = ap.parse_args(argv)
    n = record(a.scene, a.trajectory, a.duration, a.seed, a.out, a.amplitudes, not a.all_phases, a.start_y)
    print(f"{a.out}: {n} rows", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
