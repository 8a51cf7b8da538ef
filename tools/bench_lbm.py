#!/usr/bin/env python
"""Benchmark the flowsim LBM: whole-step MLUPS vs lbmpy's bare kernel.

Measures, in million lattice-cell updates per second, each as the best and
the median of --repeats timings of --steps steps. The measures are timed in
turns (one block of each, then the next round), so that a neighbour's load on
this shared machine hits them alike; the load average is printed with them.

- ``bare_kernel``: lbmpy's plain BGK stream-collide sweep (no LES, no force)
  with two arrays, the configuration the project's reference speed table
  quotes; ``bare_kernel_aa``: the same collision as lbmpy's in-place AA pair
  of steps on one array (the streaming the solver runs by default);
- ``kernel``: flowsim's collision as a step runs it: the BGK + Smagorinsky
  sweep of the whole box (the Smagorinsky rates computed and stored on one
  sweep in ``SGS_EVERY``, loaded on the others) plus, where the force is
  limited to boxes (the rotor disks, see ``LBMSolver.limit_force_to``), the
  forced sweep of those boxes;
- ``kernel_forced_whole_box``: the BGK + Smagorinsky + Guo-force sweep of the
  whole box (what a solver with a force everywhere runs);
- ``boundaries``: bounce-back walls, pressure outlets / moving lid (their
  velocity refreshed on one step in ``OUTLET_VELOCITY_EVERY``, as a step
  does) and the momentum exchange on the registered bodies (rate = cells /
  its time);
- ``disks`` (D3Q19): four BEM actuator disks sampling the inflow and writing
  their force;
- ``whole_step``: all of it, as ``HoverRig.step`` / ``LBMSolver.step`` runs it;
  ``whole_step_pull``: the same with the two-array pull scheme
  (``LBMSolver(streaming="pull")``), side by side;
- ``boundaries_in_step_ms`` (D3Q19): the whole step's median less the
  kernel's and the disks', what the boundaries cost within a step (more than
  timed alone, where they find their cache lines warm).

D3Q19 float32 on a 96^3 box (a P600 hovering 0.19 m over a floor, open sides
and top, at 0.04 m cells); D2Q9 float32 on 512^2 (the lid-driven cavity).

The roofline is measured here too (``roofline_here``): a parallel copy gives
the memory bandwidth, counting the write-allocate, and a sweep moves
3 arrays' worth of populations per cell with two arrays (read, write-allocate,
write) and 2 with AA (read and write back the same lines). The reference's
table (``roofline_mlups``, ``lbmpy_reference_mlups``) is from an AVX-512
machine.

    python tools/bench_lbm.py [--json] [--n3 96] [--n2 512] [--steps 20] [--repeats 5]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np


from flowsim.lbm.kernels import cpu_vector_isa, empty_field, stream_collide_kernel
from flowsim.lbm.solver import LBMSolver

ROOFLINE = {"D2Q9": 370.0, "D3Q19": 175.0}  # MLUPS, aero-and-lbm.md (2 threads, f32)
LBMPY_REFERENCE = {"D2Q9": 651.0, "D3Q19": 167.0}


def _timed(fns: dict, cells: int, steps: int, repeats: int) -> dict:
    """MLUPS of each callable: best and median of ``repeats`` blocks of
    ``steps`` calls, the callables taking turns block by block."""
    for fn in fns.values():
        fn()  # warm up (and compile), both parities of an AA pair
        fn()
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for k, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(steps):
                fn()
            times[k].append((time.perf_counter() - t0) / steps)
    out = {}
    for k, t in times.items():
        t = np.array(t)
        out[k] = {"best": cells / t.min() / 1e6, "median": cells / float(np.median(t)) / 1e6,
                  "best_ms": 1e3 * t.min(), "median_ms": 1e3 * float(np.median(t))}
    return out


def _bare(stencil: str, shape, streaming: str = "pull"):
    q = 9 if stencil == "D2Q9" else 19
    pshape = tuple(n + 2 for n in shape)
    _, a = empty_field(pshape, q, np.float32)
    om = np.float32(1.8)
    if streaming == "pull":
        build = stream_collide_kernel(stencil, "float32", force=False, smagorinsky=False)
        _, b = empty_field(pshape, q, np.float32)
        calls = [(build.fn, dict(src=a, dst=b, omega=om)), (build.fn, dict(src=b, dst=a, omega=om))]
    else:
        calls = [(stream_collide_kernel(stencil, "float32", force=False, smagorinsky=False,
                                        streaming=k).fn, dict(f=a, omega=om)) for k in ("aa-local", "aa-push")]
    state = [0]

    def one():
        fn, kw = calls[state[0]]
        fn(**kw)
        state[0] ^= 1

    return one


def _solver_fns(sim) -> dict:
    # the sweeps alone, without the boundaries; with AA streaming they take
    # turns, push and local, as in a run (two arrays: always buffer 0 -> 1)
    def kernel():
        sim.collide_stream()
        if sim._aa:
            sim._parity ^= 1

    def forced_whole_box():
        sim._whole_box_kernel("compute", sim._parity).fn(**sim._kw["compute"][sim._parity])
        if sim._aa:
            sim._parity ^= 1

    return {
        "kernel": kernel,
        "kernel_forced_whole_box": forced_whole_box,
        "boundaries": sim._apply_boundaries,
    }


def bench_d3q19(n: int, steps: int, repeats: int) -> dict:
    from flowsim.lbm.hover import build_hover
    from flowsim.lbm.units import LatticeUnits
    from flightcore.scenes import get_scene

    dx = 0.04
    half = n * dx / 2
    rigs = [build_hover(get_scene("ground"), (0.0, 0.0, 0.19 - 0.06), units=LatticeUnits(dx_m=dx),
                        half_width_m=half, above_m=n * dx - 0.19, streaming=s) for s in ("aa", "pull")]
    rig, rig_pull = rigs
    shape = rig.box.shape
    sim = rig.sim
    for r in rigs:
        r.step(20)  # some flow, so the LES closure does real work
    fns = {"bare_kernel": _bare("D3Q19", shape), "bare_kernel_aa": _bare("D3Q19", shape, "aa"),
           **_solver_fns(sim), "disks": rig.disks.step_forces, "whole_step": lambda: rig.step(1),
           "whole_step_pull": lambda: rig_pull.step(1)}
    res = {"shape": list(shape), **_timed(fns, int(np.prod(shape)), steps, repeats),
           "faces": rig.info["faces"], "force_boxes": len(sim.force_boxes or [])}
    # what the boundaries cost within a step, where the lines they touch are
    # cold after the sweep: the whole step less the kernel and the disks
    res["boundaries_in_step_ms"] = (res["whole_step"]["median_ms"] - res["kernel"]["median_ms"]
                                    - res["disks"]["median_ms"])
    return res


def bench_d2q9(n: int, steps: int, repeats: int) -> dict:
    sims = [LBMSolver((n, n), 0.02, moving_walls={"y+": (0.1, 0.0)}, streaming=s) for s in ("aa", "pull")]
    for s in sims:
        s.limit_force_to([])  # the cavity has no body force (as cases2d.cavity runs it)
        s.step(20)
    sim, pull = sims
    fns = {"bare_kernel": _bare("D2Q9", (n, n)), "bare_kernel_aa": _bare("D2Q9", (n, n), "aa"),
           **_solver_fns(sim), "whole_step": lambda: sim.step(1), "whole_step_pull": lambda: pull.step(1)}
    return {"shape": [n, n], **_timed(fns, n * n, steps, repeats)}


def _roofline_here(repeats: int) -> dict:
    """Copy bandwidth of this machine (numba, all threads; bytes counted with
    the write-allocate: 3 x 4 per float32) and the D3Q19 / D2Q9 f32 rooflines
    it gives for the two-array and the AA sweep."""
    import numba as nb

    @nb.njit(parallel=True, cache=False)
    def copy(a, b):  # pragma: no cover - jitted
        for i in nb.prange(a.size):
            b[i] = a[i]

    n = 32 * 1024 * 1024
    a = np.ones(n, np.float32)
    b = np.zeros(n, np.float32)
    copy(a, b)
    ts = []
    for _ in range(max(3, repeats)):
        t0 = time.perf_counter()
        copy(a, b)
        ts.append(time.perf_counter() - t0)
    gb_s = 12.0 * n / float(np.median(ts)) / 1e9
    out = {"copy_GB_s_with_write_allocate": gb_s}
    for name, q in (("D3Q19", 19), ("D2Q9", 9)):
        out[name] = {"two_arrays": gb_s * 1e9 / (3 * 4 * q) / 1e6, "aa": gb_s * 1e9 / (2 * 4 * q) / 1e6}
    return out


def _load() -> str:
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "?"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--json", action="store_true")
    p.add_argument("--n3", type=int, default=96, help="D3Q19 box side (default 96)")
    p.add_argument("--n2", type=int, default=512, help="D2Q9 box side (default 512)")
    p.add_argument("--steps", type=int, default=20, help="steps per timing (default 20)")
    p.add_argument("--repeats", type=int, default=5, help="timings per measure (default 5)")
    args = p.parse_args(argv)
    if min(args.n3, args.n2) < 16 or args.steps < 1 or args.repeats < 1:
        p.error("--n3/--n2 must be >= 16, --steps and --repeats >= 1")
    t0 = time.perf_counter()
    res = {
        "threads": os.environ.get("OMP_NUM_THREADS", str(os.cpu_count())),
        "omp_wait_policy": os.environ.get("OMP_WAIT_POLICY", "(default)"),
        "steps": args.steps,
        "repeats": args.repeats,
        "load_before": _load(),
        "D3Q19_f32": bench_d3q19(args.n3, args.steps, args.repeats),
        "D2Q9_f32": bench_d2q9(args.n2, args.steps * 5, args.repeats),
        "roofline_here": _roofline_here(args.repeats),
        "load_after": _load(),
        "vector_isa": cpu_vector_isa() or "scalar",
        "roofline_mlups": ROOFLINE,
        "lbmpy_reference_mlups": LBMPY_REFERENCE,
    }
    res["wall_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(res))
    else:
        cols = ("bare_kernel", "bare_kernel_aa", "kernel", "kernel_forced_whole_box", "boundaries", "disks",
                "whole_step", "whole_step_pull")
        names = ("bare lbmpy", "bare lbmpy AA", "flowsim kernel", "forced box", "boundaries", "disks",
                 "whole step", "step, 2 arrays")
        print(f"{'MLUPS best / median':24s}" + "".join(f"{c:>16s}" for c in names))
        for k in ("D3Q19_f32", "D2Q9_f32"):
            r = res[k]
            cells = "x".join(str(v) for v in r["shape"])
            row = "".join(f"{r[c]['best']:>8.0f} /{r[c]['median']:>5.0f} " if c in r else f"{'-':>16s}"
                          for c in cols)
            print(f"{k + ' ' + cells:24s}{row}")
            row = "".join(f"{r[c]['best_ms']:>8.2f} /{r[c]['median_ms']:>5.2f} " if c in r else f"{'':>16s}"
                          for c in cols)
            print(f"{'  ms per step':24s}{row}")
        r = res["D3Q19_f32"]
        print(f"D3Q19 boundaries within a step (whole step - kernel - disks, medians): "
              f"{r['boundaries_in_step_ms']:.2f} ms, timed alone {r['boundaries']['median_ms']:.2f} ms")
        rh = res["roofline_here"]
        print(f"roofline here (copy {rh['copy_GB_s_with_write_allocate']:.1f} GB/s with write-allocate): "
              + ", ".join(f"{k} {rh[k]['two_arrays']:.0f} (2 arrays) / {rh[k]['aa']:.0f} (AA)"
                          for k in ("D3Q19", "D2Q9")) + " MLUPS")
        print(f"reference (AVX-512 machine): roofline {ROOFLINE} MLUPS; best / median of {args.repeats} x {args.steps} steps "
              f"(D2Q9: x {5 * args.steps}); threads {res['threads']}, OMP_WAIT_POLICY "
              f"{res['omp_wait_policy']}; {res['vector_isa']} kernels; "
              f"load {res['load_before']} -> {res['load_after']}; "
              f"{res['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
