"""Derive the reduced residual model from LBM runs (issue 4, item 4).

    python -m flowsim.lbm.derive --out flowsim/lbm/data/reduced-residual.npz [--quick]

Runs, on lattice boxes built as the live coupling's (:mod:`.coupling`:
floors, roofs and a box culvert's side walls on the box faces, as wall
functions) but larger, 2.0 m either side of the vehicle and 1.6 m above and
2.4 m below the rotor plane where no surface is nearer (:data:`FULL`; before
2026-12-18 1.0 / 0.8 / 1.2 m, the live coupling's default, in which the
free-air hover drew less inflow and every residual near a floor or roof came
out 0.2-0.8 N lower: ``research/tools/lbm_domain.py``, ``research/lbm/domain-study.json``):

1. a free-air hover (no surface within the box): the lattice's free-air lift
   ``kappa`` (rotors + airframe download, per commanded newton);
2. the **static map**: a hovering P600 (four BEM disks at the hover rotor
   speed, airframe block) at every node of a grid of inverse clearances
   ``(R/h, R/c, R/w)``: a floor h below the rotor plane, a roof c above it,
   two side walls (a box culvert, vehicle centred) w from the hubs. Each
   run's lift averaged over the end of the run gives ``eta`` (lift over the
   free-air lift), its 100 Hz fluctuations give ``sigma`` (per axis);
3. the **lateral force**: the same hover beside a single side wall (on the
   +y side, the near hubs w from it, over each floor node): the airframe's
   force towards the wall, per rotor and commanded newton, fitted as a
   coefficient of each rotor's own wall clearance (:func:`fit_lateral`);
4. the **dynamic response**: at the floor nodes (roof and walls absent) the
   settled flow gets a 20 % step in commanded thrust; the 100 Hz residual
   after the step is fitted with ``a + g dT exp(-(k+1) dt / tau)``;
5. the **unsteady part**: pooled lag-one autocorrelation of the mean-removed
   100 Hz fluctuations of all static runs -> OU time constant ``tau_u``;
6. **held-out runs** (nodes not on the grid, and a thrust step at a height
   not on the dynamic grid): the reduced model's prediction against the LBM,
   as NRMSE (RMS error / RMS of the LBM residual) and the mean error.

``--check-envelope`` hovers the LBM where the grid has no node (off centre
in the confined scene's culvert, under its roof, at 0.8 and 1.25 x hover
thrust) and compares the vertical residual and the force across the duct
with the model's; with ``--lbm-from JSON`` it takes the hovers from an
earlier check's output instead (:func:`rescore_envelope`).
``--check-flight`` flies a descent with the live coupling (the box
following the vehicle) against an existing file's model;
``--identify-flight`` identifies the model's flight terms (the static map's
lag behind a height change, a climb-rate gain) from such a descent, scores
them on a held-out climb and writes them into the file.

It writes an ``.npz`` (no pickles) with the tables, their provenance (grid,
dx, dt, run times, git commit, date, cases, runtime) and the held-out
comparison, and prints the comparison. ``--quick`` runs a small, coarse
sweep (0.08 m) for tests and trials; the shipped file is the default sweep.
``--cache DIR`` keeps each finished LBM run in DIR (:mod:`.runcache`), so
that a long derivation (settled flow, a finer lattice: hours) that is
stopped resumes where it was; the provenance counts the runs read back.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from flightcore.scenes import Duct, Scene
from flowsim.vehicle.params import P600
from . import set_threads
from .coupling import _Domain, file_kappa, omega_for_thrust
from .hover import AIRFRAME_WALL, SMAGORINSKY_C
from .reduced import FORMAT_VERSION, ReducedLBMResidual, ReducedModelFileError, derivation_box
from .runcache import RunCache
from .rotor import DEFAULT_INFLOW, BladeElementRotor
from .units import LatticeUnits

R_M = float(P600["rotor_radius_m"])
ROTOR_DZ_M = float(P600["rotor_pos_body_m"][0, 2])
HUB_Y_M = float(abs(P600["rotor_pos_body_m"][0, 1]))
TICK_S = 0.01

FULL = dict(dx_m=0.04, r_over_h=(0.0, 0.25, 0.5, 1.0), r_over_c=(0.0, 0.25, 0.5, 1.0), r_over_w=(0.0, 0.25, 0.5),
            lat_r_over_w=(0.0, 0.25, 0.5, 1.0),
            t_s=0.22, average_s=0.10, step_s=0.12, step_frac=0.2, half_width_m=2.0, above_m=1.6, below_m=2.4,
            heldout_static=((1.5, None, None), (3.0, None, None), (1.5, 1.5, None)),
            heldout_step_h=1.5)
QUICK = dict(FULL, dx_m=0.08, r_over_h=(0.0, 0.5, 1.0), r_over_c=(0.0, 1.0), r_over_w=(0.0,), lat_r_over_w=(0.0, 0.5),
             half_width_m=1.0, above_m=0.8, below_m=1.2, t_s=0.14, average_s=0.06, step_s=0.08,
             heldout_static=((1.5, None, None),), heldout_step_h=1.5)


#: half-width of the far-off duct that makes a single side wall (its other wall is out of every box)
_ONE_WALL_HALF_WIDTH_M = 5.0


def node_scene(h_m: float | None, c_m: float | None, w_m: float | None,
               one_wall: bool = False) -> tuple[Scene, np.ndarray]:
    """Scene and centre of mass for a level hover with rotor-plane clearances
    h (floor), c (roof), w (hub to side wall; two walls, vehicle centred, or
    with ``one_wall`` a single wall on the +y side, w from the near hubs)."""
    z_rot = h_m if h_m is not None else 10.0
    duct = None
    if w_m is not None and one_wall:
        duct = Duct("box", y_c_m=HUB_Y_M + w_m - _ONE_WALL_HALF_WIDTH_M, z_c_m=z_rot,
                    half_width_m=_ONE_WALL_HALF_WIDTH_M, half_height_m=100.0)
    elif w_m is not None:
        duct = Duct("box", y_c_m=0.0, z_c_m=z_rot, half_width_m=HUB_Y_M + w_m, half_height_m=100.0)
    scene = Scene("lbm-node", f"h={h_m} c={c_m} w={w_m}", ground_z_m=0.0 if h_m is not None else None,
                  ceiling_z_m=(z_rot + c_m) if c_m is not None else None, duct=duct, z_min_m=0.0, z_max_m=20.0)
    return scene, np.array([0.0, 0.0, z_rot - ROTOR_DZ_M])


class Run:
    """One hover on a coupling-style lattice box, sampled per 10 ms tick."""

    def __init__(self, scene: Scene, com: np.ndarray, cfg: dict, units: LatticeUnits,
                 blade: BladeElementRotor):
        self.hubs = com + P600["rotor_pos_body_m"]
        self.dom = _Domain(scene, com, self.hubs, units, cfg["half_width_m"], cfg["above_m"], cfg["below_m"],
                           True, blade, SMAGORINSKY_C)
        self.units, self.blade = units, blade
        self.n_tick = max(1, int(round(TICK_S / units.dt_s)))
        self.T_cmd = np.full(4, blade.thrust_hover_N)
        self.set_thrust(self.T_cmd)

    def set_thrust(self, T: np.ndarray) -> None:
        self.T_cmd = np.asarray(T, dtype=float)
        self.dom.disks.omega[:] = omega_for_thrust(self.T_cmd, self.blade)

    def ticks(self, n: int) -> np.ndarray:
        """Run n ticks; returns (n, 5): per-tick mean rotor-thrust sum, body x, y, z, lift."""
        d = self.dom
        out = np.zeros((n, 5))
        fu = self.units.force_unit_N
        for k in range(n):
            acc = np.zeros(4)
            for _ in range(self.n_tick):
                d.disks.step_forces()
                d.sim.step(1)
                acc[0] += d.disks.thrust_N.sum()
                acc[1:] += d.sim.body_force["airframe"] * fu
            acc /= self.n_tick
            out[k, :4] = acc
            out[k, 4] = acc[0] + acc[3]
        if not d.sim.is_finite():
            raise FloatingPointError("the LBM flow diverged")
        return out


def box_for(cfg: dict, w_m: float | None) -> dict:
    """``cfg`` with the lattice box widened, where needed, to hold a side wall
    w from the hubs (plus two cells), so that a wall node measures its wall."""
    if w_m is None:
        return cfg
    need = HUB_Y_M + w_m + 2 * cfg["dx_m"]
    return cfg if need <= cfg["half_width_m"] else dict(cfg, half_width_m=need)


def scene_run(scene: Scene, com: np.ndarray, cfg: dict, units: LatticeUnits, blade: BladeElementRotor) -> Run:
    """A :class:`Run` hovering at ``com`` in ``scene``, its box widened
    (:func:`box_for`) to hold the side wall nearest the hubs where one lies
    within 2 m."""
    side = min(scene.clearances(*h)[2] for h in com + P600["rotor_pos_body_m"])
    return Run(scene, com, box_for(cfg, side if side < 2.0 else None), units, blade)


def fit_lateral(x_near: np.ndarray, f_per_hub: np.ndarray, axis: np.ndarray) -> np.ndarray:
    """Per-rotor lateral coefficients ``l`` on ``axis`` (R/w; ``l(0) = 0``) from
    single-wall hovers: the run with its near hubs at ``x_near[k]`` (R/w) felt
    ``f_per_hub[k]`` (lateral force over the hover thrust of one rotor), the
    sum of ``l`` over its rotors, two at ``x_near`` and two at the far hubs'
    ``R / (w + 2 hub_y)``; ``l`` linear between the nodes. Least squares."""
    axis = np.asarray(axis, dtype=float)

    def row(x):
        r = np.zeros(len(axis))
        x = min(max(x, 0.0), axis[-1])
        i = min(int(np.searchsorted(axis, x, side="right")) - 1, len(axis) - 2)
        t = (x - axis[i]) / (axis[i + 1] - axis[i])
        r[i] += 1 - t
        r[i + 1] += t
        return r

    A = np.array([2 * row(x) + 2 * row(R_M / (R_M / x + 2 * HUB_Y_M)) for x in x_near])[:, 1:]
    coef, *_ = np.linalg.lstsq(A, np.asarray(f_per_hub, dtype=float), rcond=None)
    return np.r_[0.0, coef]


def _git_commit() -> str | None:
    try:
        r = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10,
                           cwd=Path(__file__).resolve().parent)
        return r.stdout.strip() or None if r.returncode == 0 else None
    except (OSError, subprocess.SubprocessError):
        return None


def fit_step(r: np.ndarray, dT: float, dt_s: float = TICK_S) -> tuple[float, float, float]:
    """Fit r_k = a + b exp(-(k+1) dt / tau) (least squares, tau on a grid);
    returns (tau_s, gain = b / dT, a)."""
    r = np.asarray(r, dtype=float)
    k = np.arange(len(r)) + 1.0
    best = (math.inf, 0.05, 0.0, float(r[-1]))
    for tau in np.geomspace(0.004, 0.5, 240):
        e = np.exp(-k * dt_s / tau)
        A = np.stack([np.ones_like(e), e], axis=1)
        coef, *_ = np.linalg.lstsq(A, r, rcond=None)
        sse = float(((A @ coef - r) ** 2).sum())
        if sse < best[0]:
            best = (sse, float(tau), float(coef[1]), float(coef[0]))
    _, tau, b, a = best
    return tau, b / dT, a


def nrmse(pred: np.ndarray, ref: np.ndarray) -> float:
    ref = np.asarray(ref, dtype=float)
    return float(np.sqrt(np.mean((np.asarray(pred) - ref) ** 2)) / max(np.sqrt(np.mean(ref ** 2)), 1e-12))


def derive(cfg: dict, progress=print, cache: RunCache | None = None) -> dict:
    """Run the sweep ``cfg`` (:data:`FULL`, :data:`QUICK` or a variant) and
    return the model's tables. With ``cache``, every finished LBM run is kept
    there and one made before with the same settings and code is read back
    instead of run (:mod:`.runcache`)."""
    t_start = time.perf_counter()
    units = LatticeUnits(dx_m=cfg["dx_m"])
    blade = BladeElementRotor()
    n_run = int(round(cfg["t_s"] / TICK_S))
    n_avg = int(round(cfg["average_s"] / TICK_S))
    n_step = int(round(cfg["step_s"] / TICK_S))
    T_h = blade.thrust_hover_N
    cases = []

    def hover(h, c, w, one_wall=False, step=False, pre_ticks=0):
        """Hover n_run ticks at node (h, c, w); with ``step``, then ``pre_ticks``
        more at hover thrust and n_step after a thrust step. Returns the ticks
        (``Run.ticks`` columns): ``series``, and with ``step`` also ``pre`` and
        ``step``."""
        box_cfg = box_for(cfg, w)
        settings = {"dx_m": units.dx_m, "dt_s": units.dt_s, "ticks": n_run, "tick_s": TICK_S,
                    "box": {k: box_cfg[k] for k in ("half_width_m", "above_m", "below_m")},
                    "h_m": h, "c_m": c, "w_m": w, "one_wall": one_wall, "step": step,
                    "pre_ticks": pre_ticks, "step_ticks": n_step if step else 0,
                    "step_frac": cfg["step_frac"] if step else 0.0}
        case = {"h_m": h, "c_m": c, "w_m": w, "one_wall": one_wall}
        got = cache.get(settings) if cache is not None else None
        if got is not None:
            cases.append(dict(case, box=got["box"].tolist(), wall_s=float(got["wall_s"]), cached=True))
            return got
        scene, com = node_scene(h, c, w, one_wall)
        run = Run(scene, com, box_cfg, units, blade)
        t0 = time.perf_counter()
        series = run.ticks(n_run)
        arrays = {"series": series, "box": np.array(run.dom.box.shape)}
        if step:
            arrays["pre"] = run.ticks(pre_ticks)
            run.set_thrust(np.full(4, T_h * (1 + cfg["step_frac"])))
            arrays["step"] = run.ticks(n_step)
        wall_s = round(time.perf_counter() - t0, 2)
        cases.append(dict(case, box=list(run.dom.box.shape), wall_s=wall_s))
        if cache is not None:
            cache.put(settings, dict(arrays, wall_s=np.array(wall_s)))
        return arrays

    def step_fit(s_step, kappa):
        """The 100 Hz residual after the thrust step and its fit (:func:`fit_step`)."""
        T1 = 4 * T_h * (1 + cfg["step_frac"])
        r = s_step[:, 4] / kappa - T1
        tau, g, a = fit_step(r, T1 - 4 * T_h)
        return tau, g, a, r

    # 1. free air
    free = hover(None, None, None)["series"]
    L_free = float(free[-n_avg:, 4].mean())
    kappa = L_free / (4 * T_h)
    progress(f"free air: lift {L_free:.2f} N for {4 * T_h:.2f} N commanded (kappa {kappa:.3f}), "
             f"box {cases[-1]['box']}, {cases[-1]['wall_s']} s")

    ah, ac, aw = (np.array(cfg[k], dtype=float) for k in ("r_over_h", "r_over_c", "r_over_w"))
    shape = (len(ah), len(ac), len(aw))
    eta = np.ones(shape)
    eta_t = np.ones(shape)
    sigma = np.zeros(shape + (3,))
    fluct = []
    T_free = float(free[-n_avg:, 0].mean())
    sigma[0, 0, 0] = free[-n_avg:, 1:4].std(axis=0) / kappa / (4 * T_h)
    fluct.append(free[-n_avg:, 4] - free[-n_avg:, 4].mean())
    dyn_x, dyn_tau, dyn_gain, steps = [], [], [], {}
    inv = lambda s: None if s == 0 else R_M / s  # noqa: E731
    for i, sh in enumerate(ah):
        for j, sc in enumerate(ac):
            for k, sw in enumerate(aw):
                dyn_node = bool(sc == 0 and sw == 0 and sh > 0)  # floor only: also a thrust step
                if not (sh == 0 and sc == 0 and sw == 0):
                    got = hover(inv(sh), inv(sc), inv(sw), step=dyn_node)
                    s = got["series"]
                    eta[i, j, k] = s[-n_avg:, 4].mean() / L_free
                    eta_t[i, j, k] = s[-n_avg:, 0].mean() / T_free
                    sigma[i, j, k] = s[-n_avg:, 1:4].std(axis=0) / kappa / (4 * T_h)
                    fluct.append(s[-n_avg:, 4] - s[-n_avg:, 4].mean())
                    progress(f"R/h {sh:g} R/c {sc:g} R/w {sw:g}: eta lift {eta[i, j, k]:.3f}, thrust "
                             f"{eta_t[i, j, k]:.3f}, box {cases[-1]['box']}, {cases[-1]['wall_s']} s")
                if dyn_node:
                    tau, g, a, r = step_fit(got["step"], kappa)
                    dyn_x.append(sh)
                    dyn_tau.append(tau)
                    dyn_gain.append(g)
                    steps[f"{sh:g}"] = r.tolist()
                    progress(f"  thrust step at R/h {sh:g}: tau {tau * 1e3:.1f} ms, gain {g:.3f} N/N")
    # the free-air step (R/h = 0): a fresh free-air run
    tau, g, a, r = step_fit(hover(None, None, None, step=True)["step"], kappa)
    dyn_x.insert(0, 0.0)
    dyn_tau.insert(0, tau)
    dyn_gain.insert(0, g)
    steps["0"] = r.tolist()
    progress(f"  thrust step in free air: tau {tau * 1e3:.1f} ms, gain {g:.3f} N/N")

    # 3. lateral: one side wall at the near hubs' R/w, over every floor node
    al = np.array(cfg.get("lat_r_over_w", (0.0,)), dtype=float)
    lat = np.zeros((len(ah), len(al)))
    lat_runs = []
    if len(al) > 1:
        for i, sh in enumerate(ah):
            f_hub = []
            for sw in al[1:]:
                s = hover(inv(sh), None, inv(sw), one_wall=True)["series"]
                f_y = float(s[-n_avg:, 2].mean())
                f_hub.append(f_y / T_h)
                lat_runs.append({"r_over_h": float(sh), "r_over_w_near": float(sw), "f_y_N": f_y,
                                 "f_y_std_N": float(s[-n_avg:, 2].std())})
                progress(f"one wall at R/w {sw:g}, R/h {sh:g}: {f_y:+.3f} N towards the wall, box {cases[-1]['box']}, "
                         f"{cases[-1]['wall_s']} s")
            lat[i] = fit_lateral(al[1:], np.array(f_hub), al)

    # 5. unsteady: pooled lag-1 autocorrelation of the 100 Hz lift
    num = sum(float((f[1:] * f[:-1]).sum()) for f in fluct)
    den = sum(float((f * f).sum()) for f in fluct)
    rho1 = num / den if den > 0 else 0.0
    rho1 = min(max(rho1, 0.05), 0.98)
    tau_u = -TICK_S / math.log(rho1)

    prov = {
        "what": "reduced residual model of the P600 (flowsim.lbm.derive)",
        "dx_m": units.dx_m, "dt_s": units.dt_s, "tick_s": TICK_S, "lattice": "D3Q19 BGK+Smagorinsky "
        f"C_s={SMAGORINSKY_C}, float32", "rotor": "BEM actuator disks, hover calibration 8.09 N at 5000 rpm, "
        f"{DEFAULT_INFLOW} inflow",
        "airframe": f"0.24x0.24x0.12 m block, momentum exchange, {AIRFRAME_WALL} faces", "box": {k: cfg[k] for k in
                                                                           ("half_width_m", "above_m", "below_m")},
        "run_s": cfg["t_s"], "average_s": cfg["average_s"], "step_s": cfg["step_s"],
        "step_frac": cfg["step_frac"], "git_commit": _git_commit(),
        "date_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "cases": cases, "eta_definition": "lift (rotors + airframe) / free-air lift at equal rotor speed",
        "tau_unsteady_from": f"pooled lag-1 autocorrelation {rho1:.3f} of 100 Hz lift over {len(fluct)} runs",
        "command": " ".join(sys.argv),
        "lateral_runs": lat_runs,
        "lateral_definition": "per-rotor force towards the nearest side wall over its commanded thrust, "
                              "fitted to single-wall hovers (fit_lateral)",
    }
    tables = {
        "format_version": np.array(FORMAT_VERSION),
        "axis_r_over_h": ah, "axis_r_over_c": ac, "axis_r_over_w": aw,
        "eta_lift": eta, "eta_thrust": eta_t, "sigma_xyz": sigma,
        "tau_unsteady_s": np.array(tau_u),
        "dyn_r_over_h": np.array(dyn_x), "dyn_tau_s": np.array(dyn_tau), "dyn_gain": np.array(dyn_gain),
        "kappa_free_air": np.array(kappa), "dx_m": np.array(units.dx_m), "dt_s": np.array(units.dt_s),
        "box_half_width_m": np.array(cfg["half_width_m"]), "box_above_m": np.array(cfg["above_m"]),
        "box_below_m": np.array(cfg["below_m"]), "body": np.array(True),
        "airframe_wall": np.array(AIRFRAME_WALL), "rotor_inflow": np.array(DEFAULT_INFLOW),
        "step_responses_json": np.array(json.dumps(steps)),
    }
    if len(al) > 1:
        tables["lat_r_over_w"] = al
        tables["lat_coef"] = lat
    tables["provenance_json"] = np.array(json.dumps(prov))
    model = ReducedLBMResidual(dict(tables, provenance=prov), unsteady=False)

    # 6. held-out comparison
    held = {"static": [], "step": None}
    errs, refs = [], []
    for (hR, cR, wR) in cfg["heldout_static"]:
        h, c, w = (None if v is None else v * R_M for v in (hR, cR, wR))
        s = hover(h, c, w)["series"]
        lbm_res = s[-n_avg:, 4] / kappa - 4 * T_h  # 100 Hz LBM residual, N
        pred = (float(model.eta(h if h else math.inf, c if c else math.inf, w if w else math.inf)) - 1) * 4 * T_h
        errs.append(pred - lbm_res.mean())
        refs.append(lbm_res.mean())
        held["static"].append({"h_over_r": hR, "c_over_r": cR, "w_over_r": wR, "lbm_mean_N": float(lbm_res.mean()),
                               "lbm_std_N": float(lbm_res.std()), "reduced_N": pred,
                               "nrmse_100hz": nrmse(np.full(len(lbm_res), pred), lbm_res)})
        progress(f"held out h/R {hR} c/R {cR} w/R {wR}: LBM {lbm_res.mean():+.2f} N "
                 f"(std {lbm_res.std():.2f}), reduced {pred:+.2f} N")
    errs, refs = np.array(errs), np.array(refs)
    held["static_mean_nrmse"] = float(np.sqrt(np.mean(errs ** 2)) / max(np.sqrt(np.mean(refs ** 2)), 1e-12))
    held["static_rms_error_N"] = float(np.sqrt(np.mean(errs ** 2)))
    hR = cfg["heldout_step_h"]
    got = hover(hR * R_M, None, None, step=True, pre_ticks=3)
    pre = got["pre"][:, 4] / kappa - 4 * T_h
    tau, g, a, r = step_fit(got["step"], kappa)
    T0, T1 = 4 * T_h, 4 * T_h * (1 + cfg["step_frac"])
    model.reset(0)
    scene, com = node_scene(hR * R_M, None, None)
    from ..aero.base import AeroInput
    hubs = com + P600["rotor_pos_body_m"]
    model.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, np.full(4, T0 / 4)), scene, TICK_S)
    pred = np.array([model.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, np.full(4, T1 / 4)),
                                scene, TICK_S)[2] for _ in range(len(r))])
    held["step"] = {"h_over_r": hR, "lbm_N": r.tolist(), "reduced_N": pred.tolist(), "nrmse": nrmse(pred, r),
                    "lbm_tau_s": tau, "reduced_tau_s": model.dynamics_at(1 / hR)[0],
                    "lbm_pre_step_N": float(pre.mean())}
    progress(f"held out thrust step at h/R {hR}: NRMSE {held['step']['nrmse']:.3f} "
             f"(LBM tau {tau * 1e3:.1f} ms, reduced {held['step']['reduced_tau_s'] * 1e3:.1f} ms)")
    runtime = time.perf_counter() - t_start
    prov["runtime_s"] = round(runtime, 1)
    if cache is not None:
        prov["cache"] = {"dir": str(cache.dir), "runs_reused": cache.hits, "runs_made": cache.misses}
    prov["heldout"] = held
    tables["provenance_json"] = np.array(json.dumps(prov))
    tables["heldout_json"] = np.array(json.dumps(held))
    return tables


#: held-out hovers off the static map's grid: (label, scene, y_m, z_com_m, thrust factor).
#: The map was built with the vehicle centred between two walls, at hover thrust;
#: these put it off centre in the confined scene's culvert (one wall near, the
#: roof near), under the low culvert's roof (between the roof nodes R/c 0.5
#: and 1) and at other thrusts over the floor.
ENVELOPE = (
    ("culvert, centred, 0.8 m up", "confined", 0.0, 0.8, 1.0),
    ("culvert, 0.5 m off centre", "confined", 0.5, 0.8, 1.0),
    ("culvert, 0.7 m off centre", "confined", 0.7, 0.8, 1.0),
    ("culvert, 0.5 m off centre, under the roof", "confined", 0.5, 2.1, 1.0),
    ("low culvert, centred, mid band", "low-culvert", 0.0, 0.6, 1.0),
    ("low culvert, centred, top of the band", "low-culvert", 0.0, 0.89, 1.0),
    ("floor at 1.5 R, 0.8 x hover thrust", "ground", 0.0, 1.5 * R_M - ROTOR_DZ_M, 0.8),
    ("floor at 1.5 R, 1.25 x hover thrust", "ground", 0.0, 1.5 * R_M - ROTOR_DZ_M, 1.25),
)
QUICK_ENVELOPE = (ENVELOPE[1], ENVELOPE[7])


def check_envelope(path: Path, cfg: dict, cases=ENVELOPE, progress=print) -> dict:
    """Hover the LBM at ``cases`` (positions in a duct and thrusts the map's
    grid does not hold) and compare the vertical and the lateral residual
    with the reduced model in ``path`` (its deterministic static part). The
    lattice box is widened to hold the nearest side wall (:func:`scene_run`)."""
    from flightcore.scenes import get_scene

    model = ReducedLBMResidual.from_file(path, unsteady=False)
    units = LatticeUnits(dx_m=cfg["dx_m"])
    blade = BladeElementRotor()
    T_h = blade.thrust_hover_N
    n_run = int(round(cfg["t_s"] / TICK_S))
    n_avg = int(round(cfg["average_s"] / TICK_S))
    t0 = time.perf_counter()
    kappa: dict[float, float] = {}  # free-air lift per commanded newton, by thrust factor

    def run_hover(scene, com, factor):
        run = scene_run(scene, com, cfg, units, blade)
        run.set_thrust(np.full(4, factor * T_h))
        return run.ticks(n_run)[-n_avg:]

    rows = []
    for label, scene_name, y_m, z_m, factor in cases:
        if factor not in kappa:
            free, free_com = node_scene(None, None, None)
            s = run_hover(free, free_com, factor)
            kappa[factor] = float(s[:, 4].mean()) / (4 * factor * T_h)
        scene = get_scene(scene_name)
        com = np.array([0.0, y_m, z_m])
        s = run_hover(scene, com, factor)
        lbm_z = s[:, 4] / kappa[factor] - 4 * factor * T_h
        lbm_y = s[:, 2]  # the airframe's momentum-exchange force across the duct
        row = _envelope_row(model, label, scene_name, y_m, z_m, factor, kappa[factor],
                            (float(lbm_z.mean()), float(lbm_z.std()), float(lbm_y.mean()), float(lbm_y.std())))
        rows.append(row)
        progress(f"{label}: LBM {row['lbm_z_mean_N']:+.2f} N (std {row['lbm_z_std_N']:.2f}), reduced "
                 f"{row['reduced_z_N']:+.2f} N; across the duct LBM {row['lbm_y_mean_N']:+.2f} N, reduced "
                 f"{row['reduced_y_N']:+.2f} N")
    return _envelope_summary(rows, cfg["dx_m"], cfg["t_s"], cfg["average_s"],
                             {"half_width": cfg["half_width_m"], "above": cfg["above_m"], "below": cfg["below_m"]},
                             time.perf_counter() - t0)


def rescore_envelope(path: Path, record: dict) -> dict:
    """:func:`check_envelope` for the model in ``path`` on the LBM hovers that
    an earlier check recorded (its JSON, ``record``) instead of flying them
    again: seconds instead of minutes, and two models compared on the same
    flow. The hovers must be what the current LBM gives (same code, box and
    window); the record's settings are carried over."""
    if not isinstance(record, dict) or not record.get("cases"):
        raise ValueError("not an envelope check's JSON (--check-envelope output): no cases")
    model = ReducedLBMResidual.from_file(path, unsteady=False)
    t0 = time.perf_counter()
    try:
        rows = [_envelope_row(model, r["case"], r["scene"], r["y_m"], r["z_com_m"], r["thrust_factor"], r["kappa"],
                              (r["lbm_z_mean_N"], r["lbm_z_std_N"], r["lbm_y_mean_N"], r["lbm_y_std_N"]))
                for r in record["cases"]]
        out = _envelope_summary(rows, record["dx_m"], record["run_s"], record["average_s"], record["box_m"],
                                time.perf_counter() - t0)
    except (KeyError, TypeError) as exc:
        raise ValueError(f"not an envelope check's JSON (--check-envelope output): missing {exc}") from None
    out["lbm_from"] = {k: record[k] for k in ("command", "git_commit", "wall_s") if k in record}
    return out


