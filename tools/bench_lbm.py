#!/usr/bin/env python
"""Benchmark the flowsim LBM: whole-step MLUPS vs lbmpy's bare kernel.

Measures, in million lattice-cell updates per second (best of --repeats,
because the machine is shared):

- ``bare_kernel``: lbmpy's plain BGK stream-collide sweep (no LES, no force),
  the configuration the project's reference speed table quotes;
- ``kernel``: flowsim's kernel (BGK + Smagorinsky + Guo force field);
- ``whole_step``: flowsim's whole step: boundaries (bounce-back walls,
  pressure outlets / moving lid), momentum exchange, the kernel and, for
  D3Q19, four BEM actuator disks sampling the flow and writing the force.

D3Q19 float32 on a 96^3 box (a P600 hovering 0.19 m over a floor, open sides
and top, at 0.04 m cells); D2Q9 float32 on 512^2 (the lid-driven cavity).

    python tools/bench_lbm.py [--json] [--n3 96] [--n2 512] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from flowsim.lbm.kernels import empty_field, stream_collide_kernel  # noqa: E402
from flowsim.lbm.solver import LBMSolver  # noqa: E402

ROOFLINE = {"D2Q9": 370.0, "D3Q19": 175.0}  # MLUPS, aero-and-lbm.md (2 threads, f32)
LBMPY_REFERENCE = {"D2Q9": 651.0, "D3Q19": 167.0}


def _best(fn, cells: int, steps: int, repeats: int) -> float:
    fn()  # warm up
    best = 0.0
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            fn()
        dt = time.perf_counter() - t0
        best = max(best, cells * steps / dt / 1e6)
    return best


def bare_kernel(stencil: str, shape, steps, repeats) -> float:
    build = stream_collide_kernel(stencil, "float32", force=False, smagorinsky=False)
    q = 9 if stencil == "D2Q9" else 19
    pshape = tuple(n + 2 for n in shape)
    _, a = empty_field(pshape, q, np.float32)
    _, b = empty_field(pshape, q, np.float32)
    kw = [dict(src=a, dst=b, omega=np.float32(1.8)), dict(src=b, dst=a, omega=np.float32(1.8))]
    state = [0]

    def one():
        build.fn(**kw[state[0]])
        state[0] ^= 1

    return _best(one, int(np.prod(shape)), steps, repeats)


def bench_d3q19(n: int, steps: int, repeats: int) -> dict:
    from flowsim.lbm.hover import build_hover
    from flowsim.lbm.units import LatticeUnits
    from flowsim.scenes import get_scene

    dx = 0.04
    half = n * dx / 2
    rig = build_hover(get_scene("ground"), (0.0, 0.0, 0.19 - 0.06), units=LatticeUnits(dx_m=dx),
                      half_width_m=half, above_m=n * dx - 0.19)
    shape = rig.box.shape
    cells = int(np.prod(shape))
    sim = rig.sim
    rig.step(20)  # some flow, so the LES closure does real work
    out = {
        "shape": list(shape),
        "bare_kernel": bare_kernel("D3Q19", shape, steps, repeats),
        "kernel": _best(lambda: sim.build.fn(**sim._kw[sim._cur]), cells, steps, repeats),
        "boundaries_only": _best(sim._apply_boundaries, cells, steps, repeats),
        "whole_step": _best(lambda: rig.step(1), cells, steps, repeats),
        "faces": rig.info["faces"],
    }
    return out


def bench_d2q9(n: int, steps: int, repeats: int) -> dict:
    sim = LBMSolver((n, n), 0.02, moving_walls={"y+": (0.1, 0.0)})
    cells = n * n
    sim.step(20)
    return {
        "shape": [n, n],
        "bare_kernel": bare_kernel("D2Q9", (n, n), steps, repeats),
        "kernel": _best(lambda: sim.build.fn(**sim._kw[sim._cur]), cells, steps, repeats),
        "whole_step": _best(lambda: sim.step(1), cells, steps, repeats),
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--n3", type=int, default=96, help="D3Q19 box side (default 96)")
    p.add_argument("--n2", type=int, default=512, help="D2Q9 box side (default 512)")
    p.add_argument("--steps", type=int, default=20, help="steps per timing (default 20)")
    p.add_argument("--repeats", type=int, default=3, help="timings, best kept (default 3)")
    args = p.parse_args(argv)
    if min(args.n3, args.n2) < 16 or args.steps < 1 or args.repeats < 1:
        p.error("--n3/--n2 must be >= 16, --steps and --repeats >= 1")
    t0 = time.perf_counter()
    res = {
        "threads": os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())),
        "D3Q19_f32": bench_d3q19(args.n3, args.steps, args.repeats),
        "D2Q9_f32": bench_d2q9(args.n2, args.steps * 5, args.repeats),
        "roofline_mlups": ROOFLINE,
        "lbmpy_reference_mlups": LBMPY_REFERENCE,
    }
    res["wall_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(res))
    else:
        for k in ("D3Q19_f32", "D2Q9_f32"):
            r = res[k]
            roof = ROOFLINE[k.split("_")[0]]
            print(f"{k} {r['shape']}: bare lbmpy kernel {r['bare_kernel']:.0f}, flowsim kernel "
                  f"{r['kernel']:.0f}, whole step {r['whole_step']:.0f} MLUPS (roofline {roof:.0f})")
        print(f"(best of {args.repeats}; threads {res['threads']}; {res['wall_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
