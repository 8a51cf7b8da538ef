"""A :class:`~flowsim.sim.Simulation` built the way the ``flowsim`` program builds it.

One place for the scene, the parameters a roofed scene gets, the residual
model and the sensor noise, so that a headless or batched flight
(:mod:`flowsim.batch`) is the vehicle the MAVLink SITL flies with the same
flags, and a test can check that it flies the same.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

from flightcore.scenes import Scene, get_scene
from flowsim.vehicle.params import P600

from .autopilot.params import PARAMS, ParamStore
from .sim import SensorNoise, Simulation

RESIDUALS = ("analytic", "reduced", "none", "lbm")


class BuildError(ValueError):
    """A simulation that cannot be built as asked (the message says why)."""


def scene_started_at_y(scene: Scene, y_m: float) -> Scene:
    """``scene`` with its take-off point moved to ENU y = ``y_m``; refuses a
    point where a rotor would touch a wall of the scene's duct."""
    if not math.isfinite(y_m):
        raise ValueError(f"must be finite, got {y_m}")
    x0, _, z0 = scene.start_enu_m
    moved = dataclasses.replace(scene, start_enu_m=(x0, float(y_m), z0))
    z_check = scene.z_min_m  # the lowest height trajectories use
    for hub in P600["rotor_pos_body_m"]:
        side = moved.clearances(x0 + hub[0], y_m + hub[1], z_check + hub[2])[2]
        if not side > P600["rotor_radius_m"]:
            raise ValueError(f"a rotor at y = {y_m + hub[1]:.2f} m would be within one rotor radius of the "
                             f"{scene.name} scene's wall")
    return moved


# Parameters that PX4 gives in metres above home and whose defaults (a
# 2.5 m take-off, a 60 m return) would fly into the roof of a low scene.
_ROOF_FITTED = ("MIS_TAKEOFF_ALT", "RTL_RETURN_ALT", "RTL_DESCEND_ALT")


def scene_fitted_params(scene: Scene, given: set[str]) -> dict[str, float]:
    """Heights a user of PX4 would set for a scene with a roof, as an airframe
    file for a low room would: MIS_TAKEOFF_ALT, RTL_RETURN_ALT and
    RTL_DESCEND_ALT capped so the vehicle stays within the scene's flight band
    (its ``z_max_m``, measured from where it stands). Parameters the user gave
    with --param are left alone; a scene without a roof changes nothing."""
    _, up, _ = scene.clearances(*scene.start_enu_m)
    if not math.isfinite(up):
        return {}
    home_z = scene.floor_z_m + P600["landed_com_height_m"] if scene.floor_z_m is not None else scene.start_enu_m[2]
    cap = round(scene.z_max_m - home_z, 2)
    return {n: cap for n in _ROOF_FITTED if n not in given and PARAMS[n].default > cap}


def make_residual(name: str, seed: int, reduced_model: Path | None = None):
    """The residual-force model ``name`` (one of :data:`RESIDUALS`), seeded."""
    if name == "none":
        from .aero.base import NoResidual

        return NoResidual()
    if name == "analytic":
        from .aero.analytic import ProximityResidual

        return ProximityResidual(seed=seed)
    if name == "reduced":
        from .lbm.reduced import DEFAULT_PATH, ReducedLBMResidual, ReducedModelFileError

        try:
            return ReducedLBMResidual.from_file(reduced_model or DEFAULT_PATH, seed=seed)
        except ReducedModelFileError as exc:
            raise BuildError(str(exc)) from None
    if name == "lbm":
        try:
            from .lbm.coupling import LBMResidual
        except ImportError as exc:
            raise BuildError(f"--residual lbm is not available: the live LBM coupling is not built yet ({exc})") from None
        return LBMResidual(seed=seed)
    raise BuildError(f"unknown residual model {name!r} (one of {', '.join(RESIDUALS)})")


def build_simulation(
    scene: Scene | str = "confined",
    *,
    seed: int = 0,
    residual: str = "reduced",
    reduced_model: Path | None = None,
    sensor_noise: float = 1.0,
    params: dict[str, float] | None = None,
    sysid: int = 1,
    start_y_m: float | None = None,
) -> Simulation:
    """The Simulation that ``flowsim --scene SCENE --seed SEED --residual
    RESIDUAL --sensor-noise K --param NAME=VALUE ... --sysid N --start-y Y``
    flies (flowsim's defaults are these defaults)."""
    sc = get_scene(scene) if isinstance(scene, str) else scene
    if start_y_m is not None:
        sc = scene_started_at_y(sc, start_y_m)
    if not (math.isfinite(sensor_noise) and sensor_noise >= 0):
        raise BuildError(f"sensor noise scale must be a finite number >= 0, got {sensor_noise}")
    given = dict(params or {})
    store = ParamStore(given)
    store.set("MAV_SYS_ID", sysid)
    for name, value in scene_fitted_params(sc, set(given)).items():
        store.set(name, value)
    return Simulation(sc, residual=make_residual(residual, seed, reduced_model), params=store, seed=seed,
                      sensor_noise=SensorNoise().scaled(sensor_noise))
