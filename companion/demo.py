"""``companion demo``: the whole thing on the embedded default.

Starts flowsim on loopback (lockstep, as fast as the companion goes), flies
the confined-scene multisine without feedforward, fits the predictor on that
flight's own data (for learned predictors), flies the same trajectory again
with the feedforward, and prints what the feedforward did.
"""
from __future__ import annotations

import json
import logging
import math
import sys
import time
from pathlib import Path

from reservoir.dataset import read as read_dataset

from .lockstep import fly_lockstep
from .predictors import make_predictor
from .refit import RefitManager, seed_rows
from .trajectory import band_above_home, make_trajectory

log = logging.getLogger("companion.demo")


def fly_once(scene: str, duration_s: float, predictor, ff: bool, out_dir: Path, label: str, seed: int,
             trajectory: str = "multisine", predictor_name: str = "none", progress=None, refit: bool = False,
             seed_data=None, flowsim_args: list[str] | None = None, refit_kw: dict | None = None,
             flight_kw: dict | None = None) -> dict:
    """One lockstep flight of the named trajectory across the scene's band;
    with ``refit``, the readout re-fits in flight (solved in the tick, so the
    run repeats exactly), seeded with ``seed_data = (features, targets)``;
    ``refit_kw`` goes to :class:`RefitManager`, ``flight_kw`` to the FlightConfig.
    Returns :meth:`LockstepFlight.summary`."""
    z_lo, z_hi = band_above_home(scene)
    traj = make_trajectory(trajectory, z_lo, z_hi, duration_s, seed=seed)
    if predictor_name == "oracle":
        predictor = lambda ports: make_predictor("oracle", truth_port=ports.truth)  # noqa: E731
    manager = None
    if refit:
        manager = RefitManager(predictor, state_dir=Path(out_dir) / f"state-{label}", synchronous=True,
                               **(refit_kw or {}))
        if seed_data is not None:
            manager.seed(*seed_data)
    f = fly_lockstep(scene, traj, predictor, out_dir=out_dir, label=label, seed=seed, feedforward=ff,
                     flowsim_args=flowsim_args, refit=manager, on_tick=progress, meta={"trajectory": trajectory},
                     flight_kw=flight_kw)
    return f.summary()


def run_demo(scene: str = "confined", duration_s: float = 60.0, predictor: str = "prc", seed: int = 0,
             out_dir: str | Path = "demo-out", trajectory: str = "multisine", quiet: bool = False,
             refit: bool = True, flowsim_args: list[str] | None = None, refit_kw: dict | None = None,
             flight_kw: dict | None = None) -> dict:
    out = Path(out_dir)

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

    say(f"flight 1/2: {scene} scene, {trajectory} {duration_s:g} s, no feedforward")
    base = fly_once(scene, duration_s, make_predictor("none"), False, out, "no-ff", seed, trajectory,
                    progress=progress_factory("no-ff"), flowsim_args=flowsim_args, flight_kw=flight_kw)
    say(f"  altitude RMSE {base['rmse_m'] * 100:.2f} cm ({base['wall_s']:.1f} s wall)")
    fit_info = {}
    seed_data = None
    if predictor in ("none", "oracle"):
        pred_obj = make_predictor(predictor) if predictor == "none" else None
    else:
        say(f"fitting {predictor} on flight 1's {base['samples']} tracking samples")
        pred_obj = make_predictor(predictor)
        ds = read_dataset(base["dataset"])
        t0 = time.perf_counter()
        pred_obj.fit_dataset(ds, horizon=1)
        fit_info = {"fit_s": time.perf_counter() - t0}
        if refit and hasattr(pred_obj, "collect_features"):
            seed_data = seed_rows(pred_obj, ds)
    say(f"flight 2/2: same trajectory, feedforward from {predictor}")
    refit = refit and hasattr(pred_obj, "new_readout")
    ff = fly_once(scene, duration_s, pred_obj, True, out, "ff", seed, trajectory, predictor_name=predictor,
                  progress=progress_factory("ff"), refit=refit, seed_data=seed_data, flowsim_args=flowsim_args,
                  refit_kw=refit_kw, flight_kw=flight_kw)
    say(f"  altitude RMSE {ff['rmse_m'] * 100:.2f} cm ({ff['wall_s']:.1f} s wall)")
    reduction = 1.0 - ff["rmse_m"] / base["rmse_m"] if base["rmse_m"] > 0 else math.nan
    return {
        "scene": scene,
        "trajectory": trajectory,
        "duration_s": duration_s,
        "predictor": predictor,
        "refit_in_flight": refit,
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
    lines = [
        f"{r['scene']} scene, {r['trajectory']} trajectory, {r['duration_s']:g} s, feedforward from '{r['predictor']}'",
        f"{'':<{w}}  {'no ff':>10}  {'with ff':>10}",
    ]
    for name, x, y, fmt in rows:
        fx = fmt.format(x) if math.isfinite(x) else "-"
        fy = fmt.format(y) if math.isfinite(y) else "-"
        lines.append(f"{name:<{w}}  {fx:>10}  {fy:>10}")
    lines.append(f"altitude RMSE reduced by {r['rmse_reduction'] * 100:.1f} %")
    lines.append(f"datasets: {a['dataset']}, {b['dataset']}")
    if "plot" in r:
        lines.append(f"plot: {r['plot']}")
    return "\n".join(lines)


def print_result(r: dict, as_json: bool) -> None:
    if as_json:
        print(json.dumps(r, indent=2, default=float))
    else:
        print(format_table(r))
