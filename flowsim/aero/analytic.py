"""Analytic residual models from the references in aero-and-lbm.md.

:class:`ProximityResidual` adds, rotor by rotor (each rotor's own clearance
to the floor, the roof and the nearest side wall, so tilt matters):

- **ground effect**, Sanchez-Cuevas, Heredia & Ollero 2017, the multirotor
  form with the P600's rotor spacings (K_b = 0.5 as used for a P600);
- **ceiling suction**, the form of Hsiao & Chirarattananon 2019,
  ``T/T0 = 1 / (1 - (1/k1) (R / c)^2)``; their coefficients were not
  verified here, k1 = 6 is chosen so that the rise one rotor radius under the
  roof is 20 % (the same order as the ground effect at z = R);
- **side walls**, a thrust loss ``1 - a_w exp(-(w - R)/R)`` with a_w = 0.09,
  chosen so that a rotor 1.5 R from a wall loses 5.5 %: two walls then give
  the 93 % measured between two walls and the ground (Aeronautical Journal
  2025, h = 2.5 R, 1.5 R from each wall) once the ground effect is counted;

and two terms that make the residual depend on the recent past, not only
on the current state:

- **dynamic inflow**: at fixed rotor speed a climb raises the inflow and
  lowers the thrust (momentum theory, ``dT/T ~ -k_v v_z / v_i``); the inflow
  follows the climb rate through a first-order lag ``tau_inflow``;
- **wake recirculation**: near a floor (more so in a duct or under a roof)
  the re-ingested wake lowers the thrust with the delay of the wake's trip
  down and back, ``tau_r = 2 h / v_i + 0.1 s``, driven by the thrust of that
  earlier time; descending into the own wake adds buffeting;

plus an unsteady part (Ornstein–Uhlenbeck, seeded) whose amplitude grows
with proximity and descent rate. The LBM issue replaces these curves with a
model derived from the flow; the interface stays the same.
"""
from __future__ import annotations

import math

import numpy as np

from flightcore.ground_effect import sanchez_cuevas_ratio
from flightcore.scenes import Scene
from flowsim.vehicle.params import (
    P600,
    ROTOR_SPACING_ADJACENT_M,
    ROTOR_SPACING_OPPOSITE_M,
    induced_velocity_hover_m_s,
)
from .base import AeroInput, ResidualModel


def ceiling_ratio(c_m: float, R: float, k1: float = 6.0) -> float:
    """Thrust ratio under a ceiling at distance ``c_m`` above the rotor,
    held at its value one rotor radius under the roof (1.2) closer in."""
    c = max(c_m, R)
    return 1.0 / (1.0 - (R / c) ** 2 / k1)


def wall_ratio(w_m: float, R: float, a_w: float = 0.09) -> float:
    """Thrust ratio of a rotor whose hub is ``w_m`` from a side wall."""
    if not math.isfinite(w_m):
        return 1.0
    return 1.0 - a_w * math.exp(-max(w_m - R, 0.0) / R)


def ground_ratio(h_m: float, R: float, K_b: float) -> float:
    """Sanchez-Cuevas ratio, finite down to the rotor touching the floor."""
    if not math.isfinite(h_m):
        return 1.0
    h = max(h_m, 0.5 * R)
    if h > 20 * R:
        return 1.0
    return float(sanchez_cuevas_ratio(h, R, ROTOR_SPACING_ADJACENT_M, ROTOR_SPACING_OPPOSITE_M, K_b))


