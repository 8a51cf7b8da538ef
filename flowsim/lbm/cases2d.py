"""2-D validation cases on D2Q9: lid-driven cavity, Poiseuille, shear wave.

Each case returns a plain dict (JSON-ready) with the measured numbers, the
reference they are compared with, and the run parameters.
"""
from __future__ import annotations

import csv
import math
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np

from .solver import LBMSolver

GHIA_CSV = Path(__file__).with_name("data") / "ghia1982-cavity.csv"
GHIA_CITATION = (
    "Ghia, Ghia & Shin (1982), High-Re solutions for incompressible flow using the "
    "Navier-Stokes equations and a multigrid method, J. Comput. Phys. 48:387-411"
)


def load_ghia() -> dict[str, np.ndarray]:
    """Ghia et al. centreline velocities (over the lid speed), by column name."""
    with open(GHIA_CSV, newline="") as fh:
        rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
    header, data = rows[0], np.array(rows[1:], dtype=float)
    return {name: data[:, k] for k, name in enumerate(header)}


class Progress:
    """Progress lines on stderr, at most one every ``every_s`` seconds."""

    def __init__(self, label: str, enabled: bool = True, every_s: float = 2.0) -> None:
        self.label, self.enabled, self.every_s = label, enabled, every_s
        self.t0 = self._last = time.perf_counter()

    def __call__(self, msg: str, force: bool = False) -> None:
        now = time.perf_counter()
        if self.enabled and (force or now - self._last >= self.every_s):
            self._last = now
            print(f"[{self.label} {now - self.t0:6.1f} s] {msg}", file=sys.stderr, flush=True)


