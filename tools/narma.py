#!/usr/bin/env python
"""NARMA10 benchmark: deep PRC (map, laser) vs echo-state networks of the same size.

Train 2000, test 1000 (after a 100-sample washout inside the training part),
NRMSE on the test part, mean ± std over seeds (the seed draws the series and
the reservoir). Every reservoir gets the same ridge readout with alpha chosen
by GCV on the training part. Reservoirs: DeepPRC map 4x50 and 1x200, DeepPRC
laser 4x50, the project's ESN 200 and reservoirpy's ESN 200 (when installed,
same hyper-parameters).

    python -m tools.narma [--seeds 5] [--no-laser] [--json]
"""
from __future__ import annotations

import os

for _v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_v, "1")

import argparse
import json
import sys
import time


import numpy as np

from reservoir import DeepPRC, EchoStateNetwork, Ridge
from reservoir.tasks import narma10, nrmse

N_TRAIN, N_TEST, WASHOUT = 2000, 1000, 100


def score(features: np.ndarray, y: np.ndarray) -> float:
    tr = slice(WASHOUT, N_TRAIN)
    te = slice(N_TRAIN, N_TRAIN + N_TEST)
    rd = Ridge(alpha="gcv").fit(features[tr], y[tr])
    return nrmse(y[te], rd.predict(features[te]))


def reservoirs(seed: int, laser: bool):
    yield "prc_map_4x50", lambda: DeepPRC(n_inputs=1, mode="map", seed=seed)
    yield "prc_map_1x200", lambda: DeepPRC(n_inputs=1, n_layers=1, n_nodes=200, mode="map", seed=seed)
    if laser:
        yield "prc_laser_4x50", lambda: DeepPRC(n_inputs=1, mode="laser", seed=seed)
    yield "esn_200", lambda: EchoStateNetwork(units=200, n_inputs=1, seed=seed)


def run(seeds: int = 5, laser: bool = True) -> dict:
    scores: dict[str, list] = {}
    times: dict[str, list] = {}
    try:
        from reservoir.baselines.reservoirpy_esn import make_reservoirpy_reservoir
    except ImportError:
        make_reservoirpy_reservoir = None
    for seed in range(seeds):
        u, y = narma10(N_TRAIN + N_TEST, seed=seed)
        U = u[:, None]
        for name, make in reservoirs(seed, laser):
            res = make()
            res.fit_scaling(U[:N_TRAIN])
            t0 = time.perf_counter()
            F = res.run(U)
            times.setdefault(name, []).append(time.perf_counter() - t0)
            scores.setdefault(name, []).append(score(F, y))
        if make_reservoirpy_reservoir is not None:
            try:
                rp = make_reservoirpy_reservoir(units=200, n_inputs=1, seed=seed)
                Us = (U - 0.0) / 0.25 - 1.0  # [0, 0.5] -> [-1, 1], as the others
                t0 = time.perf_counter()
                F = rp.run(Us)
                times.setdefault("reservoirpy_esn_200", []).append(time.perf_counter() - t0)
                scores.setdefault("reservoirpy_esn_200", []).append(score(F, y))
            except ImportError:
                pass
    return {
        "task": f"NARMA10, train {N_TRAIN} (washout {WASHOUT}), test {N_TEST}, ridge alpha by GCV",
        "seeds": seeds,
        "nrmse": {k: {"mean": float(np.mean(v)), "std": float(np.std(v)), "all": [float(x) for x in v]}
                  for k, v in scores.items()},
        "run_s_per_3000_steps": {k: float(np.median(v)) for k, v in times.items()},
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--no-laser", action="store_true", help="skip the (slower) laser mode")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    out = run(a.seeds, laser=not a.no_laser)
    if a.json:
        print(json.dumps(out, indent=1))
        return 0
    print(f"# {out['task']}, mean over {out['seeds']} seeds")
    for k, v in out["nrmse"].items():
        print(f"{k:22s} NRMSE {v['mean']:.3f} ± {v['std']:.3f}   ({out['run_s_per_3000_steps'][k]:.3f} s per run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
