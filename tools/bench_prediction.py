#!/usr/bin/env python
"""Residual-prediction benchmark of every predictor on recorded datasets.

Reads datasets in the :mod:`flightcore.dataset` CSV format (flowsim and the
companion write them), concatenates them in the order given, splits in time
order (first two thirds train, last third validates; no shuffling), trains
each predictor on ``(inputs[k], residual_N[k + 1])`` and runs it online over
the validation third (driven from the start of the file so that stateful
models enter validation warmed up). Reports per predictor: NRMSE and RMSE of
the residual (N), error percentiles, training time, per-step inference
median and p99 (µs, Python loop), MACs per step and history length.
``--json`` prints one JSON object; ``--figures DIR`` writes PNGs like the
paper's Figs 3 and 5 when matplotlib is installed.

    python -m tools.bench_prediction flight1.csv [flight2.csv ...]
        [--predictors prc,esn,mlp,tcn,ground-effect] [--epochs 200] [--json]

With ``--target residual_true_N`` the errors are measured against the
simulator's true residual (training still uses ``residual_N``). ``--train-on
residual_true_N`` trains on the truth itself; ``--train-seeds 0,1,2``
trains the MLP and TCN once per seed. ``--axis
y`` (or x) does the same across the flow, beyond the paper: inputs that
axis's velocity, commanded thrust and position, target ``residual_y_N``,
truth ``residual_true_y_N``.
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import sys
import time
from pathlib import Path


import numpy as np

from flightcore import dataset as dsmod
from reservoir.registry import available_predictors, make_predictor

DEFAULT = ("prc", "prc-laser", "esn", "reservoirpy-esn", "mlp", "tcn", "ground-effect")


def load(paths) -> dsmod.Dataset:
    parts = [dsmod.read(p) for p in paths]
    return dsmod.Dataset.concat(parts) if len(parts) > 1 else parts[0]


def evaluate(name: str, ds: dsmod.Dataset, kw: dict, target: str | None = None, max_timed: int = 2000,
             axis: str = "z", train_on: str | None = None) -> dict:
    """Train on ``train_on`` (default the axis's telemetry residual); score
    against ``target`` (default the training column)."""
    U, y, valid = dsmod.axis_pairs(ds, axis, horizon=1)
    trained_on = dsmod.AXIS_COLUMNS[axis][1] if axis in dsmod.AXIS_COLUMNS else dsmod.TARGET_COLUMN
    if train_on and train_on != trained_on:
        ds.require([train_on])
        y = dsmod.ahead(ds[train_on])
        valid = np.isfinite(y) & np.all(np.isfinite(U), axis=1)
        trained_on = train_on
    target = target or trained_on
    keep = np.all(np.isfinite(U), axis=1)
    U, y, valid = U[keep], y[keep], valid[keep]
    if target != trained_on:
        ds.require([target])
        y_eval = dsmod.ahead(ds[target])[keep]
    else:
        y_eval = y
    T = len(U)
    n_tr = (2 * T) // 3
    p = make_predictor(name, **kw)
    t0 = time.perf_counter()
    p.fit(U[:n_tr], np.where(valid[:n_tr], y[:n_tr], np.nan))
    train_s = time.perf_counter() - t0
    # online over the whole series (train part warms the state), timed per step
    p.reset()
    pred = np.empty(T)
    ts = []
    pc = time.perf_counter
    for k in range(T):
        t1 = pc()
        pred[k] = p.predict_one(U[k])
        if k >= n_tr and len(ts) < max_timed:
            ts.append(pc() - t1)
    ok = np.isfinite(y_eval[n_tr:])
    e = (y_eval[n_tr:] - pred[n_tr:])[ok]
    yv = y_eval[n_tr:][ok]
    rmse = float(np.sqrt(np.mean(e**2))) if len(e) else float("nan")
    c = p.cost()
    tsu = np.asarray(ts) * 1e6
    return {
        "name": name + (f"[seed={kw['seed']}]" if "seed" in kw else ""),
        "trained_on": trained_on,
        "n_train": int(n_tr),
        "n_validate": int(ok.sum()),
        "rmse_N": rmse,
        "nrmse": rmse / float(np.std(yv)) if len(yv) and np.std(yv) > 0 else float("nan"),
        "error_percentiles_N": {str(q): float(np.percentile(e, q)) for q in (1, 5, 25, 50, 75, 95, 99)},
        "train_time_s": train_s,
        "step_median_us": float(np.median(tsu)),
        "step_p99_us": float(np.percentile(tsu, 99)),
        "macs_per_step": int(c.macs_per_step),
        "n_trainable": int(c.n_trainable),
        "history_len": int(c.history_len),
        "_pred": pred[n_tr:],
        "_true": y_eval[n_tr:],
        "_t": ds["t_s"][keep][n_tr:] if "t_s" in ds.columns else np.arange(T - n_tr) * 0.01,
    }


def figures(results, outdir: Path) -> list[str]:
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib not installed: no figures (pip install 'prc-companion[plots]')", file=sys.stderr)
        return []
    outdir.mkdir(parents=True, exist_ok=True)
    written = []
    # Fig. 3-like: truth vs predictions, errors, error distributions
    fig, ax = plt.subplots(3, 1, figsize=(9, 9))
    t = results[0]["_t"]
    ax[0].plot(t, results[0]["_true"], "k", lw=1.2, label="residual (target)")
    for r in results:
        ax[0].plot(t, r["_pred"], lw=0.8, label=r["name"])
        ax[1].plot(t, r["_true"] - r["_pred"], lw=0.6, label=r["name"])
        e = (r["_true"] - r["_pred"])[np.isfinite(r["_true"])]
        ax[2].hist(e, bins=80, histtype="step", density=True, label=r["name"])
    ax[0].set_ylabel("ΔF_z (N)")
    ax[1].set_ylabel("error (N)")
    ax[1].set_xlabel("t (s)")
    ax[2].set_xlabel("Δf_true − Δf_pred (N)")
    ax[0].legend(fontsize=7, ncol=4)
    fig.tight_layout()
    f = outdir / "prediction_fig3.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    written.append(str(f))
    # Fig. 5-like: radar of training time, inference time, MACs, history, accuracy
    keys = [("train_time_s", "training time"), ("step_median_us", "inference time"),
            ("macs_per_step", "MACs"), ("history_len", "history length"), ("nrmse", "NRMSE")]
    vals = np.array([[max(float(r[k]), 1e-12) for k, _ in keys] for r in results])
    logv = np.log10(vals)
    lo, hi = logv.min(axis=0), logv.max(axis=0)
    norm = (logv - lo) / np.where(hi > lo, hi - lo, 1.0) * 0.8 + 0.2  # larger = costlier/worse
    ang = np.linspace(0, 2 * np.pi, len(keys), endpoint=False)
    fig = plt.figure(figsize=(6, 6))
    axr = fig.add_subplot(111, polar=True)
    for r, v in zip(results, norm):
        axr.plot(np.r_[ang, ang[0]], np.r_[v, v[0]], label=r["name"])
    axr.set_xticks(ang)
    axr.set_xticklabels([lab for _, lab in keys])
    axr.set_yticklabels([])
    axr.set_title("cost and error (log scale, outward = larger)")
    axr.legend(fontsize=7, loc="lower right")
    f = outdir / "prediction_fig5_radar.png"
    fig.savefig(f, dpi=120)
    plt.close(fig)
    written.append(str(f))
    return written


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("datasets", nargs="+", help="dataset CSV files (flightcore.dataset format)")
    ap.add_argument("--predictors", default=",".join(DEFAULT),
                    help="comma-separated names (default: all installed of %(default)s)")
    ap.add_argument("--epochs", type=int, default=200, help="MLP/TCN epochs (paper: 200)")
    ap.add_argument("--axis", default="z", choices=("x", "y", "z"),
                    help="world ENU axis: z is the paper's; x, y use that axis's velocity, thrust and position "
                         "and residual_x_N / residual_y_N (default z)")
    ap.add_argument("--target", default=None,
                    help="column to score against (default: the training column; residual_true_N, "
                         "residual_true_x_N, residual_true_y_N: flowsim's truth)")
    ap.add_argument("--train-on", default=None, metavar="COLUMN",
                    help="column to train on (default: the axis's telemetry residual; residual_true_N: the truth)")
    ap.add_argument("--train-seeds", default=None, metavar="S,S,...",
                    help="train the MLP and TCN once per seed (torch seed and shuffling), one row each "
                         "(default: one run, seed 0); their spread is what a single run's figure is worth")
    ap.add_argument("--figures", metavar="DIR", help="write PNG figures there (needs matplotlib)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(limits=1)
    except ImportError:
        pass
    if a.target is None:  # score against what is trained on
        a.target = a.train_on or (dsmod.AXIS_COLUMNS[a.axis][1] if a.axis in dsmod.AXIS_COLUMNS
                                  else dsmod.TARGET_COLUMN)
    try:
        seeds = [int(v) for v in a.train_seeds.split(",")] if a.train_seeds else []
    except ValueError:
        ap.error(f"--train-seeds takes comma-separated integers, got {a.train_seeds!r}")
    ds = load(a.datasets)
    names = [n.strip() for n in a.predictors.split(",") if n.strip()]
    avail = set(available_predictors())
    results, skipped = [], {}
    for n in names:
        if n not in avail:
            skipped[n] = "dependency not installed"
            continue
        if n == "ground-effect" and a.axis != "z":
            skipped[n] = "models the vertical force only"
            continue
        if n in ("mlp", "tcn"):
            kws = [{"epochs": a.epochs, "seed": sd} for sd in seeds] if seeds else [{"epochs": a.epochs}]
        else:
            kws = [{}]
        for kw in kws:
            results.append(evaluate(n, ds, kw, target=a.target, axis=a.axis, train_on=a.train_on))
    figs = figures(results, Path(a.figures)) if a.figures and results else []
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in results]
    out = {"datasets": [str(p) for p in a.datasets], "rows": len(ds), "split": "first 2/3 train, last 1/3 validate",
           "axis": a.axis, "target": a.target, "train_on": a.train_on, "train_seeds": seeds, "epochs": a.epochs, "results": public, "skipped": skipped, "figures": figs}
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"# {len(ds)} rows from {len(a.datasets)} file(s); {out['split']}; trained on "
          f"{public[0]['trained_on'] if public else '-'}; scored against {a.target}")
    hdr = f"{'predictor':16s} {'NRMSE':>7s} {'RMSE N':>8s} {'p5 N':>8s} {'p95 N':>8s} {'train s':>9s} " \
          f"{'step us':>8s} {'p99 us':>8s} {'MACs':>7s} {'hist':>4s}"
    print(hdr)
    for r in public:
        pc = r["error_percentiles_N"]
        print(f"{r['name']:16.16s} {r['nrmse']:7.3f} {r['rmse_N']:8.3f} {pc['5']:8.3f} {pc['95']:8.3f} "
              f"{r['train_time_s']:9.3f} {r['step_median_us']:8.1f} {r['step_p99_us']:8.1f} "
              f"{r['macs_per_step']:7d} {r['history_len']:4d}")
    for n, why in skipped.items():
        print(f"{n:16s} skipped: {why}")
    for f in figs:
        print("figure:", f)
    return 0


if __name__ == "__main__":
    sys.exit(main())