def _envelope_row(model, label, scene_name, y_m, z_m, factor, kappa, lbm) -> dict:
    """One envelope case: the LBM's (mean, std) of the vertical residual and of
    the force across the duct (``lbm``), the model's static part beside them."""
    from ..aero.base import AeroInput
    from flightcore.scenes import get_scene

    scene = get_scene(scene_name)
    com = np.array([0.0, y_m, z_m])
    hubs = com + P600["rotor_pos_body_m"]
    T = np.full(4, factor * BladeElementRotor().thrust_hover_N)
    model.reset(0)
    red = model.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, T), scene, TICK_S)
    cl = np.array([scene.clearances(*h) for h in hubs])
    z_mean, z_std, y_mean, y_std = (float(v) for v in lbm)
    return {"case": label, "scene": scene_name, "y_m": y_m, "z_com_m": z_m, "thrust_factor": factor,
            "min_clearance_over_r": {"floor": float(cl[:, 0].min() / R_M), "roof": float(cl[:, 1].min() / R_M),
                                     "wall": float(cl[:, 2].min() / R_M)},
            "lbm_z_mean_N": z_mean, "lbm_z_std_N": z_std,
            "reduced_z_N": float(red[2]), "error_z_N": float(red[2] - z_mean),
            "lbm_y_mean_N": y_mean, "lbm_y_std_N": y_std,
            "reduced_y_N": float(red[1]), "error_y_N": float(red[1] - y_mean),
            "kappa": kappa}


