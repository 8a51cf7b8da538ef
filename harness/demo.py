"""``prc-sitl demo``: the whole thing on the embedded default.

Starts flowsim on loopback (lockstep, as fast as the companion goes) for
each flight: a training flight (the random trajectory, no feedforward), on
which the motors' lag is identified and the predictor fitted; then the test
trajectory, another one on another unsteady flow (the multisine, its phases
drawn from the seed; seed 0 the paper's), flown without and then with the
feedforward, the readout refitted in flight. Prints what the feedforward
did; with a scene change, how fast the readout took the new flow.
"""
from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

from flightcore.dataset import read as read_dataset
from reservoir.predictor import OnlineLearner
from flightcore.vehicle import P600_MASS_KG

from companion.identify import identify_from_dataset, residual_with_lag

from .lockstep import fly_lockstep
from .oracle import OraclePredictor
from companion.predictors import cold_start_scaling, make_predictor
from companion.refit import TRACK_S, RefitManager, seed_rows
from companion.trajectory import band_above_home, make_trajectory

log = logging.getLogger("harness.demo")


def fly_once(scene: str, duration_s: float, predictor, ff: bool, out_dir: Path, label: str, seed: int,
             trajectory: str = "multisine", predictor_name: str = "none", progress=None, refit: bool = False,
             seed_data=None, flowsim_args: list[str] | None = None, refit_kw: dict | None = None,
             flight_kw: dict | None = None, band: tuple[float, float] | None = None) -> dict:
    """One lockstep flight of the named trajectory across the scene's band;
    with ``refit``, the readout re-fits in flight (solved in the tick, so the
    run repeats exactly), seeded with ``seed_data = (features, targets)``;
    ``refit_kw`` goes to :class:`RefitManager`, ``flight_kw`` to the FlightConfig.
    Returns :meth:`LockstepFlight.summary` with the flight's ``columns``
    and its ``refit_events`` (dicts) added."""
    z_lo, z_hi = band or band_above_home(scene)
    traj = make_trajectory(trajectory, z_lo, z_hi, duration_s, seed=seed)
    if predictor_name == "oracle":
        predictor = lambda ports: OraclePredictor(ports.truth)  # noqa: E731
    manager = None
    if refit:
        manager = RefitManager(predictor, state_dir=Path(out_dir) / f"state-{label}", synchronous=True,
                               events_path=Path(out_dir) / f"refits-{label}.jsonl", **(refit_kw or {}))
        if seed_data is not None:
            manager.seed(*seed_data)
    f = fly_lockstep(scene, traj, predictor, out_dir=out_dir, label=label, seed=seed, feedforward=ff,
                     flowsim_args=flowsim_args, refit=manager, on_tick=progress, meta={"trajectory": trajectory},
                     flight_kw=flight_kw)
    out = f.summary()
    out["columns"] = f.columns  # for the caller's own metrics (not JSON: the caller drops it)
    out["refit_events"] = [e.as_dict() for e in manager.events] if manager is not None else []
    return out


def training_flight(scene: str, duration_s: float, out_dir: str | Path, label: str, seed: int,
                    trajectory: str = "random", identify_lag: bool = True, **fly_kw):
    """A flight without feedforward to train on (``fly_kw`` to :func:`fly_once`).
    With ``identify_lag``, the motors' lag is identified from its telemetry
    (:mod:`companion.identify`) and its residual target recomputed with it.
    Returns (its summary, its dataset, the MotorLagFit or None)."""
    r = fly_once(scene, duration_s, make_predictor("none"), False, Path(out_dir), label, seed, trajectory, **fly_kw)
    ds = read_dataset(r["dataset"])
    lag = None
    if identify_lag:
        lag = identify_from_dataset(ds)
        ds.columns["residual_N"] = residual_with_lag(ds.columns, lag.tau_s, float(ds.meta.get("mass_kg", P600_MASS_KG)),
                                                     str(ds.meta.get("residual_method", "velocity")))
    return r, ds, lag


