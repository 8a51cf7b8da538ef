#!/usr/bin/env python
"""Trials and parameter sweeps of the deep PRC as tasks on Dask distributed.

    python -m tools.sweep [--scheduler tcp://host:8786] [--workers 2] [--trials N]
        [--param injection_db=-10,-5,0] [--param feedback_db=-40,-30,-20]
        [--scene confined] [--duration 30] [--out sweep-out]
    python -m tools.sweep --datasets ground-1.csv ground-2.csv --param ...   # offline, no flights

Offline (``--datasets``), the recordings are joined end to end in the order
given and the last third of the whole, the end of the last file, validates:
recordings of two scenes test one readout across both.

The reservoir is ``--predictor prc-laser`` by default (the Lang-Kobayashi
lasers, where ``injection_db`` and ``feedback_db`` act; the reduced map of
``prc`` ignores them). Every combination of the ``--param`` values (a grid; names are
:class:`reservoir.DeepPRC` constructor keywords, e.g. ``injection_db``,
``feedback_db``, ``n_nodes``, ``n_layers``, ``seed``, or ``alpha`` for the
ridge readout), times ``--trials`` seeds, is one task. A task is a whole
experiment on its own flowsim/companion pair (flowsim in lockstep on free
loopback ports, so tasks never collide): a flight without feedforward, the
PRC with those parameters fitted on it, its offline one-step NRMSE (first two
thirds train, last third validates, against flowsim's true residual), and the
same trajectory flown again with the PRC feedforward and the in-flight
refit. Results: DIR/sweep.json (every task), DIR/sweep.md (a markdown
section, per combination mean ± std over trials; ``tools/evidence.py --sweep
DIR/sweep.md`` includes it).

The tasks run on a Dask LocalCluster (``--workers`` processes, one thread
each) by default, or on the cluster behind ``--scheduler`` (its workers need
this project installed, and ``--out`` on a filesystem they share). Dask is
the optional extra ``cluster``: pip install 'prc-companion[cluster]'.
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import inspect
import itertools
import json
import math
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

EXTRA_HINT = "pip install 'prc-companion[cluster]' (dask[distributed] and tqdm)"


def _need_dask():
    try:
        import dask  # noqa: F401
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError as exc:
        raise SystemExit(f"tools/sweep.py needs Dask distributed, the optional extra 'evidence': {EXTRA_HINT} ({exc})")
    return Client, LocalCluster, as_completed


def parse_value(s: str):
    s = s.strip()
    for conv in (int, float):
        try:
            return conv(s)
        except ValueError:
            pass
    if s.lower() in ("true", "false"):
        return s.lower() == "true"
    return s


def parse_params(items: list[str]) -> dict[str, list]:
    from reservoir.prc import DeepPRC

    allowed = set(inspect.signature(DeepPRC.__init__).parameters) - {"self", "mode", "laser", "map_params"}
    allowed.add("alpha")
    out: dict[str, list] = {}
    for it in items:
        if "=" not in it:
            raise SystemExit(f"--param wants NAME=v1,v2,..., not {it!r}")
        name, vals = it.split("=", 1)
        name = name.strip()
        if name not in allowed:
            raise SystemExit(f"--param {name}: not a DeepPRC keyword or alpha; choose from {', '.join(sorted(allowed))}")
        v = [parse_value(x) for x in vals.split(",") if x.strip()]
        if not v:
            raise SystemExit(f"--param {name}: no values")
        out[name] = v
    return out


def grid(params: dict[str, list]) -> list[dict]:
    if not params:
        return [{}]
    keys = list(params)
    return [dict(zip(keys, combo)) for combo in itertools.product(*(params[k] for k in keys))]


def sweep_task(repo: str, params: dict, seed: int, scene: str, duration_s: float, trajectory: str,
               out_dir: str, predictor: str = "prc-laser") -> dict:
    """One experiment on its own flowsim/companion pair (runs on a Dask worker)."""
    import numpy as np

    from tools import bench_prediction as bp
    from harness.demo import fly_once
    from companion.predictors import make_predictor as make_slot
    from harness.metrics import merge_truth
    from companion.refit import seed_rows
    from flightcore.dataset import Dataset, read
    from reservoir.registry import make_predictor

    t0 = time.monotonic()
    out = Path(out_dir)
    base = fly_once(scene, duration_s, make_slot("none"), False, out, "no-ff", seed, trajectory)
    ds = read(base["dataset"])
    # the companion's CSV has no truth: merge flowsim's log in, on vehicle time
    truth = read(base["flowsim_log"])
    cols = dict(ds.columns)
    merge_truth(cols, truth["t_s"], truth["residual_true_N"])
    ds = Dataset(cols, ds.meta)
    m = ds["tracking"] == 1
    idx = np.flatnonzero(m)
    dtr = ds.slice(int(idx[0]), int(idx[-1]) + 1)
    # offline one-step prediction (the benchmark's split and scoring)
    ev = bp.evaluate(predictor, dtr, dict(params), target="residual_true_N")
    # closed loop: fit on the whole no-ff flight, fly with feedforward + refit
    pred = make_predictor(predictor, **params)
    pred.fit_dataset(dtr, horizon=1)
    seed_data = seed_rows(pred, dtr)
    ff = fly_once(scene, duration_s, pred, True, out, "ff", seed, trajectory, predictor_name="prc", refit=True,
                  seed_data=seed_data)
    refits = ff.get("refits", [])
    solve = [e[4] for e in refits if e[4] and e[4] > 0]
    return {
        "params": params, "predictor": predictor, "seed": seed, "scene": scene, "duration_s": duration_s, "trajectory": trajectory,
        "nrmse": ev["nrmse"], "rmse_N": ev["rmse_N"], "train_time_s": ev["train_time_s"],
        "rmse_no_ff_m": base["rmse_m"], "rmse_ff_m": ff["rmse_m"],
        "rmse_reduction": 1.0 - ff["rmse_m"] / base["rmse_m"] if base["rmse_m"] > 0 else math.nan,
        "max_error_ff_m": ff["max_abs_error_m"],
        "refits": len(refits), "refits_accepted": sum(1 for e in refits if e[1] == "ACCEPTED"),
        "refit_solve_ms_max": max(solve) if solve else math.nan,
        "wall_s": time.monotonic() - t0, "out_dir": str(out),
    }


def offline_task(repo: str, params: dict, files: list[str], predictor: str = "prc-laser") -> dict:
    """The PRC with these parameters on recorded datasets (``--datasets``):
    offline one-step NRMSE only, no flight (runs on a Dask worker)."""
    from tools import bench_prediction as bp

    t0 = time.monotonic()
    ev = bp.evaluate(predictor, bp.load(files), dict(params), target="residual_true_N")
    return {"params": params, "predictor": predictor, "seed": 0, "files": files,
            "nrmse": ev["nrmse"], "rmse_N": ev["rmse_N"], "train_time_s": ev["train_time_s"],
            "rmse_no_ff_m": math.nan, "rmse_ff_m": math.nan, "rmse_reduction": math.nan,
            "refits": 0, "refits_accepted": 0, "wall_s": time.monotonic() - t0}


def _ms(v):
    import numpy as np

    v = np.asarray([x for x in v if x is not None and math.isfinite(x)], dtype=float)
    if not len(v):
        return "–"
    return f"{v.mean():.3f} ± {v.std(ddof=1):.3f}" if len(v) > 1 else f"{v.mean():.3f}"


def markdown(results: list[dict], cfg: dict) -> str:
    keys = cfg["param_names"]
    if cfg.get("datasets"):
        L = [f"`{cfg['command']}`: {cfg['tasks']} tasks (parameter combinations) on {cfg['cluster']}, offline "
             f"on {len(cfg['datasets'])} recorded dataset(s) ({', '.join(Path(f).name for f in cfg['datasets'])}), "
             f"predictor {cfg['predictor']}, {cfg['wall_s']:.0f} s wall. Per combination: the PRC's one-step "
             "NRMSE against flowsim's true residual (first two thirds train, last third validates); no flight.",
             ""]
    else:
        L = [f"`{cfg['command']}`: {cfg['tasks']} tasks ({cfg['combinations']} parameter combinations × "
             f"{len(cfg['seeds'])} trial(s), seeds {', '.join(map(str, cfg['seeds']))}) on {cfg['cluster']}, "
             f"{cfg['scene']} scene, {cfg['trajectory']} {cfg['duration_s']:g} s, predictor {cfg['predictor']}, "
             f"{cfg['wall_s']:.0f} s wall. "
             "Per combination, mean ± std over trials: the PRC's offline one-step NRMSE (vs flowsim's true "
             "residual), and the closed-loop altitude RMSE without and with its feedforward (in-flight refit on).",
             ""]
    offline = bool(cfg.get("datasets"))
    hdr = keys + (["NRMSE", "RMSE (N)", "fit (s)"] if offline else
                  ["trials", "NRMSE", "RMSE no ff (cm)", "RMSE PRC ff (cm)", "reduction", "refits acc/total"])
    L.append("| " + " | ".join(hdr) + " |")
    L.append("|" + "---|" * len(hdr))
    groups: dict[str, list] = {}
    for r in results:
        groups.setdefault(json.dumps(r["params"], sort_keys=True), []).append(r)
    for k, rs in sorted(groups.items(), key=lambda kv: [kv[1][0]["params"].get(n) for n in keys]):
        p = rs[0]["params"]
        if offline:
            L.append("| " + " | ".join(str(p.get(n, "default")) for n in keys) + f" | {_ms([r['nrmse'] for r in rs])} | "
                     f"{_ms([r['rmse_N'] for r in rs])} | {_ms([r['train_time_s'] for r in rs])} |")
            continue
        L.append("| " + " | ".join(str(p.get(n, "default")) for n in keys) + f" | {len(rs)} | "
                 f"{_ms([r['nrmse'] for r in rs])} | {_ms([r['rmse_no_ff_m'] * 100 for r in rs])} | "
                 f"{_ms([r['rmse_ff_m'] * 100 for r in rs])} | {_ms([r['rmse_reduction'] * 100 for r in rs])} % | "
                 f"{sum(r['refits_accepted'] for r in rs)}/{sum(r['refits'] for r in rs)} |")
    if cfg.get("failed"):
        L += ["", "Failed tasks:", ""] + [f"- {f}" for f in cfg["failed"]]
    return "\n".join(L) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scheduler", help="Dask scheduler address (tcp://host:8786); default: a LocalCluster")
    ap.add_argument("--workers", type=int, default=2, help="LocalCluster workers (one thread each; default 2)")
    ap.add_argument("--trials", type=int, default=1, help="seeds per combination (default 1)")
    ap.add_argument("--seeds", help="comma-separated seeds (default 1..trials)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=v1,v2,...",
                    help="a DeepPRC keyword (or alpha) and its values; repeat for a grid")
    ap.add_argument("--predictor", default="prc-laser", choices=["prc-laser", "prc"],
                    help="prc-laser (Lang-Kobayashi lasers: injection_db/feedback_db act) or prc (the reduced "
                         "map, which ignores injection_db/feedback_db); default %(default)s")
    ap.add_argument("--scene", default="confined")
    ap.add_argument("--trajectory", default="multisine", choices=["multisine", "random"])
    ap.add_argument("--duration", type=float, default=30.0, help="trajectory length per flight in s (default 30)")
    ap.add_argument("--datasets", nargs="+", metavar="CSV",
                    help="offline: score each combination on these recorded datasets (tools/record_flight.py, "
                         "with residual_true_N), joined end to end in the order given: the first two thirds "
                         "train, the last third (the end of the last file) validates; no flights, "
                         "--scene/--duration/--trials ignored")
    ap.add_argument("--out", default="sweep-out")
    a = ap.parse_args(argv)
    for f in a.datasets or []:
        if not Path(f).is_file():
            ap.error(f"--datasets: no such file {f}")
    Client, LocalCluster, as_completed = _need_dask()
    params = parse_params(a.param)
    if a.predictor == "prc" and {"injection_db", "feedback_db"} & set(params):
        raise SystemExit("--predictor prc (map mode) ignores injection_db and feedback_db; sweep them with "
                         "--predictor prc-laser (the default)")
    combos = grid(params)
    seeds = [int(s) for s in a.seeds.split(",")] if a.seeds else list(range(1, a.trials + 1))
    if a.datasets:
        seeds = [0]
        files = [str(Path(f).resolve()) for f in a.datasets]
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    cmd = "python tools/sweep.py " + " ".join(argv if argv is not None else sys.argv[1:])
    t0 = time.monotonic()
    if a.scheduler:
        cluster = None
        client = Client(a.scheduler)
        where = f"the Dask cluster at {a.scheduler}"
    else:
        cluster = LocalCluster(n_workers=a.workers, threads_per_worker=1, processes=True, dashboard_address=None)
        client = Client(cluster)
        where = f"a Dask LocalCluster ({a.workers} worker{'' if a.workers == 1 else 's'} × 1 thread)"
    results, failed = [], []
    try:
        futs = {}
        for i, p in enumerate(combos):
            for sd in seeds:
                d = out / f"task-{i:03d}-seed{sd}"
                if a.datasets:
                    f = client.submit(offline_task, str(REPO), p, files, a.predictor, pure=False)
                else:
                    f = client.submit(sweep_task, str(REPO), p, sd, a.scene, a.duration, a.trajectory, str(d),
                                      a.predictor, pure=False)
                futs[f] = (p, sd)
        print(f"sweep: {len(futs)} tasks on {where}", file=sys.stderr)
        try:
            from tqdm import tqdm

            bar = tqdm(total=len(futs), desc="sweep tasks", file=sys.stderr, dynamic_ncols=True)
        except ImportError:
            bar = None
        for fut in as_completed(list(futs)):
            p, sd = futs[fut]
            try:
                results.append(fut.result())
            except Exception as exc:
                failed.append(f"{p} seed {sd}: {type(exc).__name__}: {exc}")
            if bar is not None:
                bar.update(1)
            else:
                print(f"sweep: {len(results) + len(failed)}/{len(futs)}", file=sys.stderr)
        if bar is not None:
            bar.close()
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    cfg = {"command": cmd, "tasks": len(combos) * len(seeds), "combinations": len(combos), "seeds": seeds,
           "cluster": where, "predictor": a.predictor, "scene": a.scene, "trajectory": a.trajectory, "duration_s": a.duration,
           "param_names": list(params), "params": params, "wall_s": time.monotonic() - t0, "failed": failed,
           "datasets": files if a.datasets else None}
    (out / "sweep.json").write_text(json.dumps({"config": cfg, "results": results}, indent=1, default=float))
    md = markdown(results, cfg)
    (out / "sweep.md").write_text(md)
    print(md)
    print(f"sweep: {out / 'sweep.json'}, {out / 'sweep.md'}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
