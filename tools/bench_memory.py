#!/usr/bin/env python
"""Memory and nonlinearity of the deep PRC against echo-state networks of the same size.

Four tasks, each reservoir fed one input channel, the same data, the same
ridge readout (``Ridge(alpha="gcv")`` fitted on the training rows), side by
side:

* linear memory capacity, delays 1..60 (i.i.d. uniform input, MC = sum r^2);
* NARMA10 (NRMSE);
* Mackey–Glass tau = 17, one step and 84 steps ahead (NRMSE).

Series of 3000 samples: rows 100..1999 train, 2000..2999 test. Reservoirs:
DeepPRC map and laser (4 x 50 = 200 nodes, at the operating point given by
the flags), the project's ESN 200 and reservoirpy's ESN 200 (when installed,
same hyper-parameters, inputs scaled the same way). The seed draws the
series and the reservoirs; scores are mean ± std over seeds.

    python -m tools.bench_memory [--seeds 3] [--no-laser] [--point memory] [--layers JSON] [--json]

Why the paper's point forgets (laser, 4 x 50, one input, seed 0; MC, NARMA10
NRMSE; each flag changed alone from the paper's point unless said):

* feedback vs injection: at -5 dB injection, feedback -40/-30/-20/-15/-10 dB
  gives MC 3.1/4.1/5.9/6.5/4.6; from about 5 dB below the injection up the
  laser leaves the injection lock (MC 0.5 at -6 dB). The delay loop's gain
  per sample is about kappa_fb/kappa_inj: 0.056 at the paper's point.
* ring vs synchronous delay: delay = clock + 1 node time at -5/-15 dB, MC 6.5
  -> 10.1 (each node passes its trace on to its neighbour).
* modulation depth: at -5/-15 dB, ring, depth 0.5/0.15/0.05/0.01 gives MC
  10.1/15.4/19.1/23.0 and NARMA10 0.65/0.43/0.39/0.38: the deep modulation
  drives the intensity response into its nonlinear range, and the deeper
  layers (fed by the first's field) lose memory fastest (MC per layer
  9.2/8.8/5.9/5.3 at 0.5, 15.3/15.7/13.3/6.6 at 0.05).
* node spacing: theta 5, 10, 20 ps (dt = theta/4) changes MC by less than
  the seed does at the same dB levels: the locked laser's response time
  (~1/kappa_inj) is below 20 ps, so nodes couple through the delay ring,
  not through inertia.
* feedback phase: at 0/-7 dB, depth 0.02, ring: MC 25.3 (pi/4), 28.6
  (pi/2), 22.2 (0); with the offset 2 and -6 dB, phase 3pi/8: MC 35.1,
  NARMA10 0.34. That is OPERATING_POINTS["memory"].
* a cascade of different lasers (``--layers``): memory wants a shallow
  modulation of the first laser, the UAV residual the paper's deep one; a
  memory loop behind the paper's first laser scores MC 19, NARMA10 0.377
  (CHANGELOG, 2026-12-25 night).
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import math
import sys
import time

import numpy as np

from reservoir import DeepPRC, EchoStateNetwork, Ridge
from reservoir.tasks import mackey_glass, memory_capacity, narma10, nrmse

T_ALL, WASHOUT, N_TRAIN = 3000, 100, 2000
MC_DELAYS = range(1, 61)


def _split() -> tuple[slice, slice]:
    """Training and test rows (read at call time: a test may shrink the series)."""
    return slice(WASHOUT, N_TRAIN), slice(N_TRAIN, T_ALL)

TASKS = ("memory_capacity", "narma10", "mackey_glass_1", "mackey_glass_84")


def task_data(seed: int) -> dict:
    """Inputs (T,) and targets per task for one seed."""
    rng = np.random.default_rng(1000 + seed)
    out = {"memory_capacity": (rng.uniform(-1.0, 1.0, T_ALL), None)}
    out["narma10"] = narma10(T_ALL, seed=seed)
    x = mackey_glass(T_ALL + 84, seed=seed)
    out["mackey_glass_1"] = (x[:T_ALL], x[1 : T_ALL + 1])
    out["mackey_glass_84"] = (x[:T_ALL], x[84 : T_ALL + 84])
    return out


def score(task: str, F: np.ndarray, u: np.ndarray, y) -> float:
    """MC (delays 1..60) or the test NRMSE of a GCV ridge fitted on the training rows."""
    train, test = _split()
    if task == "memory_capacity":
        return memory_capacity(F, u, MC_DELAYS, train, test)["mc"]
    rd = Ridge(alpha="gcv").fit(F[train], y[train])
    return nrmse(y[test], rd.predict(F[test]))


def _scaled(u, u_train, margin=0.05):
    """[min, max] ± margin·range of the training part -> [-1, 1], as DeepPRC.fit_scaling."""
    lo, hi = u_train.min(), u_train.max()
    span = hi - lo
    lo, hi = lo - margin * span, hi + margin * span
    return (u - lo) * (2.0 / (hi - lo)) - 1.0


def map_available(prc_kw: dict) -> bool:
    """Whether the reduced map is calibrated for this operating point."""
    if "laser" in prc_kw:
        return False  # the map's modulation depth is its calibration's, not the laser's
    try:
        DeepPRC(n_inputs=1, n_layers=1, n_nodes=2, mode="map", **prc_kw)
    except ValueError:
        return False
    return True


def reservoirs(seed: int, prc_kw: dict, laser: bool, esn: bool = True):
    """(name, factory) pairs; a factory returns an object with fit_scaling and run."""
    if map_available(prc_kw):
        yield "prc_map", lambda: DeepPRC(n_inputs=1, mode="map", seed=seed, **prc_kw)
    if laser:
        yield "prc_laser", lambda: DeepPRC(n_inputs=1, mode="laser", seed=seed, **prc_kw)
    if esn:
        yield "esn_200", lambda: EchoStateNetwork(units=200, n_inputs=1, seed=seed)


def features(make, u: np.ndarray) -> np.ndarray:
    res = make()
    U = u[:, None]
    res.fit_scaling(U[:N_TRAIN])
    return res.run(U)


def run(seeds: int = 3, prc_kw: dict | None = None, laser: bool = True, esn: bool = True,
        reservoirpy: bool = True, tasks=TASKS) -> dict:
    prc_kw = dict(prc_kw or {})
    scores: dict = {}
    times: dict = {}
    rp_make = None
    rp_skip = None
    if reservoirpy:
        try:
            from reservoir.baselines.reservoirpy_esn import make_reservoirpy_reservoir as rp_make
        except ImportError as exc:  # pragma: no cover - the extra is missing
            rp_skip = str(exc)
    for seed in range(seeds):
        data = task_data(seed)
        for task in tasks:
            u, y = data[task]
            for name, make in reservoirs(seed, prc_kw, laser, esn):
                t0 = time.perf_counter()
                F = features(make, u)
                times.setdefault(name, []).append(time.perf_counter() - t0)
                scores.setdefault(name, {}).setdefault(task, []).append(score(task, F, u, y))
            if rp_make is not None:
                try:
                    rp = rp_make(units=200, n_inputs=1, seed=seed)
                except ImportError as exc:
                    rp_make, rp_skip = None, str(exc)
                    continue
                t0 = time.perf_counter()
                F = rp.run(_scaled(u, u[:N_TRAIN])[:, None])
                times.setdefault("reservoirpy_esn_200", []).append(time.perf_counter() - t0)
                scores.setdefault("reservoirpy_esn_200", {}).setdefault(task, []).append(score(task, F, u, y))
    train, test = _split()
    out = {
        "protocol": (f"{T_ALL} samples, train rows {train.start}..{train.stop - 1}, test {test.start}.."
                     f"{test.stop - 1}, Ridge(alpha='gcv'); MC over delays {MC_DELAYS.start}..{MC_DELAYS.stop - 1} (higher is better), "
                     "the others NRMSE (lower is better)"),
        "seeds": seeds,
        "prc_config": _prc_config(prc_kw),
        "scores": {n: {t: {"mean": float(np.mean(v)), "std": float(np.std(v)), "all": [float(x) for x in v]}
                       for t, v in d.items()} for n, d in scores.items()},
        "run_s_per_series": {k: float(np.median(v)) for k, v in times.items()},
    }
    if rp_skip:
        out["reservoirpy_esn_200"] = f"skipped: {rp_skip}"
    out["targets_met"] = targets(out["scores"])
    return out


def _prc_config(prc_kw: dict) -> dict:
    cfg = DeepPRC(n_inputs=1, mode="laser", **prc_kw).config()
    out = {k: cfg[k] for k in ("n_layers", "n_nodes", "injection_db", "feedback_db", "delay_offset_nodes")}
    if "layers" in cfg:
        out["layers"] = cfg["layers"]
    out["point"] = prc_kw.get("point", "paper")
    out["input_depth"] = cfg["laser"]["input_depth"]
    out["feedback_phase_rad"] = cfg["laser"]["feedback_phase"]
    return out


def targets(sc: dict) -> dict:
    """The issue's goals, where the scores needed are present."""
    t = {}
    ref = sc.get("reservoirpy_esn_200") or sc.get("esn_200")
    las, mp = sc.get("prc_laser"), sc.get("prc_map")
    if las and ref:
        if "narma10" in las and "narma10" in ref:
            t["laser_narma10_le_esn"] = las["narma10"]["mean"] <= ref["narma10"]["mean"]
        if "memory_capacity" in las and "memory_capacity" in ref:
            t["laser_mc_ge_esn"] = las["memory_capacity"]["mean"] >= ref["memory_capacity"]["mean"]
    if las and mp:
        for task in las:
            if task in mp:
                a, b = las[task]["mean"], mp[task]["mean"]
                t[f"map_{task}_within_10pc_of_laser"] = abs(b - a) <= 0.1 * abs(a)
    return t


