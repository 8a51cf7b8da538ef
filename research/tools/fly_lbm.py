#!/usr/bin/env python
"""Fly one closed-loop flight against the live LBM (``flowsim --residual lbm``).

flowsim runs the lattice-Boltzmann flow coupled to the vehicle in lockstep
(the box follows the vehicle; four BEM actuator disks at the commanded rotor
speeds; the airframe's momentum exchange), the companion flies take-off, a
multisine in the scene's band and the landing over MAVLink, following vehicle
time, so it does not notice that each 10 ms tick takes a fifth of a second of
wall time. With ``--ff`` it flies the demo: once without feedforward, then
with the PRC fitted on that flight and refitting in flight. Prints each
flight's vehicle and wall time, real-time factor,
altitude RMSE and the true residual the flow produced.

    python research/tools/fly_lbm.py [--scene ground] [--duration 8] [--ff] [--out lbm-flight] [--json]

About 17 wall seconds per vehicle second here (0.04 m lattice, 2 threads):
the default flight (24 s of vehicle time) takes about 7 minutes.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


LBM_ARGS = ["--residual", "lbm", "--lockstep-timeout", "30"]  # a tick can take most of a second
CONNECT_S = 600.0  # flowsim builds and compiles the lattice before its first heartbeat: a minute or more when loaded


def _traj(scene: str, duration_s: float, seed: int, band_m: float):
    from companion.trajectory import band_above_home, make_trajectory

    lo, hi = band_above_home(scene)
    return make_trajectory("multisine", lo, min(hi, lo + band_m), duration_s, seed=seed)


def _report(f, scene: str, duration_s: float) -> dict:
    import numpy as np

    c = f.columns
    trk = c["tracking"] == 1
    return {"scene": scene, "duration_s": duration_s, "label": f.label, "vehicle_s": f.vehicle_s,
            "wall_s": f.wall_s, "real_time_factor": f.vehicle_s / f.wall_s, "rmse_m": f.metrics["rmse_m"],
            "max_abs_error_m": f.metrics["max_abs_error_m"],
            "residual_true_tracking_mean_N": float(np.nanmean(c["residual_true_N"][trk])),
            "residual_true_tracking_std_N": float(np.nanstd(c["residual_true_N"][trk])),
            "prediction_nrmse": f.metrics.get("prediction_nrmse", float("nan")),
            "refits": [e[1] for e in f.stats.get("refits", ())],
            "dataset": str(f.dataset), "flowsim_log": str(f.flowsim_log)}


def fly(scene: str, duration_s: float, out: Path, seed: int = 1, band_m: float = 1.0) -> dict:
    """One flight without feedforward against the live LBM."""
    from harness.lockstep import fly_lockstep
    from companion.predictors import make_predictor

    f = fly_lockstep(scene, _traj(scene, duration_s, seed, band_m), make_predictor("none"), out_dir=out,
                     label="no-ff", seed=seed, feedforward=False, flowsim_args=LBM_ARGS,
                     timeout_s=3600 + 60 * duration_s, flight_kw={"connect_timeout_s": CONNECT_S})
    return _report(f, scene, duration_s)


def fly_ff(scene: str, duration_s: float, out: Path, seed: int = 1, band_m: float = 1.0) -> dict:
    """The demo against the live LBM: a flight without feedforward, the PRC
    fitted on its data, then the same trajectory with the PRC's feedforward
    and the readout re-fitting in flight."""
    from harness.lockstep import fly_lockstep
    from companion.refit import RefitManager, seed_rows
    from flightcore.dataset import read
    from reservoir.registry import make_predictor

    base = fly(scene, duration_s, out, seed, band_m)
    ds = read(base["dataset"])
    pred = make_predictor("prc")
    pred.fit_dataset(ds, horizon=1)
    mgr = RefitManager(pred, state_dir=out / "state-ff", synchronous=True)  # lockstep: repeatable
    mgr.seed(*seed_rows(pred, ds))
    f = fly_lockstep(scene, _traj(scene, duration_s, seed, band_m), pred, out_dir=out, label="ff", seed=seed,
                     flowsim_args=LBM_ARGS, refit=mgr, timeout_s=3600 + 60 * duration_s,
                     flight_kw={"connect_timeout_s": CONNECT_S})
    r = _report(f, scene, duration_s)
    return {"no_ff": base, "ff": r, "rmse_reduction": 1.0 - r["rmse_m"] / base["rmse_m"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scene", default="ground", help="flowsim scene (default ground)")
    ap.add_argument("--duration", type=float, default=8.0, help="multisine length, vehicle s (default 8)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, default=Path("lbm-flight"), help="datasets and logs (default ./lbm-flight)")
    ap.add_argument("--ff", action="store_true",
                    help="fly twice: without feedforward, then with the PRC fitted on the first flight and refitting "
                         "in flight (doubles the time)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    if not a.duration > 0:
        ap.error("--duration must be > 0")
    n = 2 if a.ff else 1
    print(f"flying {n} x {a.duration:g} s in the {a.scene} scene against the live LBM (minutes; "
          f"progress in {a.out}/flowsim-*.stderr)", file=sys.stderr)
    r = (fly_ff if a.ff else fly)(a.scene, a.duration, a.out, a.seed)
    if a.json:
        print(json.dumps(r))
        return 0
    for part in ((r["no_ff"], r["ff"]) if a.ff else (r,)):
        print(f"--- {part['label']}")
        for k, v in part.items():
            print(f"{k:>30}: {v:.4g}" if isinstance(v, float) else f"{k:>30}: {v}")
    if a.ff:
        print(f"altitude RMSE reduced by {r['rmse_reduction'] * 100:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
