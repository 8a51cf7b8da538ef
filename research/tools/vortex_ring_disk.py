#!/usr/bin/env python
"""One rotor disk over a floor in an inviscid free-vortex-ring wake: a check on the LBM's single disk.

``research/tools/lbm_single_disk.py`` finds one blade-element actuator disk over a
floor short of Cheeseman-Bennett at z/R = 2 and 4. This tool computes the
same disk with no lattice at all: the axisymmetric, inviscid wake of a
uniformly loaded actuator disk as vortex rings (Leishman, Principles of
Helicopter Aerodynamics, ch. 10, on free-vortex wakes; Saffman, Vortex
Dynamics, ch. 10, for a ring's velocity field), and the floor as the rings'
mirror images, which make the floor's normal velocity vanish.

Every time step the disk sheds one ring at its edge (r = R, in the rotor
plane) whose circulation is the pressure jump over the air's density times
the step, -(T / A) / rho dt: a uniformly loaded disk sheds all its
vorticity at its edge at that rate, the jump in total head across the wake's
boundary. Every ring then moves with the velocity all rings and their
images induce at it (explicit midpoint rule; the ring's own, from the
smoothed kernel below, moves it too). The disk's inflow is the area mean of
the downward velocity over the disk; it passes through the same 5 ms lag as
the lattice's disks, and the same blade (:class:`flowsim.lbm.rotor.BladeElementRotor`)
turns it into thrust at the hover rotor speed, so that the ratios are at
equal rotor speed as the lattice's are. Rings that leave (``--wake-depth``
radii below the disk in free air, ``--wall-jet-radius`` radii out along
the floor) are dropped.

A ring of radius a at height z0 with circulation G induces at (r, z),
x = z - z0, A = (r + a)^2 + x^2 + d^2, B = (r - a)^2 + x^2 + d^2,
m = 4 r a / A and K, E the complete elliptic integrals of parameter m:

    u_z = G / (2 pi sqrt(A)) [K + (a^2 - r^2 - x^2 - d^2) / B E]
    u_r = G x / (2 pi r sqrt(A)) [-K + (a^2 + r^2 + x^2 + d^2) / B E]

with d = 0 the classical field of a line ring (u_z = G / 2a at its centre);
d, the core (``--core``, in radii), smooths it where a ring passes close to
another or to the disk. The answer depends on it: with the default 0.05 R
the free-air inflow is within 1 % of momentum theory, with 0.2 R 12 %
under it. The model has no viscosity: no wall-jet boundary layer, no
mixing, no ring breaking up.

Printed per height: the thrust ratio beside Cheeseman-Bennett at equal power
and at equal speed, the inflow ratio, and the inflow ratios inside 0.7 R
and on the edge ring from 0.7 R to R (``inner_inflow_ratio``,
``edge_inflow_ratio``), which ``research/tools/lbm_single_disk.py`` reports too
(``w_down_inner_m_s``, ``w_down_edge_m_s``); and ``wake_radius_r``, the
mean radius (in R) of the rings between 0.25 R and 0.5 R under the disk
over the window: how far the wake has contracted just under it.

    python research/tools/vortex_ring_disk.py [--z-over-r 1 2 4] [--core 0.05] [--dt 0.001] [--time-s 1.0]
        [--average-s 0.4] [--wake-depth 30] [--wall-jet-radius 8] [--json] [--out FILE] [--quiet]
"""
from __future__ import annotations

import argparse
import datetime
import importlib.util
import os
import sys
import time

import numpy as np
from scipy.special import ellipe, ellipk


