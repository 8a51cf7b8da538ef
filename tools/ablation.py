#!/usr/bin/env python
"""The learning-in-flight ablation: held-out closed-loop flights, one table.

    python tools/ablation.py [--cells SCENE:TRAJ,...] [--quick] [--json] [--out DIR]

For each scene a training flight (the random trajectory, seed 100 + the
scene's index in ``SCENE_ORDER``, no feedforward) identifies the motors' lag
and trains the predictors. Then, for each cell (scene and test trajectory:
the multisine, its phases drawn from the test seed, or the random
trajectory of seed 50 + the test seed; neither is the training flight's
trajectory nor its unsteady flow) and test seed, the test trajectory is
flown without feedforward and with each of:

- ``prc frozen``: the readout fitted on the training flight, never refitted;
- ``prc refit``: refitted every 10 s in flight, its weights moved on every
  tick in between by the per-tick tracker (the offset tracker off);
- ``prc offset``: the frozen readout plus the offset tracker;
- ``prc both``: refit, per-tick tracker and offset tracker (the companion's default);
- ``mlp``, ``tcn``: the paper's baselines (200 epochs), one flight per
  training seed; ``ground-effect``: Sanchez-Cuevas' model, nothing to fit;
- ``oracle``: flowsim's true residual of the tick just flown, fed forward
  (evaluation only: no vehicle has it). Not a bound on what a predictor can
  do (the feedforward acts one tick later, through the motors' lag, so a
  predictor of the next ticks can beat it), but what knowing the residual
  exactly, now, is worth through this feedforward path;
- ``no residual``: the test flight without feedforward in a flowsim that
  applies no residual at all (``--residual none``), the same trajectory,
  sensor noise and seed (the airframe's drag stays: 0.01 N rms on these
  flights): the residual cancelled exactly at every instant, which no
  feedforward through the motors can do. What is left is the vehicle's
  own tracking error (the motors' lag on the trajectory's acceleration,
  the estimator's noise). A reference, not a bound: a readout learnt on
  the measured residual also learns what the autopilot's thrust model
  leaves out, and can cancel part of that error too (the per-tick
  tracker's flights do, in three of the four cells).

Every flight's record is appended to ``DIR/ablation.jsonl`` as it lands (a
rerun skips what is there: an interrupted run goes on where it stopped;
runs of other cells into other directories can be joined into one file and
tabled with ``--table-only``), and the table (median and range over test
seeds, and training seeds, of the altitude RMSE reduction and of the
one-step prediction NRMSE against flowsim's true residual) is written to
``DIR/ablation.md`` and printed; ``--json`` prints it as one object
instead. ``--quick`` is a smoke run (confined:multisine, one seed, 12 s
flights, 3 epochs).
"""
from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from harness.demo import fly_once, scene_band, training_flight
from companion.predictors import make_predictor
from reservoir.registry import make_predictor as make_learner
from companion.refit import OFFSET_TAU_S, seed_rows
from reservoir import PRCPredictor

PRC_VARIANTS = {  # label: (refit in flight, offset tracker)
    "prc frozen": (False, False),
    "prc refit": (True, False),
    "prc offset": (False, True),
    "prc both": (True, True),
}
BASELINES = ("mlp", "tcn", "ground-effect")
ORACLE = "oracle"
NO_RESIDUAL = "no residual"
ALL_VARIANTS = list(PRC_VARIANTS) + list(BASELINES) + [ORACLE, NO_RESIDUAL]
SCENE_ORDER = ("ground", "confined", "duct", "ceiling", "open", "low-culvert")
TRAIN_SEED_BASE, RANDOM_TEST_SEED_BASE = 100, 50
DEFAULT_CELLS = ["ground:multisine", "confined:multisine", "confined:random", "duct:multisine"]


def _commit() -> str:
    """The checkout's commit, ``+dirty`` when the tracked files differ from it."""
    here = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=here, timeout=10).stdout.strip() or "unknown"
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=here, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _load_done(path: Path) -> dict:
    done = {}
    if path.exists():
        for line in path.read_text().splitlines():
            try:
                r = json.loads(line)
            except json.JSONDecodeError:
                continue  # a line cut by a crash: flown again
            done[r["key"]] = r
    return done


