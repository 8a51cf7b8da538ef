"""flowsim's compiled hot path computes what the plain formulas compute, bit for bit.

The kernels of :mod:`flowsim._kernels` stand in for the numpy formulas of
:mod:`flowsim.lbm.reduced` at 100 Hz; here each is checked against its
formula on seeded inputs (edge cases included), then a short seeded flight
with the reduced residual is flown once on the kernels and once on the
plain formulas and must come out identical.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore.scenes import get_scene
from flowsim import _kernels
from flowsim.lbm.reduced import DEFAULT_PATH, ReducedLBMResidual, load_default, load_tables, multilinear, wall_direction


def _grid(rng, shape, trailing=()):
    axes = [np.concatenate([[0.0], np.cumsum(rng.uniform(0.1, 1.0, n - 1))]) for n in shape]
    return axes, rng.normal(size=tuple(shape) + tuple(trailing))


@pytest.mark.parametrize("shape,trailing", [((5, 4, 3), ()), ((5, 4, 3), (3,)), ((6, 7), ()), ((4, 1, 3), ())])
def test_packed_multilinear_is_the_numpy_formula(shape, trailing):
    rng = np.random.default_rng(3)
    axes, values = _grid(rng, shape, trailing)
    hi = np.array([a[-1] for a in axes])
    q = rng.uniform(-0.3, 1.3, size=(200, len(shape))) * hi  # inside, outside, on nodes below
    q[:10] = np.array([a[rng.integers(len(a))] for a in axes for _ in range(10)]).reshape(len(shape), 10).T
    got = _kernels.PackedGrid(axes, values)(q)
    np.testing.assert_array_equal(got, multilinear(axes, values, q))


def test_inverse_clearances_is_coords():
    model = load_default(seed=0)
    rng = np.random.default_rng(4)
    cl = rng.uniform(-0.05, 2.0, size=(300, 3))
    cl[rng.random(cl.shape) < 0.2] = math.inf
    cl[:5] = [[0.0, 0.0, 0.0], [1e-12, 1e-12, 1e-12], [math.nan, math.inf, -1.0], [-math.inf, 1.0, 0.3], [1e9, 1e-3, 5.0]]
    got = _kernels.inverse_clearances(cl, model.R, model._ax_max)
    np.testing.assert_array_equal(got, model.coords(cl[:, 0], cl[:, 1], cl[:, 2]))


def _wall_direction_plain(scene, p_enu_m, eps_m=1e-3):
    """wall_direction as it was written on 2-vectors (before 2026-12-23)."""
    x, y, z = (float(v) for v in p_enu_m)
    g = np.array([scene.clearances(x + eps_m, y, z)[2] - scene.clearances(x - eps_m, y, z)[2],
                  scene.clearances(x, y + eps_m, z)[2] - scene.clearances(x, y - eps_m, z)[2]]) / (2 * eps_m)
    n = float(np.hypot(*g)) if np.isfinite(g).all() else 0.0
    return -g / n if n > 1e-6 else np.zeros(2)


@pytest.mark.parametrize("scene", ["duct", "confined", "low-culvert"])
def test_wall_direction_is_the_vector_formula(scene):
    sc = get_scene(scene)
    rng = np.random.default_rng(5)
    pts = np.array(sc.start_enu_m) + rng.uniform(-0.8, 0.8, size=(200, 3))
    for p in pts:
        np.testing.assert_array_equal(wall_direction(sc, p), _wall_direction_plain(sc, p))


def _fly(scene: str, residual, seconds: float = 3.0) -> np.ndarray:
    from flowsim.headless import fly_offboard
    from flowsim.autopilot.position_control import Setpoint
    from flowsim.sim import Simulation

    sim = Simulation(scene, residual=residual, seed=0)
    start = sim.pos_enu_m.copy()
    rows = []

    def setpoint(t):
        return Setpoint(pos_enu_m=start + np.array([0.3 * math.sin(0.9 * t), 0.15 * math.sin(1.3 * t),
                                                    0.5 + 0.3 * math.sin(2.0 * t)]),
                        vel_enu_m_s=np.full(3, np.nan), yaw_rad=math.pi / 2)

    def record(sim, s):
        rows.append(np.concatenate([sim.state, s.residual_true_enu_N, s.pos_enu_m, [s.thrust_norm]]))

    fly_offboard(sim, setpoint, seconds, arm_at_s=1.0, on_tick=record)
    assert sim.commander.armed and not sim.commander.landed
    return np.array(rows)


class _PlainReduced(ReducedLBMResidual):
    """The reduced residual on the plain numpy formulas: its tables through
    :func:`multilinear`, its step as written before the kernels (2026-12-23)."""

    def __init__(self, tables, seed=0):
        super().__init__(tables, seed=seed)
        for name in ("_eta", "_eta_thrust", "_sigma", "_lat"):
            g = getattr(self, name)
            axes = np.split(g.ax_all, g.ax_off[1:])
            values = g.vals.reshape(g.grid_shape + g.trailing)
            setattr(self, name, lambda q, axes=axes, values=values: multilinear(axes, values, q))

    def step(self, inp, scene, dt_s):
        T = np.maximum(np.asarray(inp.rotor_thrust_N, dtype=float), 0.0)
        T_sum = float(T.sum())
        cl = np.array([scene.clearances(*p) for p in np.asarray(inp.rotor_pos_enu_m, dtype=float)])
        q = self.coords(cl[:, 0], cl[:, 1], cl[:, 2])
        eta = np.asarray(self._eta(q))
        target = float(((eta - 1.0) * T).sum())
        if self.S_lag is None:
            self.S_lag = target
        a = 1.0 - math.exp(-dt_s / self.flight_tau) if self.flight_tau > 0 else 1.0
        self.S_lag += a * (target - self.S_lag)
        static = self.S_lag + self.flight_k_vz * float(inp.vel_enu_m_s[2]) / self.v_i * T_sum
        tau, gain = self.dynamics_at(float(q[:, 0].mean()))
        if self.T_lag is None:
            self.T_lag = T_sum
        self.T_lag += (1.0 - math.exp(-dt_s / tau)) * (T_sum - self.T_lag)
        dyn = gain * (T_sum - self.T_lag)
        f = np.array([0.0, 0.0, static + dyn])
        lateral = np.zeros(2)
        if self._lat is not None and np.isfinite(cl[:, 2]).any():
            pos = np.asarray(inp.rotor_pos_enu_m, dtype=float)
            with np.errstate(divide="ignore"):
                w_inv = np.where(cl[:, 2] > 0, self.R / np.maximum(cl[:, 2], 1e-9), np.inf)
            l = np.asarray(self._lat(np.column_stack([q[:, 0], np.clip(w_inv, 0.0, self._lat_max)])))
            for i in range(len(T)):
                if l[i] != 0.0 and np.isfinite(cl[i, 2]):
                    lateral += l[i] * T[i] * _wall_direction_plain(scene, pos[i])
            f[:2] += lateral
        if self.unsteady:
            phi = math.exp(-dt_s / self.tau_u)
            self.ou = phi * self.ou + math.sqrt(1.0 - phi * phi) * self.rng.standard_normal(3)
            sigma = np.asarray(self._sigma(q.mean(axis=0)[None, :])).reshape(3)
            f += sigma * T_sum * self.ou
        return f


@pytest.mark.parametrize("scene", ["duct", "confined"])
def test_flight_on_kernels_is_the_flight_on_plain_formulas(scene):
    fast = _fly(scene, load_default(seed=0))
    slow = _fly(scene, _PlainReduced(load_tables(DEFAULT_PATH), seed=0))
    assert np.abs(fast[:, 17:20]).max() > 0.1  # the residual really acted
    np.testing.assert_array_equal(fast, slow)