def identify_lag_flight(scene: str, out_dir: str | Path, seed: int = 99, duration_s: float = 30.0):
    """Fly a random trajectory without feedforward to identify the motors'
    lag (the multisine does not move the thrust enough), for experiments
    whose own flights cannot: returns the :class:`~companion.identify.MotorLagFit`."""
    return training_flight(scene, duration_s, out_dir, "identify", seed)[2]


def scene_band(scene: str, scene_change: tuple[float, str] | None = None) -> tuple[float, float]:
    """The altitude band above home a demo flies: the scene's, or where a
    scene change is asked for, the band both scenes allow."""
    lo, hi = band_above_home(scene)
    if scene_change is not None:
        lo2, hi2 = band_above_home(scene_change[1])
        lo, hi = max(lo, lo2), min(hi, hi2)
        if hi - lo < 0.3:
            raise ValueError(f"scenes {scene!r} and {scene_change[1]!r} share no altitude band of 0.3 m or more "
                             f"to fly across the change")
    return lo, hi


def _rolling_rmse(t_s: np.ndarray, e_m: np.ndarray, window_s: float) -> np.ndarray:
    """RMS of ``e_m`` over the ``window_s`` before each row (rows in time order)."""
    c = np.concatenate([[0.0], np.cumsum(e_m * e_m)])
    j = np.searchsorted(t_s, t_s - window_s, side="left")
    n = np.arange(1, len(t_s) + 1) - j
    return np.sqrt((c[1:] - c[j]) / np.maximum(n, 1))


def scene_change_metrics(cols: dict, change_t_s: float, refits: list[dict], window_s: float = 2.0,
                         within: float = 1.2, hold_s: float = 5.0, steady_s: float = 20.0) -> dict:
    """How a flight took a change of scene at vehicle time ``change_t_s``.

    ``recovery_s``: the time after the change until the ``window_s`` rolling
    altitude RMSE, over a window wholly after the change, is within
    ``within`` times the new scene's steady error and stays there for
    ``hold_s`` (or to the end of the flight); the steady error is the RMSE
    over the flight's last ``steady_s`` (at most half of what follows the
    change). None when it never recovers.
    """
    m = (cols["tracking"] == 1) & np.isfinite(cols["z_up_m"]) & np.isfinite(cols["z_ref_up_m"])
    t = cols["t_s"][m]
    e = cols["z_up_m"][m] - cols["z_ref_up_m"][m]
    before, after = t < change_t_s, t >= change_t_s
    out = {"change_t_s": change_t_s,
           "change_t_traj_s": float(change_t_s - t[0]) if len(t) else math.nan,
           "rmse_before_change_m": float(np.sqrt(np.mean(e[before] ** 2))) if before.any() else math.nan,
           "rmse_after_change_m": float(np.sqrt(np.mean(e[after] ** 2))) if after.any() else math.nan}
    accepted = [r["t_s"] - change_t_s for r in refits if r["outcome"] == "ACCEPTED" and r["t_s"] >= change_t_s]
    out["first_accepted_refit_after_change_s"] = min(accepted) if accepted else None
    out["recovery_s"] = None
    out["steady_rmse_after_change_m"] = math.nan
    if after.sum() < 2:
        return out
    t_end = t[-1]
    steady = t >= max(t_end - steady_s, change_t_s + 0.5 * (t_end - change_t_s))
    steady_rmse = float(np.sqrt(np.mean(e[steady] ** 2)))
    out["steady_rmse_after_change_m"] = steady_rmse
    roll = _rolling_rmse(t, e, window_s)
    ok = roll <= within * steady_rmse
    cand = np.flatnonzero(after & (t >= change_t_s + window_s))
    for i in cand:
        hold = (t >= t[i]) & (t <= t[i] + hold_s)
        if ok[hold].all():
            out["recovery_s"] = float(t[i] - change_t_s)
            break
    return out