def _append(path: Path, rec: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(rec, default=float) + "\n")
        f.flush()


def _train(scene: str, index: int, duration_s: float, out: Path, band, log) -> tuple:
    """The scene's training flight: its dataset retargeted with the lag it identified."""
    seed = TRAIN_SEED_BASE + index
    log(f"[{scene}] training flight: random trajectory, seed {seed}")
    _, ds, lag = training_flight(scene, duration_s, out, f"{scene}-train", seed, band=band)
    return ds, lag, seed


def run(args, log) -> dict:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jsonl = out / "ablation.jsonl"
    done = _load_done(jsonl)
    records = list(done.values())
    commit = _commit()  # the code that flies, taken now: the tree may change while it runs

    def flight(key, info, **kw):
        if key in done:
            return done[key]
        t0 = time.monotonic()
        r = fly_once(**kw)
        rec = {"key": key, "commit": commit, **info, **{k: v for k, v in r.items() if k not in ("columns", "refit_events", "link")},
               "refits_accepted": sum(e["outcome"] == "ACCEPTED" for e in r["refit_events"]),
               "ff_gate_closed_ticks": r["link"].get("ff_gate_closed_ticks", 0), "wall_s": time.monotonic() - t0}
        _append(jsonl, rec)
        records.append(rec)
        done[key] = rec
        return rec

    for scene in args.scenes:
        trajectories = [t for sc, t in args.cells if sc == scene]
        if not trajectories:
            continue
        i = SCENE_ORDER.index(scene)  # the training seed follows the scene, whatever else runs
        band = scene_band(scene)
        ds, lag, train_seed = _train(scene, i, args.duration, out / "flights", band, log)
        fkw = {"motor_tau_s": lag.tau_s}
        log(f"[{scene}] motor lag identified: {lag.tau_s * 1e3:.1f} ms (identified: {lag.identified})")
        prc = PRCPredictor()
        prc.fit_dataset(ds, horizon=1)
        prc_file = out / "flights" / f"{scene}-prc.npz"
        prc.save(prc_file)
        seed_data = seed_rows(prc, ds)
        baselines = {}
        for name in (b for b in BASELINES if b in args.variants):
            for ts in (args.train_seeds if name in ("mlp", "tcn") else [None]):
                kw = {"seed": ts, "epochs": args.epochs} if ts is not None else {}
                label = name if ts is None else f"{name} s{ts}"
                if all(f"{scene}|{traj}|{s}|{label}" in done for traj in trajectories for s in args.seeds):
                    continue
                log(f"[{scene}] fitting {label}")
                p = make_learner(name, **kw)
                p.fit_dataset(ds, horizon=1)
                baselines[label] = p
        for traj in trajectories:
            for s in args.seeds:
                seed = s if traj == "multisine" else RANDOM_TEST_SEED_BASE + s
                common = dict(scene=scene, duration_s=args.duration, out_dir=out / "flights", seed=seed,
                              trajectory=traj, flight_kw=fkw, band=band)
                tag = f"{scene}|{traj}|{s}"
                info = {"scene": scene, "trajectory": traj, "test_seed": seed, "train_seed": train_seed,
                        "motor_tau_s": lag.tau_s}
                log(f"[{scene}] {traj} seed {seed}: no feedforward")
                base = flight(f"{tag}|none", {**info, "variant": "none"}, predictor=make_predictor("none"),
                              ff=False, label=f"{scene}-{traj}-{seed}-none", **common)
                for label, (refit, offset) in ((k, v) for k, v in PRC_VARIANTS.items() if k in args.variants):
                    log(f"[{scene}] {traj} seed {seed}: {label}")
                    flight(f"{tag}|{label}", {**info, "variant": label, "rmse_no_ff_m": base["rmse_m"]},
                           predictor=PRCPredictor.load(prc_file), ff=True,
                           label=f"{scene}-{traj}-{seed}-{label.replace(' ', '-')}", predictor_name="prc",
                           refit=refit or offset, seed_data=seed_data if refit else None,
                           refit_kw={"offset_tau_s": OFFSET_TAU_S if offset else 0.0, "solve": refit}, **common)
                for label, p in baselines.items():
                    log(f"[{scene}] {traj} seed {seed}: {label}")
                    flight(f"{tag}|{label}", {**info, "variant": label.split()[0], "rmse_no_ff_m": base["rmse_m"]},
                           predictor=p, ff=True, predictor_name=label.split()[0],
                           label=f"{scene}-{traj}-{seed}-{label.replace(' ', '-')}", **common)
                if ORACLE in args.variants:
                    log(f"[{scene}] {traj} seed {seed}: {ORACLE} (evaluation only)")
                    flight(f"{tag}|{ORACLE}", {**info, "variant": ORACLE, "rmse_no_ff_m": base["rmse_m"]},
                           predictor=None, ff=True, predictor_name=ORACLE,
                           label=f"{scene}-{traj}-{seed}-{ORACLE}", **common)
                if NO_RESIDUAL in args.variants:
                    log(f"[{scene}] {traj} seed {seed}: {NO_RESIDUAL} in flowsim (the reference)")
                    flight(f"{tag}|{NO_RESIDUAL}", {**info, "variant": NO_RESIDUAL, "rmse_no_ff_m": base["rmse_m"]},
                           predictor=make_predictor("none"), ff=False, flowsim_args=["--residual", "none"],
                           label=f"{scene}-{traj}-{seed}-no-residual", **common)
    return summarise(records, args)