def _envelope_summary(rows, dx_m, run_s, average_s, box_m, wall_s) -> dict:
    err = np.array([r["error_z_N"] for r in rows])
    ref = np.array([r["lbm_z_mean_N"] for r in rows])
    return {"cases": rows, "dx_m": dx_m, "run_s": run_s, "average_s": average_s, "box_m": box_m,
            "rms_error_z_N": float(np.sqrt(np.mean(err ** 2))),
            "nrmse_z": float(np.sqrt(np.mean(err ** 2)) / max(np.sqrt(np.mean(ref ** 2)), 1e-12)),
            "max_abs_lbm_y_N": float(np.max(np.abs([r["lbm_y_mean_N"] for r in rows]))),
            "rms_error_y_N": float(np.sqrt(np.mean([r["error_y_N"] ** 2 for r in rows]))),
            "wall_s": round(wall_s, 1)}


def fly(path: Path, dx_m: float, h0_over_r: float, h1_over_r: float, v_m_s: float, hold_s: float = 0.2,
        settle_s: float = 0.25, progress=print) -> dict:
    """A prescribed flight with the live coupling (:class:`.coupling.LBMResidual`,
    box following the vehicle) over the ground scene's floor: ``settle_s``
    hover at ``h0`` (not scored: the live wake settles), a climb or descent
    at ``v_m_s`` to ``h1`` (rotor plane, in R), ``hold_s`` hover there;
    against the reduced model in ``path`` (deterministic part) on the same
    inputs. Returns the scored series (h, v_z, LBM, reduced) and the errors."""
    from ..aero.base import AeroInput
    from flightcore.scenes import get_scene
    from .coupling import LBMResidual

    scene = get_scene("ground")
    model = ReducedLBMResidual.from_file(path, unsteady=False)
    # the live box is the one the file's map was derived on, whose free-air
    # kappa it holds (a smaller box shifts the residual: research/tools/lbm_domain.py)
    box = derivation_box(model.tables)
    live = LBMResidual(dx_m=dx_m, half_width_m=box[0], above_m=box[1], below_m=box[2],
                       kappa=file_kappa(model.tables, dx_m, box, True))
    T_h = BladeElementRotor().thrust_hover_N
    z0, z1 = h0_over_r * R_M - ROTOR_DZ_M, h1_over_r * R_M - ROTOR_DZ_M
    sgn = 1.0 if z1 > z0 else -1.0
    n_move = int(round(abs(z1 - z0) / v_m_s / TICK_S))
    n_settle = int(round(settle_s / TICK_S))
    n = n_settle + n_move + int(round(hold_s / TICK_S))
    t0 = time.perf_counter()
    rows = []
    for kk in range(n):
        k = max(kk - n_settle, 0)
        z = z0 + sgn * v_m_s * TICK_S * min(k, n_move)
        vz = sgn * v_m_s if (kk >= n_settle and k < n_move) else 0.0
        com = np.array([0.0, 0.0, z])
        inp = AeroInput(kk * TICK_S, com, np.array([0.0, 0.0, vz]), np.eye(3), com + P600["rotor_pos_body_m"],
                        np.full(4, T_h))
        rows.append((z + ROTOR_DZ_M, vz, live.step(inp, scene, TICK_S)[2], model.step(inp, scene, TICK_S)[2],
                     model.last["static_target_N"]))
        if kk % 20 == 0:
            progress(f"flight tick {kk}/{n}: h/R {(z + ROTOR_DZ_M) / R_M:.2f}, LBM {rows[-1][2]:+.2f} N, "
                     f"reduced {rows[-1][3]:+.2f} N")
    a = np.array(rows)[n_settle:]
    out = {"case": f"{settle_s} s hover at {h0_over_r}R (not scored), {'climb' if sgn > 0 else 'descent'} to "
                   f"{h1_over_r}R at {v_m_s} m/s over the floor, then {hold_s} s hold",
           "dx_m": dx_m, "kappa": live.kappa, "T_sum_N": 4 * T_h,
           "h_m": a[:, 0].tolist(), "vz_m_s": a[:, 1].tolist(), "lbm_N": a[:, 2].tolist(),
           "reduced_N": a[:, 3].tolist(), "static_target_N": a[:, 4].tolist(),
           "wall_s": time.perf_counter() - t0, "box_rebuilds": live.rebuilds}
    out.update(score(a[:, 3], a[:, 2]))
    return out