def run_demo(scene: str = "confined", duration_s: float = 60.0, predictor: str = "prc", seed: int = 0,
             out_dir: str | Path = "demo-out", trajectory: str = "multisine", quiet: bool = False,
             refit: bool = True, flowsim_args: list[str] | None = None, refit_kw: dict | None = None,
             flight_kw: dict | None = None, train_trajectory: str = "random", train_seed: int | None = None,
             scene_change: tuple[float, str] | None = None, offset_tracker: bool = True,
             identify_lag: bool = True, cold_start: bool = False) -> dict:
    """Three flights: one to train on (``train_trajectory``, ``train_seed``,
    no feedforward, the first scene only), then the test trajectory
    (``trajectory``, ``seed``: another trajectory and another unsteady flow)
    without and with the feedforward, the two paired (same trajectory, same
    flow, same ``scene_change``). The motors' lag in the residual target is
    identified from the training flight (:mod:`companion.identify`).
    ``cold_start``: no training flight; the feedforward flight starts with
    no readout and learns it in flight, as the daemon does without a model."""
    out = Path(out_dir)
    train_seed = seed + 1 if train_seed is None else int(train_seed)
    if train_seed == seed and train_trajectory == trajectory:
        raise ValueError("the training flight must differ from the test flights: give another --train-seed "
                         "or --train-trajectory")
    test_args = list(flowsim_args or [])
    if scene_change is not None:
        test_args += ["--scene-change", f"{scene_change[0]:g}:{scene_change[1]}"]
    band = scene_band(scene, scene_change)
    refit_kw = dict(refit_kw or {})
    if not offset_tracker:
        refit_kw["offset_tau_s"] = 0.0
    flight_kw = dict(flight_kw or {})

    def progress_factory(label):
        last = [0.0]

        def cb(flight, sample, pred, a_ff):
            if quiet:
                return
            now = time.monotonic()
            if now - last[0] >= 1.0:
                last[0] = now
                print(f"\r  {label:>8}: t={sample.t_s:6.1f} s  {flight.phase.name:<9} z={sample.z_up_m:5.2f} m",
                      end="", file=sys.stderr, flush=True)
        return cb

    def say(msg):
        if not quiet:
            print(("\r" + " " * 60 + "\r") + msg, file=sys.stderr, flush=True)

    learned = predictor not in ("none", "oracle") and not cold_start
    if cold_start:
        if predictor not in ("prc", "prc-laser"):
            raise ValueError(f"a cold start learns a reservoir readout in flight: --predictor prc or prc-laser, "
                             f"not {predictor}")
        if not refit:
            raise ValueError("a cold start learns in flight: it needs the refit (drop --no-refit)")
    fit_info: dict = {}
    seed_data = None
    pred_obj = make_predictor(predictor) if predictor != "oracle" else None
    lag = None
    if learned:
        say(f"flight 1/3 (training): {scene} scene, {train_trajectory} seed {train_seed}, {duration_s:g} s, "
            "no feedforward")
        train, ds, lag = training_flight(scene, duration_s, out, "train", train_seed, train_trajectory,
                                         identify_lag and "motor_tau_s" not in flight_kw,
                                         progress=progress_factory("train"), flowsim_args=flowsim_args,
                                         flight_kw=flight_kw, band=band)
        if lag is not None:
            flight_kw["motor_tau_s"] = lag.tau_s
            say(f"  motor time constant identified from its telemetry: {lag.tau_s * 1e3:.1f} ms"
                + ("" if lag.identified else " (not identifiable: the paper's commanded thrust)"))
        say(f"fitting {predictor} on the training flight's {train['samples']} tracking samples")
        t0 = time.perf_counter()
        pred_obj.fit_dataset(ds, horizon=1)
        fit_info = {"fit_s": time.perf_counter() - t0, "train": train}
        if refit and isinstance(pred_obj, OnlineLearner):
            seed_data = seed_rows(pred_obj, ds)
    if cold_start:
        cold_start_scaling(pred_obj, float(flight_kw.get("mass_kg", P600_MASS_KG)), band)
    n = 3 if learned else 2
    say(f"flight {n - 1}/{n}: {scene} scene, {trajectory} seed {seed}, {duration_s:g} s, no feedforward"
        + (f", scene change to {scene_change[1]} at t={scene_change[0]:g} s" if scene_change else ""))
    base = fly_once(scene, duration_s, make_predictor("none"), False, out, "no-ff", seed, trajectory,
                    progress=progress_factory("no-ff"), flowsim_args=test_args, flight_kw=flight_kw, band=band)
    say(f"  altitude RMSE {base['rmse_m'] * 100:.2f} cm ({base['wall_s']:.1f} s wall)")
    say(f"flight {n}/{n}: the same, feedforward from {predictor}")
    refit = refit and isinstance(pred_obj, OnlineLearner)
    ff = fly_once(scene, duration_s, pred_obj, True, out, "ff", seed, trajectory, predictor_name=predictor,
                  progress=progress_factory("ff"), refit=refit, seed_data=seed_data, flowsim_args=test_args,
                  refit_kw=refit_kw, flight_kw=flight_kw, band=band)
    say(f"  altitude RMSE {ff['rmse_m'] * 100:.2f} cm ({ff['wall_s']:.1f} s wall)")
    reduction = 1.0 - ff["rmse_m"] / base["rmse_m"] if base["rmse_m"] > 0 else math.nan
    res = {
        "scene": scene,
        "trajectory": trajectory,
        "test_trajectory": trajectory,
        "test_seed": seed,
        "train_trajectory": train_trajectory if learned else None,
        "train_seed": train_seed if learned else None,
        "duration_s": duration_s,
        "predictor": predictor,
        "refit_in_flight": refit,
        "offset_tracker": offset_tracker,
        "per_tick_tracker": bool(refit and float(refit_kw.get("track_s", TRACK_S)) > 0),
        "seed": seed,
        "rmse_no_ff_m": base["rmse_m"],
        "rmse_ff_m": ff["rmse_m"],
        "rmse_reduction": reduction,
        "max_error_no_ff_m": base["max_abs_error_m"],
        "max_error_ff_m": ff["max_abs_error_m"],
        "no_ff": base,
        "ff": ff,
        **fit_info,
    }
    if lag is not None:
        res["motor_lag"] = lag.as_dict()
    res["refits"] = ff["refit_events"]
    res["cold_start"] = cold_start
    res.update(feedforward_timing(ff["columns"], ff["tracking_start_t_s"]))
    if cold_start:
        t_track = ff["tracking_start_t_s"]
        acc = [e["t_s"] - t_track for e in ff["refit_events"] if e["outcome"] == "ACCEPTED"]
        res["first_accepted_refit_after_tracking_s"] = min(acc) if acc else None
    if scene_change is not None:
        res["scene_change"] = {"to": scene_change[1],
                               **scene_change_metrics(ff["columns"], scene_change[0], ff["refit_events"]),
                               "no_ff": scene_change_metrics(base["columns"], scene_change[0], [])}
    for r in (base, ff, res.get("train", {})):
        r.pop("columns", None)
        r.pop("refit_events", None)
    return res


