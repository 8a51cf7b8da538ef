#!/usr/bin/env python
"""Reproduce the paper's experiments end to end over MAVLink; write a report.

    python -m tools.evidence [--quick] [--out DIR] [--trials N] [--duration S]
        [--seeds 1,2,...] [--scheduler ADDRESS|local] [--workers N] [--sweep FILE.md]

Every flight is a real flowsim (lockstep, on its own free loopback ports)
and a real companion speaking MAVLink to it. Stages:

1. data collection (tools/record_flight.py's ``record``): high altitude
   (scene open, high multisine amplitudes; and random), near ground (scene
   ground; multisine and random), confined (multisine); N trials each, one
   seed per trial;
2. prediction (Fig. 3): PRC, MLP, TCN and the ground-effect model per
   regime, tools/bench_prediction.py's ``evaluate`` (first two thirds train,
   last third validates, in time order), scored against flowsim's true
   residual;
3. closed loop (Fig. 4): companion/demo.py's ``run_demo`` with the PRC and
   the in-flight refit, high altitude and confined, N trials;
4. cost (Fig. 5): every installed predictor's training time, inference time,
   MACs, history length and NRMSE (near-ground multisine data), radar plot;
5. online adaptation (Fig. 6): a flight in the ground scene that becomes the
   low culvert (1.3 m roof) mid-trajectory (flowsim ``--scene-change``); the
   PRC flies the feedforward and refits every 10 s (RefitManager); MLP, TCN
   and a frozen copy of the PRC are fitted on a flight in the known scene and
   evaluated offline on the same recorded inputs; errors against the
   telemetry target and against flowsim's true residual.

DIR/report.md holds the tables, the figures (PNG beside it), the commands
and seeds, and a "targets" section. Flights run in parallel: on a local
process pool (``--workers``, default 2) or, with ``--scheduler``, as tasks
on Dask distributed (``local`` starts a LocalCluster; ``tcp://host:8786`` a
real one, whose workers need this project installed and DIR on a shared
filesystem). Dask is the optional extra ``cluster``.

``--quick`` (about 4-5 minutes on 2 cores): 15 s flights, one trial, MLP and
TCN trained for 3 epochs instead of the paper's 200.
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import math
import platform
import shlex
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

import numpy as np

# name, scene, trajectory, amplitudes
REGIMES = [
    ("high-multisine", "open", "multisine", "high"),
    ("high-random", "open", "random", "auto"),
    ("ground-multisine", "ground", "multisine", "ground"),
    ("ground-random", "ground", "random", "auto"),
    ("confined-multisine", "confined", "multisine", "auto"),
]
FIG3_PREDICTORS = ("prc", "mlp", "tcn", "ground-effect")
COST_REGIME = "ground-multisine"
CLOSED_LOOP_SCENES = ("open", "confined")
#: what one run does (--stages): data + prediction + cost, closed loop (with HTE off), adaptation
STAGES = ("prediction", "closed-loop", "adaptation")
HTE_SCENE = "confined"
ADAPT_KNOWN, ADAPT_NEW = "ground", "low-culvert"
RECOVERY_FACTOR = 1.2
ROLL_S = 2.0  # trailing window of the error-over-time curves
RECOVERY_BLOCK_S = 5.0  # "back within 1.2x": the error over this long a block that starts then


def _worker_setup(repo: str) -> None:  # noqa: ARG001 (the repo: kept for the task signature)
    for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(v, "1")
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


# ------------------------------------------------------------------ tasks
# Top-level functions: they run in a worker process (local pool or Dask).

def task_record(repo: str, regime: str, scene: str, trajectory: str, amplitudes: str, duration_s: float,
                seed: int, out: str, motor_tau_s: float = 0.0) -> dict:
    _worker_setup(repo)
    from tools.record_flight import record

    t0 = time.monotonic()
    n = record(scene, trajectory, duration_s, seed, out, amplitudes, True, motor_tau_s=motor_tau_s)
    return {"regime": regime, "scene": scene, "trajectory": trajectory, "amplitudes": amplitudes,
            "duration_s": duration_s, "seed": seed, "file": out, "rows": n, "wall_s": time.monotonic() - t0}


def task_bench(repo: str, regime: str, files: list[str], predictors: list[str], epochs: int, figdir: str,
               costdir: str | None = None) -> dict:
    _worker_setup(repo)
    from tools import bench_prediction as bp
    from reservoir.registry import available_predictors

    ds = bp.load(files)
    avail = set(available_predictors())
    res, skipped = [], {}
    for n in predictors:
        if n not in avail:
            skipped[n] = "dependency not installed"
            continue
        kw = {"epochs": epochs} if n in ("mlp", "tcn") else {}
        res.append(bp.evaluate(n, ds, kw, target="residual_true_N"))
    fig3 = [r for r in res if r["name"] in FIG3_PREDICTORS]
    figs = bp.figures(fig3, Path(figdir)) if fig3 else []
    cost_figs = bp.figures(res, Path(costdir)) if costdir and res else []
    public = [{k: v for k, v in r.items() if not k.startswith("_")} for r in res]
    return {"regime": regime, "files": files, "rows": len(ds), "results": public, "skipped": skipped,
            "figures": [f for f in figs if f.endswith("fig3.png")],
            "cost_figures": [f for f in cost_figs if f.endswith("radar.png")]}


def task_closed_loop(repo: str, scene: str, duration_s: float, seed: int, out_dir: str, hte: int = 1) -> dict:
    """No feedforward, then the PRC's; ``hte=0`` flies both with PX4's hover
    thrust estimator off (MPC_USE_HTE=0)."""
    _worker_setup(repo)
    from harness.demo import run_demo

    r = run_demo(scene=scene, duration_s=duration_s, predictor="prc", seed=seed, out_dir=out_dir,
                 trajectory="multisine", quiet=True, refit=True,
                 flowsim_args=None if hte else ["--param", "MPC_USE_HTE=0"])
    refits = r["ff"].get("refits", [])
    return {"scene": scene, "seed": seed, "duration_s": duration_s, "hte": int(hte),
            "rmse_no_ff_m": r["rmse_no_ff_m"], "rmse_ff_m": r["rmse_ff_m"], "rmse_reduction": r["rmse_reduction"],
            "max_error_no_ff_m": r["max_error_no_ff_m"], "max_error_ff_m": r["max_error_ff_m"],
            "dataset_no_ff": r["no_ff"]["dataset"], "dataset_ff": r["ff"]["dataset"],
            "prediction_nrmse_ff": r["ff"].get("prediction_nrmse", math.nan),
            "refits": refits, "fit_s": r.get("fit_s", math.nan)}


def task_adaptation(repo: str, duration_s: float, pre_s: float, seed: int, epochs: int, out_dir: str,
                    known: str = ADAPT_KNOWN, new: str = ADAPT_NEW, motor_tau_s: float = 0.0) -> dict:
    """Known scene, then the new one mid-trajectory; PRC refits in flight."""
    _worker_setup(repo)
    from harness.lockstep import fly_lockstep
    from companion.refit import RefitManager, seed_rows
    from companion.trajectory import band_above_home, make_trajectory
    from flightcore.dataset import ahead, read, training_pairs
    from reservoir.registry import available_predictors, make_predictor

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    lo_k, hi_k = band_above_home(known)
    lo_n, hi_n = band_above_home(new)
    lo, hi = max(lo_k, lo_n), min(hi_k, hi_n)  # a trajectory valid in both scenes
    traj = make_trajectory("multisine", lo, hi, duration_s, seed=seed)
    # flight A: the known scene only, no feedforward: training data, and the
    # vehicle time at which tracking starts (lockstep: deterministic)
    from companion.predictors import make_predictor as make_slot

    fkw = {"motor_tau_s": motor_tau_s}
    fA = fly_lockstep(known, traj, make_slot("none"), out_dir=out, label="known", seed=seed, feedforward=False,
                      timeout_s=3600, flight_kw=fkw)
    dsA_path = fA.dataset
    colsA = fA.columns
    trk = np.flatnonzero(colsA["tracking"] == 1)
    t_track0_A = float(colsA["t_s"][trk[0]] - colsA["t_traj_s"][trk[0]])
    dsA = read(dsA_path)
    mA = dsA["tracking"] == 1
    i0, i1 = int(np.flatnonzero(mA)[0]), int(np.flatnonzero(mA)[-1]) + 1
    dsA_t = dsA.slice(i0, i1)
    U, y, valid = training_pairs(dsA_t, 1)
    ok = np.all(np.isfinite(U), axis=1) & valid
    fitted = {}
    fit_s = {}
    for name in ("prc", "mlp", "tcn"):
        if name not in available_predictors():
            continue
        p = make_predictor(name, **({"epochs": epochs} if name in ("mlp", "tcn") else {}))
        t0 = time.perf_counter()
        p.fit(U[ok], y[ok])
        fit_s[name] = time.perf_counter() - t0
        fitted[name] = p
    # flight B: same trajectory, feedforward from a PRC fitted on A, refit on,
    # the scene switches pre_s into the trajectory (vehicle time since start)
    t_change = round(t_track0_A + pre_s, 2)
    prc_fly = make_predictor("prc")
    prc_fly.fit(U[ok], y[ok])
    mgr = RefitManager(prc_fly, state_dir=out / "state-adapt", synchronous=True)  # lockstep: repeatable
    mgr.seed(*seed_rows(prc_fly, dsA_t))  # as the demo and the daemon seed theirs
    extra = ["--scene-change", f"{t_change:g}:{new}"]
    fB = fly_lockstep(known, traj, prc_fly, out_dir=out, label="adapt", seed=seed, flowsim_args=extra,
                      refit=mgr, timeout_s=3600, flight_kw=fkw)
    dsB_path, argsB = fB.dataset, fB.flowsim_args
    dsB = read(dsB_path)
    mB = dsB["tracking"] == 1
    j0, j1 = int(np.flatnonzero(mB)[0]), int(np.flatnonzero(mB)[-1]) + 1
    dsB_t = dsB.slice(j0, j1)
    UB, yB, validB = training_pairs(dsB_t, 1)
    tB = dsB_t["t_s"]
    t_track0_B = float(tB[0] - dsB_t["t_traj_s"][0])
    preds = {"prc (refit in flight)": dsB_t["prediction_N"]}
    for name, p in fitted.items():
        p.reset()
        pr = np.full(len(UB), np.nan)
        for k in range(len(UB)):
            if np.all(np.isfinite(UB[k])):
                pr[k] = p.predict_one(UB[k])
        preds[name + " (frozen)"] = pr
    yB = np.where(validB, yB, np.nan)
    # flowsim's true residual at k+1: the telemetry target carries ~0.5 N of
    # per-tick noise, which hides a change of the flow smaller than that
    # (lockstep merges it into the flight's columns, row for row with the dataset file)
    true_col = np.asarray(fB.columns.get("residual_true_N", []), dtype=float)
    y_trueB = ahead(true_col[j0:j1], 1) if len(true_col) == len(dsB) else np.full(len(yB), np.nan)
    # the flying PRC's prediction carries the offset tracker; the frozen ones
    # again with the same tracker, offline, to tell its part from the refit's
    from companion.refit import OFFSET_TAU_S, track_offset

    for name in [n for n in preds if n.endswith("(frozen)")]:
        preds[name + " + offset"] = track_offset(preds[name], yB, OFFSET_TAU_S)
    # the new flow's floor: what a readout of this reservoir, fitted on the
    # new scene's own rows (in sample, after a 5 s transient), achieves there
    from companion.refit import REFIT_ALPHA
    from reservoir.ridge import Ridge

    okB = np.all(np.isfinite(UB), axis=1) & np.isfinite(yB)
    probe = make_predictor("prc")
    probe.fit(U[ok], y[ok])  # the flying reservoir and input scaling
    probe.reset()
    FB = probe.collect_features(UB[okB])
    post = (tB[okB] - t_change) >= 5.0
    floor = floor_true = math.nan
    if post.sum() > 2 * FB.shape[1]:
        rf = Ridge(REFIT_ALPHA).fit(FB[post], yB[okB][post])
        p_floor = rf.predict(FB[post]).reshape(-1)
        floor = float(np.sqrt(np.mean((p_floor - yB[okB][post]) ** 2)))
        e_true = p_floor - y_trueB[okB][post]
        if np.isfinite(e_true).any():
            floor_true = float(np.sqrt(np.nanmean(e_true ** 2)))
    return {
        "known_scene": known, "new_scene": new, "duration_s": duration_s, "seed": seed,
        "band_m": [lo, hi], "t_change_s": t_change, "t_track0_known_s": t_track0_A,
        "t_track0_adapt_s": t_track0_B, "t_traj_at_change_s": t_change - t_track0_B, "pre_s": pre_s,
        "flowsim_args": argsB, "fit_s": fit_s, "epochs": epochs, "offset_tau_s": OFFSET_TAU_S,
        "refits": fB.stats["refits"], "t_s": tB, "y": yB, "y_true": y_trueB, "preds": preds,
        "floor_N": floor, "floor_true_N": floor_true,
        "changes_detected": list(mgr.changes),
        "datasets": [str(dsA_path), str(dsB_path)],
    }


# ------------------------------------------------------------------ pool

class Pool:
    """A local process pool, or a Dask client: submit() and as_completed()."""

    def __init__(self, scheduler: str | None, workers: int):
        self.kind = "process-pool"
        self.dask = None
        if scheduler:
            try:
                from dask.distributed import Client, LocalCluster
            except ImportError as exc:
                raise SystemExit("--scheduler needs Dask: pip install 'prc-companion[cluster]' "
                                 f"(dask[distributed], tqdm): {exc}")
            if scheduler == "local":
                self.cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                            dashboard_address=None)
                self.dask = Client(self.cluster)
                self.kind = f"dask LocalCluster ({workers} workers x 1 thread)"
            else:
                self.cluster = None
                self.dask = Client(scheduler)
                self.kind = f"dask scheduler {scheduler}"
        else:
            import concurrent.futures as cf
            import multiprocessing as mp

            self.ex = cf.ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("fork"))
            self.kind = f"local process pool ({workers} worker{'' if workers == 1 else 's'})"

    def submit(self, fn, *a, **kw):
        if self.dask is not None:
            return self.dask.submit(fn, *a, pure=False, **kw)
        return self.ex.submit(fn, *a, **kw)

    def as_completed(self, futs):
        if self.dask is not None:
            from dask.distributed import as_completed

            return as_completed(futs)
        import concurrent.futures as cf

        return cf.as_completed(futs)

    def close(self):
        if self.dask is not None:
            self.dask.close()
            if self.cluster is not None:
                self.cluster.close()
        else:
            self.ex.shutdown()


def _bar(total: int, desc: str):
    try:
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, file=sys.stderr, dynamic_ncols=True)
    except ImportError:
        class _B:
            n = 0

            def update(self, k=1):
                self.n += k
                print(f"{desc}: {self.n}/{total}", file=sys.stderr, flush=True)

            def set_postfix_str(self, s):
                pass

            def close(self):
                pass
        return _B()


# ------------------------------------------------------------------ analysis

def rolling_rmse(t: np.ndarray, e: np.ndarray, t_grid: np.ndarray, window_s: float, t_floor: float = -math.inf):
    """Trailing RMSE over (max(t - window, t_floor), t] at each grid time."""
    out = np.full(len(t_grid), np.nan)
    ok = np.isfinite(e)
    for i, tg in enumerate(t_grid):
        m = ok & (t <= tg) & (t > max(tg - window_s, t_floor))
        if m.sum() >= 20:
            out[i] = math.sqrt(float(np.mean(e[m] ** 2)))
    return out


def _recovery(t: np.ndarray, e: np.ndarray, level: float, step_s: float = 0.25, sustained: bool = False) -> float:
    """First time >= 0 from which the RMSE of ``e`` over the next
    RECOVERY_BLOCK_S seconds is <= level; ``sustained``: and stays so for
    every later block to the end of the flight (NaN if never, or no level)."""
    if not math.isfinite(level):
        return math.nan
    ok = np.isfinite(e)
    t_end = float(t[ok][-1]) if ok.any() else 0.0
    starts = np.arange(0.0, t_end - RECOVERY_BLOCK_S + 1e-9, step_s)
    good = np.zeros(len(starts), dtype=bool)
    for i, t0 in enumerate(starts):
        m = ok & (t >= t0) & (t < t0 + RECOVERY_BLOCK_S)
        good[i] = m.sum() >= 20 and math.sqrt(float(np.mean(e[m] ** 2))) <= level
    if sustained:
        bad = np.flatnonzero(~good)
        i = 0 if len(bad) == 0 else bad[-1] + 1
        return float(starts[i]) if i < len(starts) else math.nan
    i = np.flatnonzero(good)
    return float(starts[i[0]]) if len(i) else math.nan


def _adaptation_table(t: np.ndarray, y: np.ndarray, preds: dict, grid: np.ndarray, floor: float):
    """Per predictor: error before / after the change, its trailing curve, recovery times."""
    curves, table = {}, []
    for name, p in preds.items():
        e = y - p
        pre_m = (t < 0) & (t >= -10.0) & np.isfinite(e)
        post_m = (t >= 0) & np.isfinite(e)
        pre = math.sqrt(float(np.mean(e[pre_m] ** 2))) if pre_m.any() else math.nan
        post = math.sqrt(float(np.mean(e[post_m] ** 2))) if post_m.any() else math.nan
        curve_pre = rolling_rmse(t, e, grid[grid < 0], ROLL_S)
        curve_post = rolling_rmse(t, e, grid[grid >= 0], ROLL_S, t_floor=0.0)
        curve = np.r_[curve_pre, curve_post]
        curves[name] = curve
        # recovery: the first post-change time t from which the error over the
        # next RECOVERY_BLOCK_S seconds is within 1.2x the reference (the
        # 10 s before the change; the new flow's floor)
        rec = _recovery(t, e, RECOVERY_FACTOR * pre)
        rec_floor = _recovery(t, e, RECOVERY_FACTOR * floor)
        rec_stay = _recovery(t, e, RECOVERY_FACTOR * pre, sustained=True)
        peak = float(np.nanmax(curve_post)) if np.isfinite(curve_post).any() else math.nan
        last10 = (t >= t[-1] - 10.0) & (t >= 0) & np.isfinite(e)
        table.append({"predictor": name, "pre_rmse_N": pre, "post_rmse_N": post, "peak_rolling_N": peak,
                      "last10_rmse_N": math.sqrt(float(np.mean(e[last10] ** 2))) if last10.any() else math.nan,
                      "exceeded": bool(peak > RECOVERY_FACTOR * pre), "recovery_s": rec,
                      "recovery_floor_s": rec_floor, "recovery_sustained_s": rec_stay})
    return curves, table


def adaptation_metrics(a: dict) -> dict:
    """The adaptation flight's errors against the telemetry target (what the
    refit learns; ``table``) and against flowsim's true residual
    (``table_true``, where the flight recorded it)."""
    t = a["t_s"] - a["t_change_s"]  # 0 = the scene change
    grid = np.arange(math.ceil(t[0] * 4) / 4, t[-1] + 1e-9, 0.25)
    curves, table = _adaptation_table(t, a["y"], a["preds"], grid, a.get("floor_N", math.nan))
    out = {"grid": grid, "curves": curves, "table": table, "curves_true": {}, "table_true": []}
    y_true = a.get("y_true")
    if y_true is not None and np.isfinite(y_true).any():
        out["curves_true"], out["table_true"] = _adaptation_table(t, y_true, a["preds"], grid,
                                                                  a.get("floor_true_N", math.nan))
    return out


# ------------------------------------------------------------------ figures

def _plt():
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        return plt
    except ImportError:
        return None


def fig_closed_loop(cl: list[dict], path: Path) -> str | None:
    plt = _plt()
    if plt is None or not cl:
        return None
    from flightcore.dataset import read

    scenes = [s for s in CLOSED_LOOP_SCENES if any(r["scene"] == s for r in cl)]
    fig, ax = plt.subplots(2, len(scenes), figsize=(6 * len(scenes), 7), squeeze=False)
    for j, s in enumerate(scenes):
        r = next(r for r in cl if r["scene"] == s)
        for lab, f, col in (("no ff", r["dataset_no_ff"], "tab:red"), ("PRC ff", r["dataset_ff"], "tab:blue")):
            d = read(f)
            m = d["tracking"] == 1
            if lab == "no ff":
                ax[0][j].plot(d["t_traj_s"][m], d["z_ref_up_m"][m], "k--", lw=1, label="reference")
            ax[0][j].plot(d["t_traj_s"][m], d["z_up_m"][m], color=col, lw=0.8, label=lab)
            ax[1][j].plot(d["t_traj_s"][m], (d["z_up_m"] - d["z_ref_up_m"])[m] * 100, color=col, lw=0.8, label=lab)
            if lab == "PRC ff":
                ax[0][j].set_title(f"{s} (seed {r['seed']}): RMSE {r['rmse_no_ff_m'] * 100:.2f} -> "
                                   f"{r['rmse_ff_m'] * 100:.2f} cm")
        ax[0][j].set_ylabel("altitude above home (m)")
        ax[1][j].set_ylabel("tracking error (cm)")
        ax[1][j].set_xlabel("trajectory time (s)")
        ax[0][j].legend(fontsize=7)
        ax[1][j].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


def fig_adaptation(a: dict, am: dict, path: Path) -> str | None:
    plt = _plt()
    if plt is None:
        return None
    t = a["t_s"] - a["t_change_s"]
    truth = bool(am.get("curves_true"))
    fig, ax = plt.subplots(3 if truth else 2, 1, figsize=(9, 9.5 if truth else 7), sharex=True)
    ax[0].plot(t, a["y"], color="0.6", lw=0.6, label="telemetry target")
    if truth:
        ax[0].plot(t, a["y_true"], "k", lw=0.9, label="true residual")
    for name, p in a["preds"].items():
        if name.endswith("+ offset") and not name.startswith("prc"):
            continue  # in the table; the figure keeps one of them
        ax[0].plot(t, p, lw=0.7, label=name)
        ax[1].plot(am["grid"], am["curves"][name], lw=1.2, label=name)
        if truth:
            ax[2].plot(am["grid"], am["curves_true"][name], lw=1.2, label=name)
    for ev in a["refits"]:
        for x in ax[1:]:
            x.axvline(ev[0] - a["t_change_s"], color="0.7", lw=0.6, ls=":")
    for x in ax:
        x.axvline(0, color="r", lw=1)
    ax[0].set_ylabel("ΔF_z (N)")
    ax[1].set_ylabel(f"trailing {ROLL_S:g} s RMSE\nvs telemetry (N)")
    if truth:
        ax[2].set_ylabel(f"trailing {ROLL_S:g} s RMSE\nvs true residual (N)")
    ax[-1].set_xlabel(f"t (s) from entering the {a['new_scene']} scene (dotted: PRC refits)")
    ax[0].legend(fontsize=7, ncol=2)
    ax[1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


# ------------------------------------------------------------------ report

def _f(x, fmt="{:.3f}"):
    try:
        return fmt.format(x) if x is not None and math.isfinite(float(x)) else "–"
    except (TypeError, ValueError):
        return str(x)


def _ms(vals):
    v = np.asarray([x for x in vals if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return math.nan, math.nan
    return float(v.mean()), float(v.std(ddof=1)) if len(v) > 1 else 0.0


def _rel(p: str, out: Path) -> str:
    try:
        return str(Path(p).resolve().relative_to(out.resolve()))
    except ValueError:
        return str(p)


def _never(x) -> str:
    """A recovery time (s), or 'never'."""
    return _f(x, "{:.2f}") if math.isfinite(x) else "never"


def _adaptation_target(w, adapt: dict, table: list, against: str, fl: float) -> bool:
    """Write the adaptation target's lines for one error table; True if met."""
    r = next(r for r in table if r["predictor"].startswith("prc (refit"))
    rec_s = r["recovery_s"]
    met = bool(math.isfinite(rec_s) and rec_s <= 10.0)
    # a pre-change reference that is itself blown up (the flying readout
    # diverged before the change) makes "back within 1.2x" trivially true
    fz = next((x for x in table if x["predictor"] == "prc (frozen)"), None)
    degraded = bool(fz and math.isfinite(fz["pre_rmse_N"]) and r["pre_rmse_N"] > 1.5 * fz["pre_rmse_N"])
    if degraded:
        met = False
        w(f"- **Adaptation, against the {against}: inconclusive**: the flying PRC's error in the 10 s before the "
          f"change ({_f(r['pre_rmse_N'])} N) is over 1.5x the frozen PRC's on the same inputs "
          f"({_f(fz['pre_rmse_N'])} N): its readout diverged before the change, so the 1.2x test below "
          "is not evidence of adaptation; counted as MISSED.")
    extra = "" if r["exceeded"] else " (the change never raised the PRC's trailing error above 1.2x: nothing to recover from)"
    stay = r.get("recovery_sustained_s", math.nan)
    w(f"- **Adaptation, against the {against}**: PRC back within 1.2x its pre-change error (over a "
      f"{RECOVERY_BLOCK_S:g} s block) after {_f(rec_s, '{:.2f}') + ' s' if math.isfinite(rec_s) else 'never (within this flight)'} "
      f"(target ≤ 10 s){extra}. **{'MET' if met else 'MISSED'}**. Sustained to the end of the flight: "
      f"{_f(stay, '{:.2f}') + ' s after the change' if math.isfinite(stay) else 'no'}.")
    rf = r.get("recovery_floor_s", math.nan)
    w(f"  The new flow's floor is {_f(fl)} N ({_f(fl / r['pre_rmse_N'], '{:.2f}')}x the pre-change error); "
      f"the PRC was within 1.2x of that floor {_f(rf, '{:.2f}') + ' s after the change' if math.isfinite(rf) else 'never'}.")
    if fz:
        w(f"  After the change the flying PRC's RMSE was {_f(r['post_rmse_N'])} N (last 10 s: "
          f"{_f(r['last10_rmse_N'])} N) vs frozen PRC {_f(fz['post_rmse_N'])} N "
          f"({_f(fz['post_rmse_N'] / fz['pre_rmse_N'], '{:.2f}')}x its own error before the change).")
    fo = {x["predictor"][:-len(" (frozen) + offset")]: x for x in table if x["predictor"].endswith("(frozen) + offset")}
    if fo:
        w("  The offset tracker's part, each frozen predictor with the tracker alone (offline): "
          + "; ".join(f"{n} RMSE after {_f(x['post_rmse_N'])} N (last 10 s {_f(x['last10_rmse_N'])} N), back "
                      f"within 1.2x after {_never(x['recovery_s'])} s" for n, x in fo.items()) + ".")
        if "prc" in fo and fo["prc"]["post_rmse_N"] <= 1.05 * r["post_rmse_N"]:
            w("  So the recovery is the tracker's, not the refit's: the frozen PRC with the tracker does "
              "as well after the change as the refitting one.")
        better = [n for n, x in fo.items() if n != "prc" and x["post_rmse_N"] < r["post_rmse_N"]]
        if better:
            w(f"  Frozen, with the tracker alone, {' and '.join(better)} did better after the change than the "
              "refitting PRC.")
    return met