def _stat(values) -> dict:
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return {"median": None, "min": None, "max": None, "n": 0}
    return {"median": float(np.median(v)), "min": float(v.min()), "max": float(v.max()), "n": int(len(v))}


def summarise(records: list[dict], args) -> dict:
    by = {}
    base = {}
    for r in records:
        cell = (r["scene"], r["trajectory"])
        if r["variant"] == "none":
            base.setdefault(cell, []).append(r["rmse_m"])
            continue
        by.setdefault(cell, {}).setdefault(r["variant"], []).append(r)
    rows = []
    for (scene, traj), variants in sorted(by.items()):
        for variant, rs in variants.items():
            red = [1.0 - r["rmse_m"] / r["rmse_no_ff_m"] for r in rs]
            rows.append({"scene": scene, "trajectory": traj, "variant": variant,
                         "rmse_no_ff_cm": _stat([100 * x for x in base.get((scene, traj), [])]),
                         "rmse_ff_cm": _stat([100 * r["rmse_m"] for r in rs]),
                         "rmse_reduction": _stat(red),
                         "worse_than_no_ff": int(sum(x < 0 for x in red)),
                         "prediction_nrmse_true": _stat([r.get("prediction_nrmse_true") for r in rs])})
    commits = sorted({r.get("commit", "unknown") for r in records})
    return {"commit": ", ".join(commits), "date": time.strftime("%Y-%m-%d"), "duration_s": args.duration,
            "cells": [f"{sc}:{t}" for sc, t in sorted({(r["scene"], r["trajectory"]) for r in records})],
            "test_seeds": args.seeds,
            "train_seeds": args.train_seeds, "epochs": args.epochs, "rows": rows}