def _centreline(u: np.ndarray, n: int, axis_fixed: int, comp: int) -> np.ndarray:
    """Velocity component ``comp`` along the centreline through the middle of
    axis ``axis_fixed`` (average of the two middle cells for even n)."""
    take = lambda i: u[i, :, comp] if axis_fixed == 0 else u[:, i, comp]  # noqa: E731
    if n % 2:
        return take(n // 2)
    return 0.5 * (take(n // 2 - 1) + take(n // 2))


def cavity(
    re: float = 100.0,
    n: int = 129,
    *,
    u_lid: float = 0.1,
    tol: float = 1e-5,
    max_steps: int | None = None,
    steps: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Lid-driven square cavity at Reynolds number ``re`` on ``n`` x ``n`` cells.

    Walls by halfway bounce-back (so the cavity side is exactly ``n`` cells),
    the lid (``y+``) moving at ``u_lid`` in +x. Runs until the largest change
    of u/u_lid over one lid-transit time (n/u_lid steps) is below ``tol``, or
    exactly ``steps`` steps if given. Deviations from Ghia et al. are taken at
    their points by linear interpolation of the cell-centre profiles (walls
    included), as fractions of the lid speed.

    Re 1000 against Ghia depends on the grid, for a reason in the reference.
    Converged (tol 1e-5), max deviation u / v as fractions of the lid speed:
    129^2 0.0112 / 0.0095, 161^2 0.0078 / 0.0075, 193^2 0.0066 / 0.0079,
    225^2 0.0050 / 0.0100, 257^2 0.0047 / 0.0103 (385^2: v 0.0132 after 40
    transits). u improves with resolution; v worsens past 193^2, at x = 0.96
    on the horizontal centreline, in the right wall's boundary layer. There
    Ghia's 129^2 values are themselves off: the 601^2 solution of Erturk,
    Corke & Gokcol (Int. J. Numer. Meth. Fluids 48:747, 2005) has v = -0.2937
    at x = 0.9609 against Ghia's -0.2767 (0.014-0.019 apart at x =
    0.9453-0.9688); this solver gives -0.2870 on 257^2 and -0.2895 on 385^2,
    converging on Erturk's, so a more accurate run deviates more from Ghia at
    those points. Ruled out as causes: float32 round-off (float64 gives the
    same to 1e-7), the Mach number (lid 0.05 instead of 0.1: the same to
    5e-5), an unconverged run (257^2: 0.0092 after 40 lid transits, 0.0103
    at 120, the field changing by 1e-4 per 40 transits). ``flowsim validate
    cavity --re 1000`` therefore runs 193^2: of the grids tried, the finest
    within 0.01 of Ghia in both components (225^2 misses v by 3e-5); the
    solver was not changed to get there. (The two corner links of
    the lid carry the lid velocity; with them at rest the deviation on 257^2
    is 0.0164.)
    """
    if re <= 0 or n < 8:
        raise ValueError(f"need re > 0 and n >= 8 (got re={re}, n={n})")
    key = {100.0: "re100", 1000.0: "re1000"}.get(float(re))
    nu = u_lid * n / re
    if 3 * nu + 0.5 < 0.505:
        raise ValueError(
            f"Re {re} on {n} cells gives tau = {3 * nu + 0.5:.4f}; refine the grid "
            "(plain BGK needs tau comfortably above 0.5)"
        )
    sim = LBMSolver((n, n), nu, moving_walls={"y+": (u_lid, 0.0)})
    sim.limit_force_to([])  # no body force: the kernel without the force terms
    transit = max(1, int(round(n / u_lid)))
    chunk = max(100, transit // 4)
    max_steps = max_steps or 400 * transit
    prev = sim.velocity()
    change = math.inf
    t0 = time.perf_counter()
    while True:
        todo = chunk if steps is None else min(chunk, steps - sim.time_step)
        if todo <= 0:
            break
        sim.step(todo)
        u = sim.velocity()
        if not np.isfinite(u).all():
            raise FloatingPointError(f"cavity diverged at step {sim.time_step}")
        change = float(np.abs(u - prev).max() / u_lid) * transit / todo
        prev = u
        if progress:
            progress(f"step {sim.time_step}: change per transit {change:.2e} (tol {tol:g})")
        if steps is None and (change < tol or sim.time_step >= max_steps):
            break
    wall_s = time.perf_counter() - t0
    u = prev
    yc = (np.arange(n) + 0.5) / n
    ends = np.r_[0.0, yc, 1.0]
    u_prof = np.r_[0.0, _centreline(u, n, 0, 0), u_lid] / u_lid  # u(y) at x = 0.5
    v_prof = np.r_[0.0, _centreline(u, n, 1, 1), 0.0] / u_lid  # v(x) at y = 0.5
    out = {
        "case": "cavity",
        "re": float(re),
        "n": n,
        "u_lid_lattice": u_lid,
        "tau": sim.tau,
        "steps": sim.time_step,
        "converged": bool(change < tol),
        "change_per_transit": change,
        "wall_s": wall_s,
        "mlups": n * n * sim.time_step / wall_s / 1e6 if wall_s > 0 else None,
        "reference": GHIA_CITATION,
    }
    if key is not None:
        g = load_ghia()
        du = np.interp(g["y"], ends, u_prof) - g[f"u_{key}"]
        dv = np.interp(g["x"], ends, v_prof) - g[f"v_{key}"]
        out["max_abs_dev_u"] = float(np.abs(du).max())
        out["max_abs_dev_v"] = float(np.abs(dv).max())
        out["target"] = 0.01
        out["passed"] = bool(max(out["max_abs_dev_u"], out["max_abs_dev_v"]) <= 0.01)
    else:
        out["note"] = "Ghia et al. tabulate Re 100 and 1000 only: no deviation computed"
    return out


def poiseuille(n: int = 32, *, tau: float = 0.8, u_max: float = 0.05, steps: int | None = None) -> dict:
    """Body-force driven plane channel of ``n`` cells between halfway walls.

    Compared with u(y) = G y (H - y) / (2 nu), H = n, y from the wall; the
    error is max |u - u_exact| / u_max at the cell centres after ``steps``
    (default: 8 viscous times H^2/nu).
    """
    if n < 4 or tau <= 0.5:
        raise ValueError(f"need n >= 4 and tau > 0.5 (got n={n}, tau={tau})")
    nu = (tau - 0.5) / 3.0
    g = 8.0 * nu * u_max / n**2
    sim = LBMSolver((4, n), nu, boundaries={"x-": "periodic", "x+": "periodic"})
    sim.force[..., 0] = g
    steps = steps or int(8 * n * n / nu)
    sim.step(steps)
    y = np.arange(n) + 0.5
    exact = g * y * (n - y) / (2.0 * nu)
    u = sim.velocity()[:, :, 0].mean(axis=0)
    err = np.abs(u - exact).max() / u_max
    return {
        "case": "poiseuille",
        "n": n,
        "tau": tau,
        "steps": steps,
        "u_max_lattice": u_max,
        "max_rel_error": float(err),
        "l2_rel_error": float(np.sqrt(((u - exact) ** 2).sum() / (exact**2).sum())),
        "reference": "plane Poiseuille u = G y (H - y) / (2 nu)",
    }


def shear_wave(n: int = 64, *, nu: float = 0.02, u0: float = 0.01, smagorinsky: float = 0.0,
               steps: int | None = None) -> dict:
    """Decay of u_x = u0 sin(k y) on a periodic n x n box vs exp(-nu k^2 t).

    Returns the viscosity fitted from the decay and its relative error."""
    k = 2.0 * math.pi / n
    sim = LBMSolver((n, n), nu, boundaries={f: "periodic" for f in ("x-", "x+", "y-", "y+")},
                    smagorinsky=smagorinsky)
    sim.limit_force_to([])
    y = np.arange(n) + 0.5
    u = np.zeros((n, n, 2))
    u[:, :, 0] = u0 * np.sin(k * y)[None, :]
    sim.set_equilibrium(1.0, u)
    steps = steps or max(10, int(round(0.5 / (nu * k * k))))  # to exp(-0.5)
    basis = np.sin(k * y)
    amp = lambda: float((sim.velocity()[:, :, 0].mean(axis=0) * basis).sum() / (basis @ basis))  # noqa: E731
    sim.step(10)  # let the non-equilibrium part settle
    a0, t0 = amp(), sim.time_step
    sim.step(steps)
    a1 = amp()
    nu_fit = math.log(a0 / a1) / (k * k * (sim.time_step - t0))
    return {
        "case": "shear-wave",
        "n": n,
        "nu": nu,
        "nu_fit": nu_fit,
        "rel_error_nu": abs(nu_fit - nu) / nu,
        "steps": sim.time_step,
        "reference": "u(t) = u0 exp(-nu k^2 t)",
    }