def _finite(name):
    def conv(text):
        v = float(text)
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{name} must be finite, got {text!r}")
        return v
    return conv


def _layers(text):
    try:
        v = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"--layers is not JSON: {exc}") from None
    if not isinstance(v, list):
        raise argparse.ArgumentTypeError("--layers must be a JSON list with one object per layer")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=3, help="seeds (series and reservoirs), default 3")
    ap.add_argument("--tasks", default=",".join(TASKS), help=f"comma list of {', '.join(TASKS)}")
    ap.add_argument("--no-laser", action="store_true", help="skip the laser mode (slower)")
    ap.add_argument("--no-reservoirpy", action="store_true", help="skip reservoirpy's ESN")
    from reservoir.prc import OPERATING_POINTS

    ap.add_argument("--point", choices=tuple(OPERATING_POINTS), default="paper",
                    help="the PRC's operating point (default %(default)s)")
    ap.add_argument("--injection-db", type=_finite("--injection-db"), default=None)
    ap.add_argument("--feedback-db", type=_finite("--feedback-db"), default=None)
    ap.add_argument("--delay-offset-nodes", type=int, default=None)
    ap.add_argument("--input-depth", type=_finite("--input-depth"), default=None,
                    help="the masters' modulation depth (laser; default the point's)")
    ap.add_argument("--layers", type=_layers, default=None, metavar="JSON",
                    help="laser only: one JSON object per layer overriding injection_db, feedback_db, "
                         "feedback_phase, delay_offset_nodes, e.g. "
                         "'[{}, {\"feedback_db\": -4, \"delay_offset_nodes\": 3}, {}, {}]'")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    a = ap.parse_args(argv)
    tasks = tuple(t for t in a.tasks.split(",") if t)
    bad = [t for t in tasks if t not in TASKS]
    if bad or not tasks:
        ap.error(f"unknown task(s) {bad}; known: {', '.join(TASKS)}")
    if a.seeds < 1:
        ap.error("--seeds must be >= 1")
    kw = {"point": a.point}
    for k in ("injection_db", "feedback_db", "delay_offset_nodes", "layers"):
        if getattr(a, k) is not None:
            kw[k] = getattr(a, k)
    if a.input_depth is not None:
        kw["laser"] = {"input_depth": a.input_depth}
    try:
        out = run(a.seeds, kw, laser=not a.no_laser, reservoirpy=not a.no_reservoirpy, tasks=tasks)
    except ValueError as exc:
        print(f"bench_memory: {exc}", file=sys.stderr)
        return 2
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"# {out['protocol']}; mean ± std over {out['seeds']} seeds; PRC {out['prc_config']}")
    print(f"{'reservoir':22s}" + "".join(f"{t:>20s}" for t in tasks))
    for name, d in out["scores"].items():
        print(f"{name:22s}" + "".join(f"{d[t]['mean']:12.3f} ± {d[t]['std']:5.3f}" for t in tasks))
    print("targets:", ", ".join(f"{k} {'met' if v else 'MISSED'}" for k, v in out["targets_met"].items()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