class ProximityResidual(ResidualModel):
    """Ground, ceiling and wall effects plus wake memory and unsteadiness."""

    name = "analytic"

    def __init__(
        self,
        params: dict = P600,
        K_b: float = 0.5,
        k_ceiling: float = 6.0,
        a_wall: float = 0.09,
        k_inflow: float = 0.08,  # thrust loss per unit v_z / v_i
        tau_inflow_s: float = 0.25,
        k_recirc: float = 0.10,  # fraction of thrust re-ingested at h = R
        unsteady_frac: float = 0.012,  # OU std / thrust, free air
        tau_unsteady_s: float = 0.12,
        seed: int | None = 0,
    ):
        self.R = float(params["rotor_radius_m"])
        self.v_i = induced_velocity_hover_m_s(params)
        self.K_b = K_b
        self.k_ceiling = k_ceiling
        self.a_wall = a_wall
        self.k_inflow = k_inflow
        self.tau_inflow_s = tau_inflow_s
        self.k_recirc = k_recirc
        self.unsteady_frac = unsteady_frac
        self.tau_unsteady_s = tau_unsteady_s
        self.reset(seed)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.vz_inflow = 0.0  # lagged climb rate the inflow has adapted to
        self.recirc_N = 0.0  # lagged recirculation force
        self.ou = np.zeros(3)  # unsteady part, unit variance per axis
        self.last = {}

    def step(self, inp: AeroInput, scene: Scene, dt_s: float) -> np.ndarray:
        R = self.R
        T = np.asarray(inp.rotor_thrust_N, dtype=float)
        T_sum = float(T.sum())
        static = 0.0
        h_min = math.inf
        confinement = 0.0
        # Python floats, not numpy scalars: the same arithmetic, a fraction of the cost
        rotor_pos = np.asarray(inp.rotor_pos_enu_m, dtype=float).tolist()
        T_i = T.tolist()
        for i in range(4):
            x, y, z = rotor_pos[i]
            down, up, side = scene.clearances(x, y, z)
            eta = ground_ratio(down, R, self.K_b)
            if math.isfinite(up):
                eta *= ceiling_ratio(up, R, self.k_ceiling)
            eta *= wall_ratio(side, R, self.a_wall)
            static += (eta - 1.0) * T_i[i]
            h_min = min(h_min, down)
            # walls and roof keep the wake in: more of it comes back
            c = 0.0
            if math.isfinite(up):
                c += math.exp(-up / (4 * R))
            if math.isfinite(side):
                c += math.exp(-side / (4 * R))
            confinement = max(confinement, c)

        vz = float(inp.vel_enu_m_s[2])
        # dynamic inflow: thrust loss in climb, gain in descent, lagged
        a = dt_s / (self.tau_inflow_s + dt_s)
        self.vz_inflow += a * (vz - self.vz_inflow)
        inflow = -self.k_inflow * (self.vz_inflow / self.v_i) * T_sum

        # recirculation: the wake's round trip to the floor sets the delay
        if math.isfinite(h_min):
            hn = max(h_min, 0.5 * R) / R
            target = -self.k_recirc * T_sum * math.exp(-(hn - 1.0) / 3.0) * (1.0 + 1.5 * confinement)
            tau_r = 2.0 * max(h_min, 0.5 * R) / self.v_i + 0.1
        else:
            target, tau_r = 0.0, 1.0
        b = dt_s / (tau_r + dt_s)
        self.recirc_N += b * (target - self.recirc_N)

        # unsteady part: OU noise, stronger near surfaces and in descent
        e = dt_s / self.tau_unsteady_s
        self.ou += -e * self.ou + math.sqrt(2.0 * e) * self.rng.standard_normal(3)
        prox = math.exp(-(h_min / R - 1.0) / 2.0) if math.isfinite(h_min) else 0.0
        descent = max(-self.vz_inflow / self.v_i - 0.2, 0.0)
        sigma = self.unsteady_frac * T_sum * (1.0 + 3.0 * min(prox, 2.0) + 4.0 * descent + confinement)
        f = np.empty(3)
        f[0] = 0.3 * sigma * self.ou[0]
        f[1] = 0.3 * sigma * self.ou[1]
        f[2] = static + inflow + self.recirc_N + sigma * self.ou[2]
        self.last = {
            "static_N": static,
            "inflow_N": inflow,
            "recirc_N": self.recirc_N,
            "unsteady_N": sigma * self.ou[2],
        }
        return f