def write_report(out: Path, cfg: dict, rec: list, bench: dict, cl: list, adapt: dict | None, am: dict | None,
                 figs: dict, sweep_md: str | None, errors: list) -> tuple[Path, dict]:
    L = []
    w = L.append
    w("# Evidence: the paper's experiments over MAVLink\n")
    w(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')} on {platform.node()} ({platform.machine()}, "
      f"{os.cpu_count()} CPUs, Python {platform.python_version()}), in {cfg['wall_s']:.0f} s wall; flights on "
      f"a {cfg['pool']}.\n")
    if cfg["quick"]:
        w(f"**Quick mode**: {cfg['duration_s']:g} s flights (the paper: 200 s), {cfg['trials']} trial(s) per "
          f"regime (the paper: 10), MLP and TCN trained for {cfg['epochs']} epochs (the paper: 200). The numbers "
          "below exercise every stage; they are not the paper-scale measurement.\n")
    w("## Commands and seeds\n")
    w("```sh\n" + cfg["command"] + "\n```\n")
    w(f"- seeds: {', '.join(str(s) for s in cfg['seeds'])} (trial i uses seed i for the flowsim noise and the "
      "random trajectory); flowsim runs in lockstep, so a seed reproduces a flight exactly;")
    w(f"- trajectory length {cfg['duration_s']:g} s per flight; adaptation flight {cfg['adapt_duration_s']:g} s;")
    w(f"- MLP/TCN epochs {cfg['epochs']}; PRC: the registry default (map mode, 4 x 50 nodes, injection -5 dB, "
      "feedback -30 dB, ridge alpha 1e-4);")
    w("- each stage's code: `tools/record_flight.py:record`, `tools/bench_prediction.py:evaluate/figures`, "
      "`companion/demo.py:run_demo`, `companion/refit.py:RefitManager`, flowsim `--scene-change`.\n")
    if errors:
        w("## Errors\n")
        for e in errors:
            w(f"- {e}")
        w("")

    w("## 1. Data collection\n")
    w("| regime | scene | trajectory | amplitudes | seed | duration (s) | rows | file |")
    w("|---|---|---|---|---|---|---|---|")
    for r in sorted(rec, key=lambda r: (r["regime"], r["seed"])):
        w(f"| {r['regime']} | {r['scene']} | {r['trajectory']} | {r['amplitudes']} | {r['seed']} | "
          f"{r['duration_s']:g} | {r['rows']} | `{_rel(r['file'], out)}` |")
    w("\nOne CSV per flight (tracking phase only), the companion's telemetry plus flowsim's true residual "
      "(`residual_true_N`).\n")

    w("## 2. Prediction comparison (Fig. 3)\n")
    w("Per regime, the trials concatenated in seed order; first two thirds train, last third validates (time "
      "order); predictors trained on the telemetry residual `residual_N[k+1]` and scored against flowsim's true "
      "residual. NRMSE = RMSE / std(true residual over the validation third). The ground-effect model is the "
      "paper's near-ground baseline; it is listed in every regime for completeness.\n")
    names = list(FIG3_PREDICTORS)
    w("| regime | rows | " + " | ".join(f"{n} NRMSE" for n in names) + " | " +
      " | ".join(f"{n} RMSE (N)" for n in names) + " |")
    w("|---|---|" + "---|" * (2 * len(names)))
    for reg, *_ in REGIMES:
        b = bench.get(reg)
        if not b:
            continue
        by = {r["name"]: r for r in b["results"]}
        w(f"| {reg} | {b['rows']} | " + " | ".join(_f(by.get(n, {}).get("nrmse")) for n in names) + " | " +
          " | ".join(_f(by.get(n, {}).get("rmse_N")) for n in names) + " |")
    w("\nError percentiles (N) of the validation third, p5 / p50 / p95:\n")
    w("| regime | " + " | ".join(names) + " |")
    w("|---|" + "---|" * len(names))
    for reg, *_ in REGIMES:
        b = bench.get(reg)
        if not b:
            continue
        by = {r["name"]: r for r in b["results"]}
        cells = []
        for n in names:
            pc = by.get(n, {}).get("error_percentiles_N")
            cells.append(f"{pc['5']:+.2f} / {pc['50']:+.2f} / {pc['95']:+.2f}" if pc else "–")
        w(f"| {reg} | " + " | ".join(cells) + " |")
    w("")
    for reg, *_ in REGIMES:
        b = bench.get(reg)
        if b and b["figures"]:
            w(f"**{reg}**: truth vs predictions, error over time, error distribution\n")
            w(f"![{reg}]({_rel(b['figures'][0], out)})\n")

    w("## 3. Closed-loop tracking (Fig. 4)\n")
    w("`run_demo`: per trial, one flight without feedforward, the PRC fitted on it, the same trajectory "
      "flown again with the PRC feedforward and the in-flight refit every 10 s; multisine trajectory.\n")
    w("| scene | seed | RMSE no ff (cm) | RMSE PRC ff (cm) | reduction | max err no ff (cm) | max err PRC ff (cm) | refits accepted/total |")
    w("|---|---|---|---|---|---|---|---|")
    cl_all, cl = cl, [r for r in cl if r.get("hte", 1)]  # PX4's defaults here; HTE off in its own section
    for r in sorted(cl, key=lambda r: (r["scene"], r["seed"])):
        acc = sum(1 for e in r["refits"] if e[1] == "ACCEPTED")
        w(f"| {r['scene']} | {r['seed']} | {r['rmse_no_ff_m'] * 100:.2f} | {r['rmse_ff_m'] * 100:.2f} | "
          f"{r['rmse_reduction'] * 100:.1f} % | {r['max_error_no_ff_m'] * 100:.2f} | {r['max_error_ff_m'] * 100:.2f} | "
          f"{acc}/{len(r['refits'])} |")
    w("\nMean ± standard deviation over trials:\n")
    w("| scene | trials | RMSE no ff (cm) | RMSE PRC ff (cm) | reduction (%) | max err no ff (cm) | max err PRC ff (cm) |")
    w("|---|---|---|---|---|---|---|")
    cl_summary = {}
    for s in CLOSED_LOOP_SCENES:
        rs = [r for r in cl if r["scene"] == s]
        if not rs:
            continue
        cols = {k: _ms([r[k] for r in rs]) for k in ("rmse_no_ff_m", "rmse_ff_m", "rmse_reduction",
                                                       "max_error_no_ff_m", "max_error_ff_m")}
        cl_summary[s] = cols
        w(f"| {s} | {len(rs)} | " + " | ".join(f"{cols[k][0] * 100:.2f} ± {cols[k][1] * 100:.2f}" for k in cols) + " |")
    w("")
    if figs.get("closed_loop"):
        w(f"![closed loop]({_rel(figs['closed_loop'], out)})\n")

    w("### PX4's hover-thrust estimator (beyond the paper)\n")
    off = [r for r in cl_all if not r.get("hte", 1)]
    on = [r for r in cl if r["scene"] == HTE_SCENE]
    if off and on:
        w(f"The {HTE_SCENE} flights again with `MPC_USE_HTE=0` (flowsim `--param`): PX4 then keeps its "
          "configured hover thrust instead of estimating it in flight, so the mean of the residual is left "
          "to the position loop's integrator, and to the feedforward.\n")
        w("| MPC_USE_HTE | trials | RMSE no ff (cm) | RMSE PRC ff (cm) | reduction (%) |")
        w("|---|---|---|---|---|")
        for lab, rs in (("1 (PX4 default)", on), ("0", off)):
            cols = [_ms([r[k] for r in rs]) for k in ("rmse_no_ff_m", "rmse_ff_m", "rmse_reduction")]
            w(f"| {lab} | {len(rs)} | " + " | ".join(f"{m * 100:.2f} ± {sd * 100:.2f}" for m, sd in cols) + " |")
        w("")
    else:
        w("(not run)\n")

    w("## 4. Cost comparison (Fig. 5)\n")
    cb = bench.get(COST_REGIME)
    if cb:
        w(f"Every installed predictor on the {COST_REGIME} data ({cb['rows']} rows). Training time: one fit on "
          "the training two thirds, on this machine's CPU (the PRC is emulated in software, so its 'hardware "
          "speed' feature extraction is a Python/numba loop here). Inference: median and p99 of one "
          "`predict_one` call in a Python loop.\n")
        w("| predictor | NRMSE | train (s) | step median (µs) | step p99 (µs) | MACs/step | trainable | history |")
        w("|---|---|---|---|---|---|---|---|")
        for r in cb["results"]:
            w(f"| {r['name']} | {_f(r['nrmse'])} | {r['train_time_s']:.4f} | {r['step_median_us']:.1f} | "
              f"{r['step_p99_us']:.1f} | {r['macs_per_step']} | {r['n_trainable']} | {r['history_len']} |")
        for n, why in cb["skipped"].items():
            w(f"| {n} | skipped: {why} | | | | | | |")
        w("")
        if cb["cost_figures"]:
            w(f"![radar]({_rel(cb['cost_figures'][0], out)})\n")

    w("## 5. Online adaptation (Fig. 6)\n")
    if adapt:
        w(f"Flight A: the {adapt['known_scene']} scene only, no feedforward, {adapt['duration_s']:g} s multisine "
          f"in the band {adapt['band_m'][0]:.2f}–{adapt['band_m'][1]:.2f} m above home (valid in both scenes); "
          f"tracking began at vehicle time {adapt['t_track0_known_s']:.2f} s. PRC, MLP and TCN "
          f"({adapt['epochs']} epochs) are fitted on flight A.\n")
        w(f"Flight B: same trajectory and seed ({adapt['seed']}), flowsim started with "
          f"`--scene-change {adapt['t_change_s']:g}:{adapt['new_scene']}` (vehicle time since flowsim start), "
          f"i.e. {adapt['pre_s']:g} s after flight A's tracking start; in flight B tracking began at "
          f"{adapt['t_track0_adapt_s']:.2f} s, so the scene changed at trajectory time "
          f"{adapt['t_traj_at_change_s']:.2f} s. The PRC flies the feedforward and refits every 10 s of vehicle "
          "time (RefitManager: fixed penalty, change detection, seeded with flight A's statistics; "
          + (("changes detected at " + ", ".join(f"{c - adapt['t_change_s']:+.2f} s"
                                                  for c in adapt["changes_detected"]) + " from the scene change")
             if adapt.get("changes_detected") else "no change of flow detected")
          + "). **MLP, TCN and a frozen copy of "
          "the PRC did not fly**: they were evaluated offline on flight B's recorded inputs (which were shaped "
          "by the PRC's feedforward). Errors against the telemetry residual `residual_N[k+1]` (the quantity "
          "the refit learns) and against flowsim's true residual.\n")
        w(f"The flying PRC's prediction includes the offset tracker (its error's exponential mean over "
          f"{adapt.get('offset_tau_s', math.nan):g} s, added to the next prediction; `companion.refit.OffsetTracker`). "
          "The frozen predictors appear without it and, offline, with the same tracker ('+ offset'): the "
          "difference between 'prc (frozen) + offset' and the flying PRC is what the refit adds.\n")
        fl = adapt.get("floor_N", math.nan)
        w(f"The new flow's floor: a readout of the same reservoir fitted on flight B's own post-change rows "
          f"(from +5 s, in sample) has RMSE {_f(fl)} N there, {_f(fl / am['table'][0]['pre_rmse_N'], '{:.2f}')}x "
          "the flying PRC's error before the change: no readout of this reservoir gets closer to the "
          "pre-change error in this flow.\n")

        def adapt_table(rows):
            w(f"| predictor | RMSE 10 s before (N) | RMSE after (N) | peak trailing {ROLL_S:g} s RMSE after (N) | "
              "RMSE last 10 s (N) | back within 1.2x of before (s) | ... and stays (s) | within 1.2x of the floor (s) |")
            w("|---|---|---|---|---|---|---|---|")
            for r in rows:
                w(f"| {r['predictor']} | {_f(r['pre_rmse_N'])} | {_f(r['post_rmse_N'])} | {_f(r['peak_rolling_N'])} | "
                  f"{_f(r['last10_rmse_N'])} | {_never(r['recovery_s'])} | {_never(r.get('recovery_sustained_s', math.nan))} | "
                  f"{_never(r.get('recovery_floor_s', math.nan))} |")

        w("Against the telemetry target `residual_N[k+1]`:\n")
        adapt_table(am["table"])
        if am.get("table_true"):
            w(f"\nAgainst flowsim's true residual at k+1 (the floor: the same in-sample readout, {_f(adapt.get('floor_true_N', math.nan))} N "
              "against the truth). The telemetry target's per-tick noise, about 0.5 N, sits in every error above "
              "and hides a change of the flow smaller than that; this table does not carry it:\n")
            adapt_table(am["table_true"])
        w(f"\n'Back within 1.2x': the first time after the change from which the RMSE over the next "
          f"{RECOVERY_BLOCK_S:g} s is within 1.2x the reference (the RMSE of the 10 s before the change; the "
          f"floor); '... and stays': from which every later {RECOVERY_BLOCK_S:g} s block to the end of the "
          "flight is.\n")
        w("Refit events (vehicle time from the scene change; solve = forgetting + merge + Cholesky solve; "
          "to flying = solve + scoring on the held-out tail + swap):\n")
        w("| t from change (s) | trigger | outcome | RMSE new (N) | RMSE flying (N) | solve (ms) | to flying (ms) |")
        w("|---|---|---|---|---|---|---|")
        for ev in adapt["refits"]:
            w(f"| {ev[0] - adapt['t_change_s']:+.2f} | {ev[6]} | {ev[1]} | {_f(ev[2])} | {_f(ev[3])} | "
              f"{_f(ev[4], '{:.2f}')} | {_f(ev[5], '{:.2f}')} |")
        w("")
        if figs.get("adaptation"):
            w(f"![adaptation]({_rel(figs['adaptation'], out)})\n")
    else:
        w("(not run)\n")

    if sweep_md:
        w("## 6. Parameter sweep\n")
        w(sweep_md.strip() + "\n")

    # ---------------- targets
    w("## Targets\n")
    targets = {}

    def nr(reg, n):
        b = bench.get(reg)
        if not b:
            return math.nan
        return next((r["nrmse"] for r in b["results"] if r["name"] == n), math.nan)

    for reg in ("ground-multisine", "ground-random"):
        if reg not in bench:  # stage not run (or failed: see Errors)
            continue
        p, t, m, g = (nr(reg, n) for n in ("prc", "tcn", "mlp", "ground-effect"))
        met = bool(p <= t and p < m and p < g)
        targets[f"prediction {reg}"] = met
        w(f"- **Near-ground prediction ({reg})**: PRC NRMSE {_f(p)} vs TCN {_f(t)}, MLP {_f(m)}, ground-effect "
          f"{_f(g)} → PRC ≤ TCN: {'yes' if p <= t else 'no'}; < MLP: {'yes' if p < m else 'no'}; "
          f"< ground-effect: {'yes' if p < g else 'no'}. **{'MET' if met else 'MISSED'}**.")
    if "confined" in cl_summary:
        red = cl_summary["confined"]["rmse_reduction"][0]
        met = bool(red >= 0.5)
        targets["closed loop confined"] = met
        w(f"- **Confined closed loop**: altitude RMSE reduced by {red * 100:.1f} % on average (target ≥ 50 %). "
          f"**{'MET' if met else 'MISSED'}**.")
    if adapt:
        # judged against the true residual where the flight recorded it (as
        # section 2 is); the telemetry target's noise is in both references
        judged = "table_true" if am.get("table_true") else "table"
        for key in ("table", "table_true"):
            if am.get(key):
                m = _adaptation_target(w, adapt, am[key], "true residual" if key == "table_true" else "telemetry target",
                                       adapt.get("floor_true_N" if key == "table_true" else "floor_N", math.nan))
                if key == judged:
                    targets["adaptation recovery"] = m
        w(f"  (The target is judged against the {'true residual' if judged == 'table_true' else 'telemetry target'}.)")
        sol = [ev[5] for ev in adapt["refits"] if len(ev) > 5 and ev[5] and ev[5] > 0]
        sol += [ev[5] for r2 in cl for ev in r2["refits"] if len(ev) > 5 and ev[5] and ev[5] > 0]
        if sol:
            p90 = float(np.percentile(sol, 90))
            met = bool(np.median(sol) < 1.0)
            targets["refit under 1 ms"] = met
            w(f"- **Refit time** (window close to the new readout flying: forgetting, merge, Cholesky solve, "
              f"scoring, swap): {len(sol)} refits (adaptation and closed-loop flights), median "
              f"{np.median(sol):.2f} ms, 90th percentile {p90:.2f} ms, max {max(sol):.2f} ms (target < 1 ms "
              f"each; counted on the median: these flights share two cores with flowsim and the other flights). "
              f"**{'MET' if met else 'MISSED'}**. tools/bench_refit.py measures it alone.")
    w("")
    (out / "report.md").write_text("\n".join(L), encoding="utf-8")
    return out / "report.md", targets


