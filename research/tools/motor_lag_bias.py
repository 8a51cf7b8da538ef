#!/usr/bin/env python
"""Why the identified motor lag is short of flowsim's motors (research/evidence/motor-lag-target.md).

Two parts:

    python -m research.tools.motor_lag_bias criteria FLIGHT.csv [FLIGHTOWSIM_DIR ...]
    python -m research.tools.motor_lag_bias fly [--taus 0.0225,0.03,0.035] [--seeds 0,1,2] [--out DIR]

``criteria``: for each companion dataset (a flight without feedforward),
the lag :func:`companion.identify.identify_motor_tau` finds (the
accelerometer's criterion) and the lag whose velocity-difference target
(:func:`companion.identify.residual_with_lag`, what the refit learns) has
the least variance over the trajectory rows. ``--truth FLOWSIM_CSV`` adds
the variance of that target against flowsim's true residual at each lag.

``fly``: the ablation's confined training flight (random trajectory, seed
101), its target made again at each lag, the PRC fitted to it, then the
confined multisine test flights (the seeds given) without feedforward, with
the default refit and offset tracker, and with the readout frozen;
altitude RMSE reduction and prediction NRMSE against the true residual per
flight.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from companion.identify import identify_from_dataset, residual_with_lag
from flightcore.dataset import read as read_dataset
from flightcore.vehicle import P600_MASS_KG
from harness.metrics import merge_truth_columns

TAU_GRID_S = np.round(np.arange(0.0, 0.0501, 0.0025), 4)


def _mass_kg(ds) -> float:
    return float(ds.meta.get("mass_kg", P600_MASS_KG))


def _target_variance(ds, rows, tau_s: float) -> float:
    y = residual_with_lag(ds.columns, tau_s, _mass_kg(ds), "velocity")[rows]
    return float(np.var(y[np.isfinite(y)]))


def criteria(paths: list[Path], truth: Path | None) -> None:
    for p in paths:
        ds = read_dataset(p)
        rows = np.asarray(ds["tracking"]) == 1
        acc = identify_from_dataset(ds)
        var = [_target_variance(ds, rows, t) for t in TAU_GRID_S]
        line = (f"{p.name}: accelerometer criterion {1e3 * acc.tau_s:.1f} ms, "
                f"velocity-difference target's least variance {1e3 * TAU_GRID_S[int(np.argmin(var))]:.1f} ms")
        if truth is not None:
            cols = {"t_s": np.asarray(ds["t_s"], dtype=float)}
            merge_truth_columns(cols, read_dataset(truth).columns, ("residual_true_N",))  # as a flight merges it
            parts = []
            for tau in (0.015, 0.0225, 0.03):
                y = residual_with_lag(ds.columns, tau, _mass_kg(ds), "velocity")
                d = (y - cols["residual_true_N"])[rows]
                parts.append(f"{1e3 * tau:.1f} ms {np.var(d[np.isfinite(d)]):.3f}")
            line += "; variance of target - true residual (N^2): " + ", ".join(parts)
        print(line)


def fly(taus: list[float], seeds: list[int], out: Path) -> None:
    from companion.predictors import make_predictor
    from companion.refit import OFFSET_TAU_S, seed_rows
    from harness.demo import fly_once, scene_band, training_flight
    from reservoir import PRCPredictor

    out.mkdir(parents=True, exist_ok=True)
    band = scene_band("confined")
    _, ds, lag = training_flight("confined", 60, out, "confined-train", 101, band=band)
    print(f"training flight: identified {1e3 * lag.tau_s:.1f} ms", flush=True)
    base = {s: fly_once(scene="confined", duration_s=60, predictor=make_predictor("none"), ff=False, out_dir=out,
                        label=f"none-{s}", seed=s, trajectory="multisine", band=band)["rmse_m"] for s in seeds}
    for tau in taus:
        ds.columns["residual_N"] = residual_with_lag(ds.columns, tau, _mass_kg(ds), "velocity")
        prc = PRCPredictor()
        prc.fit_dataset(ds, horizon=1)
        model = out / f"prc-{tau}.npz"
        prc.save(model)
        seed_data = seed_rows(prc, ds)
        for s in seeds:
            for variant, refit in (("refit + offset tracker", True), ("frozen", False)):
                r = fly_once(scene="confined", duration_s=60, predictor=PRCPredictor.load(model), ff=True,
                             out_dir=out, label=f"{tau}-{s}-{'both' if refit else 'frozen'}", seed=s,
                             trajectory="multisine", predictor_name="prc", refit=refit,
                             seed_data=seed_data if refit else None,
                             refit_kw={"offset_tau_s": OFFSET_TAU_S, "solve": True} if refit else None,
                             flight_kw={"motor_tau_s": tau}, band=band)
                print(f"lag {1e3 * tau:.1f} ms, seed {s}, {variant}: RMSE {100 * (1 - r['rmse_m'] / base[s]):.1f} % "
                      f"lower, prediction NRMSE (true) {r.get('prediction_nrmse_true', float('nan')):.3f}", flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("criteria", help="the lag each criterion finds on recorded flights")
    c.add_argument("datasets", nargs="+", type=Path)
    c.add_argument("--truth", type=Path, help="flowsim's log of the (one) flight, for the true residual")
    f = sub.add_parser("fly", help="the confined multisine flown with the target at each lag")
    f.add_argument("--taus", default="0.0225,0.03,0.035")
    f.add_argument("--seeds", default="0,1,2")
    f.add_argument("--out", type=Path, default=Path("runs/motor-lag-bias"))
    a = ap.parse_args(argv)
    try:
        if a.cmd == "criteria":
            criteria(a.datasets, a.truth)
        else:
            fly([float(x) for x in a.taus.split(",")], [int(x) for x in a.seeds.split(",")], a.out)
    except (OSError, ValueError, KeyError, RuntimeError) as exc:
        print(f"motor_lag_bias: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