def score(pred, ref) -> dict:
    pred, ref = np.asarray(pred), np.asarray(ref)
    smooth = lambda x: np.convolve(x, np.ones(5) / 5, mode="valid")  # noqa: E731  (50 ms)
    return {"nrmse_100hz": nrmse(pred, ref), "nrmse_50ms_mean": nrmse(smooth(pred), smooth(ref)),
            "mean_error_N": float((pred - ref).mean()), "rms_error_N": float(np.sqrt(np.mean((pred - ref) ** 2)))}


def replay_flight_terms(static_target, vz, T_sum: float, tau_s: float, k_vz: float, v_i: float) -> np.ndarray:
    """The reduced model's flight terms on a recorded flight (constant thrust):
    the static map lagged with ``tau_s`` plus ``k_vz (v_z / v_i) T_sum``
    (same discretisation as :meth:`ReducedLBMResidual.step`)."""
    S = np.asarray(static_target, dtype=float)
    out = np.empty_like(S)
    lag = S[0]
    a = 1.0 - math.exp(-TICK_S / tau_s) if tau_s > 0 else 1.0
    for k, s in enumerate(S):
        lag += a * (s - lag)
        out[k] = lag
    return out + k_vz * np.asarray(vz) / v_i * T_sum


def identify_flight(path: Path, progress=print) -> dict:
    """Identify the flight terms (height lag ``tau_s``, climb-rate gain
    ``k_vz``) from a training descent flown with the live coupling, score them
    on a held-out climb, and write them into ``path``."""
    from flowsim.vehicle.params import induced_velocity_hover_m_s
    from .reduced import load_tables

    tables = load_tables(path)
    dx = float(tables["dx_m"])
    v_i = induced_velocity_hover_m_s()
    train = fly(path, dx, 4.0, 1.25, 0.5, progress=progress)
    best = None
    for tau in np.concatenate([[0.0], np.geomspace(0.01, 1.0, 40)]):
        base = replay_flight_terms(train["static_target_N"], train["vz_m_s"], train["T_sum_N"], tau, 0.0, v_i)
        x = np.asarray(train["vz_m_s"]) / v_i * train["T_sum_N"]
        r = np.asarray(train["lbm_N"]) - base
        k = float(x @ r / (x @ x)) if (x @ x) > 0 else 0.0
        sse = float(((r - k * x) ** 2).sum())
        if best is None or sse < best[0]:
            best = (sse, float(tau), k)
    _, tau, k = best
    progress(f"training descent: tau_h {tau * 1e3:.0f} ms, k_vz {k:+.3f}; "
             f"NRMSE without {train['nrmse_100hz']:.2f}")
    fit_train = score(replay_flight_terms(train["static_target_N"], train["vz_m_s"], train["T_sum_N"], tau, k, v_i),
                      train["lbm_N"])
    test = fly(path, dx, 1.25, 3.5, 0.3, progress=progress)
    pred = replay_flight_terms(test["static_target_N"], test["vz_m_s"], test["T_sum_N"], tau, k, v_i)
    held = score(pred, test["lbm_N"])
    progress(f"held-out climb: NRMSE {test['nrmse_100hz']:.2f} without the flight terms, {held['nrmse_100hz']:.2f} with")
    result = {"train": {k_: v for k_, v in train.items() if not isinstance(v, list)},
              "train_with_terms": fit_train,
              "heldout_climb_without_terms": {k_: v for k_, v in test.items() if not isinstance(v, list)},
              "heldout_climb_with_terms": held, "flight_tau_s": tau, "flight_k_vz": k,
              "series": {"train": {q: train[q] for q in ("h_m", "vz_m_s", "lbm_N", "reduced_N")},
                         "heldout": {q: test[q] for q in ("h_m", "vz_m_s", "lbm_N")} | {"reduced_N": pred.tolist()}}}
    prov = tables["provenance"]
    prov["flight_identification"] = {q: v for q, v in result.items() if q != "series"}
    prov["flight_identification"]["date_utc"] = _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    prov["flight_identification"]["git_commit"] = _git_commit()
    out = {q: v for q, v in tables.items() if q != "provenance"}
    out["flight_tau_s"] = np.array(tau)
    out["flight_k_vz"] = np.array(k)
    out["flight_series_json"] = np.array(json.dumps(result["series"]))
    out["provenance_json"] = np.array(json.dumps(prov))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, **out)
    os.replace(tmp, path)
    return result


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m flowsim.lbm.derive", description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="the .npz to write (with --check-flight: to read)")
    ap.add_argument("--check-flight", action="store_true",
                    help="do not derive: fly a descent with the live coupling against the model in --out")
    ap.add_argument("--identify-flight", action="store_true",
                    help="do not derive: identify the flight terms (height lag, climb rate) of the model in --out "
                         "from a live-coupled descent, score them on a held-out climb, write them into --out")
    ap.add_argument("--check-envelope", action="store_true",
                    help="do not derive: hover the LBM where the map's grid has no node (off centre in the "
                         "confined culvert, under its roof, other thrusts) and compare with the model in --out")
    ap.add_argument("--lbm-from", type=Path, default=None, metavar="JSON",
                    help="with --check-envelope: score the model in --out on the LBM hovers an earlier check "
                         "printed to JSON instead of flying them again (seconds; the same flow for two models)")
    ap.add_argument("--quick", action="store_true", help="small coarse sweep (0.08 m) for tests and trials")
    ap.add_argument("--dx", type=float, default=None, help="override the lattice spacing, m")
    ap.add_argument("--time-s", type=float, default=None,
                    help=f"flow time per hover run, s (default {FULL['t_s']}; --quick {QUICK['t_s']})")
    ap.add_argument("--average-s", type=float, default=None,
                    help=f"averaging window at the end of each run, s (default {FULL['average_s']})")
    ap.add_argument("--half-width", type=float, default=None,
                    help=f"lattice box half width around the vehicle, m (default {FULL['half_width_m']})")
    ap.add_argument("--above", type=float, default=None,
                    help=f"lattice box above the rotor plane, m (default {FULL['above_m']})")
    ap.add_argument("--below", type=float, default=None,
                    help=f"lattice box below the rotor plane in free air, m (default {FULL['below_m']})")
    ap.add_argument("--cache", type=Path, default=None, metavar="DIR",
                    help="keep every finished LBM run of the derivation in DIR, and read back the runs "
                         "found there with the same settings and LBM code instead of running them again: "
                         "a long derivation stopped part way resumes where it was")
    ap.add_argument("--threads", type=int, default=1,
                    help="threads for the lattice (default 1: on a shared 2-core machine one is faster)")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    set_threads(args.threads)
    cfg = dict(QUICK if args.quick else FULL)
    for flag, key in (("dx", "dx_m"), ("time_s", "t_s"), ("average_s", "average_s"),
                      ("half_width", "half_width_m"), ("above", "above_m"), ("below", "below_m")):
        value = getattr(args, flag)
        if value is not None:
            if not (value > 0 and math.isfinite(value)):
                ap.error(f"--{flag.replace('_', '-')} must be a positive number, not {value}")
            cfg[key] = value
    if cfg["average_s"] > cfg["t_s"]:
        ap.error(f"the averaging window ({cfg['average_s']} s) is longer than the run ({cfg['t_s']} s)")
    if args.lbm_from is not None and not args.check_envelope:
        ap.error("--lbm-from goes with --check-envelope")
    say = (lambda *a, **k: None) if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    if args.check_flight:
        from .reduced import load_tables

        dx = float(load_tables(args.out)["dx_m"])
        res = fly(args.out, dx, 4.0, 1.25, 0.5, progress=say)
        print(json.dumps({k: v for k, v in res.items() if not isinstance(v, list)}, indent=1))
        return 0
    if args.check_envelope and args.lbm_from is not None:
        try:
            record = json.loads(args.lbm_from.read_text())
        except (OSError, ValueError) as exc:  # json.JSONDecodeError is a ValueError
            print(f"derive: --lbm-from {args.lbm_from}: {exc}", file=sys.stderr)
            return 2
        try:
            res = rescore_envelope(args.out, record)
        except ReducedModelFileError as exc:
            print(f"derive: --out {args.out}: {exc}", file=sys.stderr)
            return 2
        except ValueError as exc:
            print(f"derive: --lbm-from {args.lbm_from}: {exc}", file=sys.stderr)
            return 2
        print(json.dumps(res, indent=1))
        return 0
    if args.check_envelope:
        res = check_envelope(args.out, cfg, QUICK_ENVELOPE if args.quick else ENVELOPE, progress=say)
        print(json.dumps(res, indent=1))
        return 0
    if args.identify_flight:
        res = identify_flight(args.out, progress=say)
        print(json.dumps({k: v for k, v in res.items() if k != "series"}, indent=1))
        return 0
    t0 = time.perf_counter()
    cache = RunCache(args.cache, warn=lambda m: print(m, file=sys.stderr, flush=True)) if args.cache else None
    tables = derive(cfg, say, cache=cache)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.name + ".tmp.npz")
    np.savez_compressed(tmp, **tables)
    os.replace(tmp, args.out)
    held = json.loads(str(tables["heldout_json"]))
    print(json.dumps({"out": str(args.out), "runtime_s": round(time.perf_counter() - t0, 1),
                      "dx_m": cfg["dx_m"], "kappa_free_air": float(tables["kappa_free_air"]),
                      "heldout_static_nrmse": held["static_mean_nrmse"],
                      "heldout_static_rms_error_N": held["static_rms_error_N"],
                      "heldout_step_nrmse": held["step"]["nrmse"]}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