def feedforward_timing(columns: dict, tracking_start_t_s: float) -> dict:
    """When the flight's feedforward was on along the trajectory: the time
    after the trajectory's start of the first tick it went out (the skill
    gate open; a readout accepted is not yet one flying: the gate wants
    ``warm_up_s`` of its predictions scored first), and the fraction of the
    trajectory's ticks it was on. None where the flight never fed forward."""
    t = np.asarray(columns.get("t_s", ()), dtype=float)
    tracking = np.asarray(columns.get("tracking", np.zeros(len(t))), dtype=float) == 1
    gate = np.asarray(columns.get("ff_gate_open", np.zeros(len(t))), dtype=float) == 1
    on = tracking & gate
    return {"first_feedforward_after_tracking_s": float(t[on][0] - tracking_start_t_s) if on.any() else None,
            "feedforward_on_fraction": float(on.sum() / tracking.sum()) if tracking.any() else None}


def format_table(r: dict) -> str:
    a, b = r["no_ff"], r["ff"]
    rows = [
        ("altitude RMSE (cm)", a["rmse_m"] * 100, b["rmse_m"] * 100, "{:.2f}"),
        ("max |error| (cm)", a["max_abs_error_m"] * 100, b["max_abs_error_m"] * 100, "{:.2f}"),
        ("mean error (cm)", a["mean_error_m"] * 100, b["mean_error_m"] * 100, "{:+.2f}"),
        ("residual mean (N)", a["residual_mean_N"], b["residual_mean_N"], "{:+.2f}"),
        ("residual std (N)", a["residual_std_N"], b["residual_std_N"], "{:.2f}"),
        ("residual max |.| (N)", a["residual_max_abs_N"], b["residual_max_abs_N"], "{:.2f}"),
        ("feedforward RMS (m/s^2)", a["ff_rms_m_s2"], b["ff_rms_m_s2"], "{:.3f}"),
    ]
    if "prediction_nrmse" in b:
        rows.append(("prediction NRMSE", math.nan, b["prediction_nrmse"], "{:.3f}"))
    w = max(len(r[0]) for r in rows)
    head = f"{r['scene']} scene, {r['trajectory']} trajectory (seed {r['test_seed']}), {r['duration_s']:g} s, " \
           f"feedforward from '{r['predictor']}'"
    if r.get("train_trajectory"):
        head += f", trained on {r['train_trajectory']} (seed {r['train_seed']})"
    lines = [
        head,
        f"{'':<{w}}  {'no ff':>10}  {'with ff':>10}",
    ]
    for name, x, y, fmt in rows:
        fx = fmt.format(x) if math.isfinite(x) else "-"
        fy = fmt.format(y) if math.isfinite(y) else "-"
        lines.append(f"{name:<{w}}  {fx:>10}  {fy:>10}")
    lines.append(f"altitude RMSE reduced by {r['rmse_reduction'] * 100:.1f} %")
    if "motor_lag" in r:
        ml = r["motor_lag"]
        lines.append(f"motor time constant identified on the training flight: {ml['motor_tau_s'] * 1e3:.1f} ms"
                     + ("" if ml["identified"] else " (not identifiable: the commanded thrust)"))
    acc = [e for e in r.get("refits", []) if e["outcome"] == "ACCEPTED"]
    if r.get("refit_in_flight"):
        lines.append(f"refits in flight: {len(r.get('refits', []))}, accepted {len(acc)}")
    sc = r.get("scene_change")
    if sc:
        fmt = lambda v, f="{:.1f}": "never" if v is None else f.format(v)  # noqa: E731
        lines.append(f"scene change to {sc['to']} at t={sc['change_t_s']:g} s: altitude RMSE "
                     f"{sc['rmse_before_change_m'] * 100:.2f} cm before, {sc['rmse_after_change_m'] * 100:.2f} cm after "
                     f"(no ff {sc['no_ff']['rmse_after_change_m'] * 100:.2f} cm); first accepted refit after "
                     f"{fmt(sc['first_accepted_refit_after_change_s'])} s, recovered after {fmt(sc['recovery_s'])} s")
    lines.append(f"datasets: {a['dataset']}, {b['dataset']}")
    if "plot" in r:
        lines.append(f"plot: {r['plot']}")
    return "\n".join(lines)


def print_result(r: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(r, indent=2, default=float))
    else:
        print(format_table(r))