def to_markdown(s: dict) -> str:
    def f(st, fmt="{:.1f}", scale=1.0):
        if st["median"] is None:
            return "-"
        return f"{fmt.format(st['median'] * scale)} [{fmt.format(st['min'] * scale)}, {fmt.format(st['max'] * scale)}]"

    lines = [f"Held-out closed-loop flights, {s['duration_s']:g} s each, commit {s['commit']}, {s['date']} "
             f"(`python tools/ablation.py`): median [min, max] over test seeds {s['test_seeds']}"
             f" (and training seeds {s['train_seeds']} for mlp/tcn, {s['epochs']} epochs). Altitude RMSE reduction "
             "by the feedforward (negative: worse than none) and the one-step prediction NRMSE against flowsim's "
             "true residual.", "",
             "| scene | test trajectory | predictor | RMSE no ff (cm) | RMSE with ff (cm) | RMSE reduction (%) "
             "| flights worse than no ff | prediction NRMSE (true) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in s["rows"]:
        lines.append(f"| {r['scene']} | {r['trajectory']} | {r['variant']} | {f(r['rmse_no_ff_cm'], '{:.2f}')} "
                     f"| {f(r['rmse_ff_cm'], '{:.2f}')} | {f(r['rmse_reduction'], '{:.1f}', 100)} "
                     f"| {r['worse_than_no_ff']} of {r['rmse_reduction']['n']} | {f(r['prediction_nrmse_true'], '{:.3f}')} |")
    return "\n".join(lines) + "\n"


def _csv(kind):
    def parse(text):
        items = [x.strip() for x in text.split(",") if x.strip()]
        try:
            return [kind(x) for x in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a comma-separated list, got {text!r}") from None
    return parse


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--out", type=Path, default=Path("runs/ablation"), help="where flights and records go")
    ap.add_argument("--cells", type=_csv(str), default=DEFAULT_CELLS,
                    help=f"SCENE:TRAJECTORY pairs to fly (default {','.join(DEFAULT_CELLS)})")
    ap.add_argument("--variants", type=_csv(str), default=ALL_VARIANTS,
                    help="which feedforwards to fly (default all: " + ", ".join(ALL_VARIANTS) + ")")
    ap.add_argument("--table-only", action="store_true",
                    help="fly nothing: write the table from the records in --out (several runs' "
                         "ablation.jsonl may be joined there)")
    ap.add_argument("--seeds", type=_csv(int), default=[0, 1, 2], help="test seeds (default 0,1,2)")
    ap.add_argument("--train-seeds", type=_csv(int), default=[0, 1, 2], help="mlp/tcn training seeds")
    ap.add_argument("--epochs", type=int, default=200, help="mlp/tcn epochs (default 200, the paper's)")
    ap.add_argument("--duration", type=float, default=60.0, help="trajectory length per flight, s (default 60)")
    ap.add_argument("--quick", action="store_true", help="smoke run: confined:multisine, one seed, 12 s, 3 epochs")
    ap.add_argument("--json", action="store_true", help="print the table as one JSON object")
    args = ap.parse_args(argv)
    if args.quick:
        args.cells, args.seeds, args.train_seeds = ["confined:multisine"], [0], [0]
        args.duration, args.epochs = 12.0, 3
    cells = []
    for c in args.cells:
        sc, _, traj = c.partition(":")
        if sc not in SCENE_ORDER or traj not in ("multisine", "random"):
            ap.error(f"--cells: {c!r} is not SCENE:TRAJECTORY with SCENE one of {', '.join(SCENE_ORDER)} "
                     "and TRAJECTORY multisine or random")
        cells.append((sc, traj))
    args.cells = cells
    args.scenes = list(dict.fromkeys(sc for sc, _ in cells))
    unknown = set(args.variants) - set(ALL_VARIANTS)
    if unknown:
        ap.error(f"--variants: unknown {sorted(unknown)}")
    if not args.duration > 0 or args.epochs < 1:
        ap.error("--duration must be > 0 and --epochs >= 1")

    def log(msg):
        if not args.json:
            print(msg, file=sys.stderr, flush=True)

    try:
        if args.table_only:
            records = list(_load_done(args.out / "ablation.jsonl").values())
            if not records:
                print(f"ablation: no records in {args.out / 'ablation.jsonl'}", file=sys.stderr)
                return 1
            summary = summarise(records, args)
        else:
            summary = run(args, log)
    except (RuntimeError, ValueError, OSError) as exc:
        print(f"ablation: {exc}", file=sys.stderr)
        return 1
    md = to_markdown(summary)
    (args.out / "ablation.md").write_text(md)
    (args.out / "ablation.json").write_text(json.dumps(summary, indent=2))
    print(json.dumps(summary, indent=2) if args.json else md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