def _sibling(name: str):
    """A study tool beside this one, loaded from its file (research/tools is no package)."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), f"{name}.py")
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


run_and_report = _sibling("lbm_single_disk").run_and_report  # reported as the lattice's disk is


N_SAMPLES = 40  # points over the disk, at the midpoints of equal-area rings


def ring_velocity(r, z, a, z0, gamma, core):
    """Velocity (u_r, u_z) at the points (r, z) (arrays of the same shape, m)
    induced by the rings (a, z0, gamma) (radius m, height m, circulation
    m^2/s; gamma > 0 blows up through the ring), summed over the rings; core
    ``core`` m."""
    r = np.asarray(r, dtype=float)[:, None]
    z = np.asarray(z, dtype=float)[:, None]
    a, z0, gamma = (np.asarray(v, dtype=float)[None, :] for v in (a, z0, gamma))
    x = z - z0
    d2 = core * core
    big = (r + a) ** 2 + x * x + d2
    small = (a - r) ** 2 + x * x + d2
    m = np.clip(4.0 * r * a / big, 0.0, 1.0 - 1e-12)
    k, e = ellipk(m), ellipe(m)
    root = np.sqrt(big)
    u_z = gamma / (2.0 * np.pi * root) * (k + (a * a - r * r - x * x - d2) / small * e)
    on_axis = r < 1e-9
    u_r = np.where(on_axis, 0.0,
                   gamma * x / (2.0 * np.pi * np.where(on_axis, 1.0, r) * root)
                   * (-k + (a * a + r * r + x * x + d2) / small * e))
    return u_r.sum(axis=1), u_z.sum(axis=1)


def _field(r, z, rings, floor_z):
    """Velocity at (r, z) from the rings and, over a floor at ``floor_z``, their images."""
    a, z0, gamma, core = rings
    u_r, u_z = ring_velocity(r, z, a, z0, gamma, core)
    if floor_z is not None:
        ir, iz = ring_velocity(r, z, a, 2.0 * floor_z - z0, -gamma, core)
        u_r, u_z = u_r + ir, u_z + iz
    return u_r, u_z


def hover(z_over_r, *, core_over_r: float, dt_s: float, t_s: float, average_s: float, wake_depth_r: float,
          wall_jet_radius_r: float) -> dict:
    """The disk at the hover rotor speed, ``z_over_r`` radii over a floor (None: free air)."""
    from flowsim.lbm.rotor import INFLOW_LAG_S, BladeElementRotor
    from flowsim.vehicle.params import RHO_AIR_KG_M3

    blade = BladeElementRotor()
    r_m, omega = blade.radius_m, blade.omega_hover_rad_s
    area = np.pi * r_m * r_m
    core = core_over_r * r_m
    edges = np.sqrt(np.linspace(0.0, 1.0, N_SAMPLES + 1)) * r_m
    r_s = 0.5 * (edges[1:] + edges[:-1])
    z_s = np.zeros_like(r_s)
    inner = r_s < 0.7 * r_m
    floor_z = None if z_over_r is None else -z_over_r * r_m
    a, z0, gamma = np.zeros(0), np.zeros(0), np.zeros(0)
    inflow = 0.0
    thrust = blade.thrust_N(omega, 0.0)
    n_total = max(1, int(round(t_s / dt_s)))
    n_avg = min(n_total, max(1, int(round(average_s / dt_s))))
    sums = {"thrust": 0.0, "inflow": 0.0}
    profile = np.zeros_like(r_s)
    wake_r, wake_n = 0.0, 0  # the rings' radius from 0.25 R to 0.5 R under the disk, over the window
    t0 = time.perf_counter()
    for k in range(n_total):
        a, z0 = np.r_[a, r_m], np.r_[z0, 0.0]
        gamma = np.r_[gamma, -(thrust / area) / RHO_AIR_KG_M3 * dt_s]
        rings = (a, z0, gamma, core)
        _, w = _field(r_s, z_s, rings, floor_z)
        inflow += min(1.0, dt_s / INFLOW_LAG_S) * (-w.mean() - inflow)
        thrust = blade.thrust_N(omega, inflow)
        if k >= n_total - n_avg:
            sums["thrust"] += thrust
            sums["inflow"] += inflow
            profile -= w
            near = (z0 < -0.25 * r_m) & (z0 > -0.5 * r_m)
            wake_r, wake_n = wake_r + a[near].sum(), wake_n + int(near.sum())
        u_r, u_z = _field(a, z0, rings, floor_z)
        mid = (a + 0.5 * dt_s * u_r, z0 + 0.5 * dt_s * u_z, gamma, core)
        u_r, u_z = _field(mid[0], mid[1], mid, floor_z)
        a, z0 = np.maximum(a + dt_s * u_r, 1e-3 * r_m), z0 + dt_s * u_z
        if floor_z is None:
            keep = z0 > -wake_depth_r * r_m
        else:
            z0 = np.maximum(z0, floor_z + core)  # a step may carry a ring into the floor: hold it a core above
            keep = a < wall_jet_radius_r * r_m
        a, z0, gamma = a[keep], z0[keep], gamma[keep]
        if not (np.isfinite(a).all() and np.isfinite(z0).all() and np.isfinite(thrust)):
            raise FloatingPointError(f"the wake diverged (z/R {z_over_r}, core {core_over_r} R, dt {dt_s} s)")
    profile /= n_avg
    return {"rotor_thrust_N": sums["thrust"] / n_avg, "inflow_m_s": sums["inflow"] / n_avg,
            "inflow_inner_m_s": float(profile[inner].mean()), "inflow_edge_m_s": float(profile[~inner].mean()),
            "wake_radius_r": wake_r / wake_n / r_m if wake_n else float("nan"),
            "rings": int(len(a)), "wall_s": round(time.perf_counter() - t0, 1)}


def study(z_over_r, progress=print, **cfg) -> dict:
    from flowsim.lbm import references
    from flowsim.lbm.rotor import BladeElementRotor

    blade = BladeElementRotor()
    free = hover(None, **cfg)
    progress(f"free air: thrust {free['rotor_thrust_N']:.3f} N, inflow {free['inflow_m_s']:.3f} m/s, "
             f"{free['rings']} rings ({free['wall_s']:.0f} s)")
    rows = []
    for zr in z_over_r:
        row = hover(zr, **cfg)
        row["z_over_r"] = zr
        row["thrust_ratio"] = row["rotor_thrust_N"] / free["rotor_thrust_N"]
        row["inflow_ratio"] = row["inflow_m_s"] / free["inflow_m_s"]
        row["inner_inflow_ratio"] = row["inflow_inner_m_s"] / free["inflow_inner_m_s"]
        row["edge_inflow_ratio"] = row["inflow_edge_m_s"] / free["inflow_edge_m_s"]
        rows.append(row)
        progress(f"z/R {zr:g}: thrust {row['rotor_thrust_N']:.3f} N, inflow {row['inflow_m_s']:.3f} m/s, "
                 f"{row['rings']} rings ({row['wall_s']:.0f} s)")
    z_m = np.asarray(z_over_r, dtype=float) * blade.radius_m
    return {
        "what": "one uniformly loaded BEM actuator disk at the hover rotor speed, inviscid free-vortex-ring wake, "
                "the floor as mirror images (research/tools/vortex_ring_disk.py)",
        "settings": dict(cfg), "radius_m": blade.radius_m, "free_air": free, "rows": rows,
        "z_over_r": list(z_over_r), "thrust_ratio": [r["thrust_ratio"] for r in rows],
        "inflow_ratio": [r["inflow_ratio"] for r in rows],
        "inner_inflow_ratio": [r["inner_inflow_ratio"] for r in rows],
        "edge_inflow_ratio": [r["edge_inflow_ratio"] for r in rows],
        "cheeseman_bennett_equal_power": references.cheeseman_bennett(z_m).tolist(),
        "cheeseman_bennett_equal_speed": references.cheeseman_bennett_equal_speed(
            z_m, lambda v: blade.thrust_N(blade.omega_hover_rad_s, v)).tolist(),
        "momentum_inflow_m_s": float(references.induced_velocity_m_s(free["rotor_thrust_N"], blade.radius_m)),
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--z-over-r", type=float, nargs="+", default=[1.0, 2.0, 4.0], metavar="Z",
                    help="floor distances in rotor radii (default 1 2 4)")
    ap.add_argument("--core", type=float, default=0.05, help="ring core, in rotor radii (default 0.05)")
    ap.add_argument("--dt", type=float, default=1e-3, help="time step, s: one ring shed per step (default 0.001)")
    ap.add_argument("--time-s", type=float, default=1.0, help="time per hover, s (default 1.0)")
    ap.add_argument("--average-s", type=float, default=0.4, help="averaging window at the end, s (default 0.4)")
    ap.add_argument("--wake-depth", type=float, default=30.0,
                    help="free air: rings deeper than this many radii are dropped (default 30)")
    ap.add_argument("--wall-jet-radius", type=float, default=8.0,
                    help="over a floor: rings further out than this many radii are dropped (default 8)")
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quiet", action="store_true", help="no progress on stderr")
    ap.add_argument("--out", default=None, help="also write the JSON to this file")
    args = ap.parse_args(argv)
    if not (0 < args.core <= 0.5):
        ap.error("--core must lie in (0, 0.5] radii")
    if not (0 < args.dt <= 0.01 and 0 < args.average_s <= args.time_s):
        ap.error("need 0 < --dt <= 0.01 and 0 < --average-s <= --time-s")
    if not all(z >= 2 * args.core for z in args.z_over_r):
        ap.error("--z-over-r: each floor must lie at least two ring cores below the disk")
    if not (args.wake_depth >= 5 and args.wall_jet_radius >= 2):
        ap.error("need --wake-depth >= 5 and --wall-jet-radius >= 2 radii")
    cfg = dict(core_over_r=args.core, dt_s=args.dt, t_s=args.time_s, average_s=args.average_s,
               wake_depth_r=args.wake_depth, wall_jet_radius_r=args.wall_jet_radius)
    return run_and_report(study, args, cfg, name="vortex_ring_disk", detail=lambda row, res: (
        f": inside 0.7 R x {row['inner_inflow_ratio']:.4f}, edge ring x {row['edge_inflow_ratio']:.4f}; wake radius "
        f"{row['wake_radius_r']:.3f} R 0.25-0.5 R under the disk (free air {res['free_air']['wake_radius_r']:.3f})"))


if __name__ == "__main__":
    sys.exit(main())