# ------------------------------------------------------------------ main

def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--quick", action="store_true", help="short flights, one trial, few epochs (a few minutes)")
    ap.add_argument("--out", default="evidence-out", help="output directory (default %(default)s)")
    ap.add_argument("--trials", type=int, help="trials per regime (default 10; quick 1)")
    ap.add_argument("--duration", type=float, help="trajectory length per flight in s (default 200; quick 15)")
    ap.add_argument("--seeds", help="comma-separated seeds, one per trial (default 1..trials)")
    ap.add_argument("--epochs", type=int, help="MLP/TCN epochs (default 200; quick 3)")
    ap.add_argument("--adapt-duration", type=float, help="adaptation flight length in s (default 120; quick 36)")
    ap.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786), or 'local' for a LocalCluster")
    ap.add_argument("--workers", type=int, default=2, help="local workers (process pool or LocalCluster; default 2)")
    ap.add_argument("--sweep", metavar="FILE.md", help="include this tools/sweep.py markdown section")
    ap.add_argument("--adapt-scenes", default=f"{ADAPT_KNOWN}:{ADAPT_NEW}", metavar="KNOWN:NEW",
                    help="the adaptation flight's scenes: it flies KNOWN, then NEW mid-trajectory (default %(default)s)")
    ap.add_argument("--stages", default=",".join(STAGES), metavar="S,S",
                    help="run only these of %(default)s (to redo one that failed; the others read 'not run')")
    a = ap.parse_args(argv)
    stages = {x.strip() for x in a.stages.split(",") if x.strip()}
    if not stages or stages - set(STAGES):
        ap.error(f"--stages takes a comma-separated subset of {', '.join(STAGES)}, got {a.stages!r}")
    quick = a.quick
    from flightcore.scenes import SCENES

    known, _, new = a.adapt_scenes.partition(":")
    if known not in SCENES or new not in SCENES or known == new:
        ap.error(f"--adapt-scenes takes KNOWN:NEW, two different scenes of {', '.join(sorted(SCENES))}; "
                 f"got {a.adapt_scenes!r}")
    trials = a.trials or (1 if quick else 10)
    seeds = [int(s) for s in a.seeds.split(",")] if a.seeds else list(range(1, trials + 1))
    trials = len(seeds)
    duration = a.duration or (15.0 if quick else 200.0)
    epochs = a.epochs or (3 if quick else 200)
    adapt_dur = a.adapt_duration or (36.0 if quick else 120.0)
    pre_s = 12.0 if adapt_dur < 60 else 40.0
    out = Path(a.out).resolve()
    (out / "data").mkdir(parents=True, exist_ok=True)
    (out / "figures").mkdir(parents=True, exist_ok=True)
    cmd = "python -m tools.evidence " + " ".join(shlex.quote(x) for x in (argv if argv is not None else sys.argv[1:]))
    repo = str(REPO)
    t_start = time.monotonic()
    pool = Pool(a.scheduler, a.workers)
    what = []
    if "prediction" in stages:
        what.append(f"{len(REGIMES)} regimes x {trials} trial(s)")
    if "closed-loop" in stages:
        what.append(f"{len(CLOSED_LOOP_SCENES) + 1} closed-loop cases x {trials} trial(s)")
    if {"prediction", "closed-loop"} & stages:
        what.append(f"{duration:g} s flights")
    if "adaptation" in stages:
        what.append(f"a {adapt_dur:g} s adaptation flight ({known} to {new})")
    print(f"evidence: {', '.join(st for st in STAGES if st in stages)}; {', '.join(what)}, on a {pool.kind}",
          file=sys.stderr)
    errors: list[str] = []
    rec, cl, bench = [], [], {}
    adapt = None
    try:
        futs = {}
        motor_tau_s = 0.0
        if {"prediction", "adaptation"} & stages:
            # the motors' lag, identified as a companion would (the closed-loop
            # stage's demo does it on its own training flight)
            from harness.demo import identify_lag_flight

            lag = identify_lag_flight(known, out / "identify", seed=99, duration_s=20.0 if quick else 60.0)
            motor_tau_s = lag.tau_s
            print(f"evidence: motor time constant identified on a random-trajectory flight: "
                  f"{motor_tau_s * 1e3:.1f} ms (identified: {lag.identified})", file=sys.stderr)
        # the longest chain first
        if "adaptation" in stages:
            futs[pool.submit(task_adaptation, repo, adapt_dur, pre_s, seeds[0], epochs, str(out / "adapt"),
                             known, new, motor_tau_s)] = ("adapt",)
        for s in CLOSED_LOOP_SCENES if "closed-loop" in stages else ():
            for sd in seeds:
                futs[pool.submit(task_closed_loop, repo, s, duration, sd, str(out / "closed-loop" / f"{s}-{sd}"))] = ("cl",)
        for sd in seeds if "closed-loop" in stages else ():  # beyond the paper: confined with PX4's HTE off
            futs[pool.submit(task_closed_loop, repo, HTE_SCENE, duration, sd,
                             str(out / "closed-loop" / f"{HTE_SCENE}-{sd}-hte0"), 0)] = ("cl",)
        regimes = REGIMES if "prediction" in stages else ()
        for reg, scene, traj, amps in regimes:
            for sd in seeds:
                f = str(out / "data" / f"{reg}-seed{sd}.csv")
                futs[pool.submit(task_record, repo, reg, scene, traj, amps, duration, sd, f, motor_tau_s)] = ("rec", reg)
        pending_rec = {reg: trials for reg, *_ in regimes}
        bar = _bar(len(futs) + len(regimes), "evidence tasks")
        todo = set(futs)
        ac = pool.as_completed(list(todo))
        for fut in ac:
            tag = futs[fut]
            try:
                r = fut.result()
            except Exception as exc:  # one failed flight must not lose the rest
                errors.append(f"{tag[0]} {tag[1:] or ''}: {type(exc).__name__}: {exc}")
                r = None
                if tag[0] == "rec":
                    pending_rec[tag[1]] -= 1
            if r is not None:
                if tag[0] == "rec":
                    rec.append(r)
                    pending_rec[tag[1]] -= 1
                elif tag[0] == "cl":
                    cl.append(r)
                elif tag[0] == "adapt":
                    adapt = r
                elif tag[0] == "bench":
                    bench[r["regime"]] = r
            if tag[0] == "rec" and pending_rec[tag[1]] == 0:
                reg = tag[1]
                files = [x["file"] for x in sorted(rec, key=lambda x: x["seed"]) if x["regime"] == reg]
                if files:
                    from reservoir.registry import PREDICTOR_NAMES

                    preds = list(PREDICTOR_NAMES) if reg == COST_REGIME else list(FIG3_PREDICTORS)
                    nf = pool.submit(task_bench, repo, reg, files, preds, epochs, str(out / "figures" / reg),
                                     str(out / "figures" / "cost") if reg == COST_REGIME else None)
                    futs[nf] = ("bench", reg)
                    ac.add(nf) if hasattr(ac, "add") else None
                    if not hasattr(ac, "add"):
                        # concurrent.futures: wait for it at the end
                        todo.add(nf)
                else:
                    bar.update(1)
            bar.update(1)
        # concurrent.futures' as_completed does not grow: collect the bench tasks it did not see
        for fut, tag in list(futs.items()):
            if tag[0] == "bench" and tag[1] not in bench and pool.dask is None:
                try:
                    bench[tag[1]] = fut.result()
                except Exception as exc:
                    errors.append(f"bench {tag[1]}: {type(exc).__name__}: {exc}")
                bar.update(1)
        bar.close()
    finally:
        pool.close()
    figs = {}
    figs["closed_loop"] = fig_closed_loop([r for r in cl if r.get("hte", 1)], out / "figures" / "closed_loop_fig4.png")
    am = None
    if adapt is not None:
        am = adaptation_metrics(adapt)
        figs["adaptation"] = fig_adaptation(adapt, am, out / "figures" / "adaptation_fig6.png")
    sweep_md = Path(a.sweep).read_text() if a.sweep else None
    cfg = {"quick": quick, "stages": sorted(stages), "trials": trials, "seeds": seeds, "duration_s": duration, "epochs": epochs,
           "adapt_duration_s": adapt_dur, "pool": pool.kind, "command": cmd, "wall_s": time.monotonic() - t_start}
    report, targets = write_report(out, cfg, rec, bench, cl, adapt, am, figs, sweep_md, errors)
    summary = {"config": cfg, "targets": targets, "errors": errors,
               "prediction": {reg: {r["name"]: {"nrmse": r["nrmse"], "rmse_N": r["rmse_N"]} for r in b["results"]}
                              for reg, b in bench.items()},
               "cost": bench.get(COST_REGIME, {}).get("results", []),
               "closed_loop": [{k: v for k, v in r.items()} for r in cl],
               "adaptation": None if am is None else {"table": am["table"], "table_true": am["table_true"],
                                                      "floor_N": adapt["floor_N"], "floor_true_N": adapt["floor_true_N"],
                                                      "scenes": [adapt["known_scene"], adapt["new_scene"]],
                                                      "refits": adapt["refits"],
                                                      "t_change_s": adapt["t_change_s"],
                                                      "t_traj_at_change_s": adapt["t_traj_at_change_s"]}}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=float))
    print(f"report: {report} ({cfg['wall_s']:.0f} s)", file=sys.stderr)
    for k, v in targets.items():
        print(f"  target {k}: {'met' if v else 'missed'}", file=sys.stderr)
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
