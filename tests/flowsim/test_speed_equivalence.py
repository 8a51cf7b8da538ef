"""flowsim's compiled hot path computes what the plain formulas compute, bit for bit.

The kernels of :mod:`flowsim._kernels` stand in for the numpy formulas of
:mod:`flowsim.lbm.reduced` (and the scenes' geometry) at 100 Hz, and
:func:`flowsim.autopilot.position_control.control_law` for the numpy
position controller; here each is checked against its formula on seeded
inputs (edge cases included), then a short seeded flight with the reduced
residual is flown once on the kernels and once on the plain formulas and
must come out identical.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore.scenes import SCENES, Duct, Scene, get_scene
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

    def reset(self, seed=None):
        super().reset(seed)
        self.S_lag = self.T_lag = None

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


@pytest.mark.parametrize("scene", ["duct", "confined", "low-culvert"])
def test_flight_on_kernels_is_the_flight_on_plain_formulas(scene):
    fast = _fly(scene, load_default(seed=0))
    slow = _fly(scene, _PlainReduced(load_tables(DEFAULT_PATH), seed=0))
    assert np.abs(fast[:, 17:20]).max() > 0.1  # the residual really acted
    np.testing.assert_array_equal(fast, slow)


_EXTRA_SCENES = [
    Scene("free", "", ground_z_m=None),
    Scene("ceiling-only", "", ground_z_m=None, ceiling_z_m=2.0),
    Scene("pipe-off-axis", "", ground_z_m=-0.5, ceiling_z_m=3.1, duct=Duct("round", y_c_m=0.4, z_c_m=1.1,
                                                                           half_width_m=0.9)),
]


@pytest.mark.parametrize("scene", sorted(SCENES) + _EXTRA_SCENES, ids=lambda s: s if isinstance(s, str) else s.name)
def test_packed_scene_clearances_are_the_scene_s(scene):
    sc = get_scene(scene) if isinstance(scene, str) else scene
    geom = _kernels.pack_scene(sc)
    rng = np.random.default_rng(6)
    pts = np.array(sc.start_enu_m) + rng.uniform(-2.0, 3.5, size=(2000, 3))  # inside, in and behind the walls
    for x, y, z in pts.tolist():
        assert _kernels.scene_clearances(geom, x, y, z) == sc.clearances(x, y, z)


def test_interp1_is_numpy_interp():
    rng = np.random.default_rng(7)
    xp = np.concatenate([[0.0], np.cumsum(rng.uniform(0.05, 1.0, 6))])
    fp = rng.normal(size=len(xp))
    xs = np.concatenate([rng.uniform(-1.0, xp[-1] + 1.0, 500), xp, [math.nan, -math.inf, math.inf]])
    got = np.array([_kernels.interp1(x, xp, fp) for x in xs])
    np.testing.assert_array_equal(got, np.interp(xs, xp, fp))


def _law_plain(p, state, sp, pos, vel, dt_s, landed, yaw_rad):
    """PositionController.update as written in numpy before the compiled law
    (2026-12-24), its norms as sums of squares (the compiled law's; numpy's
    own go through BLAS); ``state``: [vel_int, prev_vel, hover_thrust]."""
    vel_int, prev_vel, ht = state
    pos_gain = np.array([p["MPC_XY_P"], p["MPC_XY_P"], p["MPC_Z_P"]])
    vp = np.array([p["MPC_XY_VEL_P_ACC"], p["MPC_XY_VEL_P_ACC"], p["MPC_Z_VEL_P_ACC"]])
    vi = np.array([p["MPC_XY_VEL_I_ACC"], p["MPC_XY_VEL_I_ACC"], p["MPC_Z_VEL_I_ACC"]])
    vd = np.array([p["MPC_XY_VEL_D_ACC"], p["MPC_XY_VEL_D_ACC"], p["MPC_Z_VEL_D_ACC"]])
    vel_ff = np.where(np.isfinite(sp.vel_enu_m_s), sp.vel_enu_m_s, 0.0)
    pos_err = np.where(np.isfinite(sp.pos_enu_m), sp.pos_enu_m - pos, 0.0)
    vel_sp = vel_ff + pos_gain * pos_err
    has_vel = np.isfinite(sp.pos_enu_m) | np.isfinite(sp.vel_enu_m_s)
    xy = math.sqrt(vel_sp[0] * vel_sp[0] + vel_sp[1] * vel_sp[1])
    if xy > p["MPC_XY_VEL_MAX"]:
        vel_sp[:2] *= p["MPC_XY_VEL_MAX"] / xy
    vel_sp[2] = min(max(vel_sp[2], -p["MPC_Z_VEL_MAX_DN"]), p["MPC_Z_VEL_MAX_UP"])
    acc_ff = np.where(np.isfinite(sp.acc_enu_m_s2), sp.acc_enu_m_s2, 0.0)
    vel_dot = (vel - prev_vel) / dt_s
    prev_vel[:] = vel
    vel_err = np.where(has_vel, vel_sp - vel, 0.0)
    acc_sp = acc_ff + vp * vel_err + vel_int - vd * vel_dot * has_vel
    g = 9.80665
    bz = np.array([acc_sp[0], acc_sp[1], g])
    bz = bz / math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
    tilt_max = math.radians(p["MPC_TILTMAX_AIR"])
    cos_tilt = bz[2]
    if math.acos(min(cos_tilt, 1.0)) > tilt_max:
        h = math.sqrt(bz[0] * bz[0] + bz[1] * bz[1])
        bz[:2] *= math.sin(tilt_max) / h
        bz[2] = math.cos(tilt_max)
        cos_tilt = bz[2]
    thrust = ht * (1.0 + acc_sp[2] / g) / cos_tilt
    thrust_c = min(max(thrust, p["MPC_THR_MIN"]), p["MPC_THR_MAX"])
    if (thrust_c <= p["MPC_THR_MIN"] and vel_err[2] <= 0.0) or (thrust_c >= p["MPC_THR_MAX"] and vel_err[2] >= 0.0):
        vel_err[2] = 0.0
    if landed:
        vel_int[:] = 0.0
    else:
        vel_int += vel_err * vi * dt_s
        vel_int[2] = min(max(vel_int[2], -g), g)
    yaw = sp.yaw_rad if math.isfinite(sp.yaw_rad) else (yaw_rad if math.isfinite(yaw_rad) else 0.0)
    # ControlMath::bodyzToAttitude, then the matrix to the quaternion
    z = bz / math.sqrt(bz[0] * bz[0] + bz[1] * bz[1] + bz[2] * bz[2])
    y_c = np.array([-math.sin(yaw), math.cos(yaw), 0.0])
    x = np.array([y_c[1] * z[2] - y_c[2] * z[1], y_c[2] * z[0] - y_c[0] * z[2], y_c[0] * z[1] - y_c[1] * z[0]])
    n = math.sqrt(x[0] * x[0] + x[1] * x[1] + x[2] * x[2])
    x = np.array([math.cos(yaw), math.sin(yaw), 0.0]) if n < 1e-6 else x / n
    y = np.array([z[1] * x[2] - z[2] * x[1], z[2] * x[0] - z[0] * x[2], z[0] * x[1] - z[1] * x[0]])
    R = np.column_stack([x, y, z])
    q = np.array(rot_to_quat_unnormalised(R))
    if q[0] < 0:
        q = -q
    q = q / math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    yawrate = sp.yawrate_rad_s if math.isfinite(sp.yawrate_rad_s) else 0.0
    return thrust_c, q, yawrate, acc_sp, vel_sp


def rot_to_quat_unnormalised(R):
    # flightcore.rotations.rot_to_quat before its sign flip and normalisation
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        return [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    if R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        return [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    if R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        return [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
    return [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]


def test_compiled_position_control_is_the_numpy_law():
    from flowsim.autopilot.params import ParamStore
    from flowsim.autopilot.position_control import PositionController, Setpoint

    rng = np.random.default_rng(8)
    params = ParamStore()
    ctl = PositionController(params)
    state = [np.zeros(3), np.zeros(3), ctl.hover_thrust]
    for k in range(3000):
        # setpoints near and far (velocity and tilt limits), axes left unset, feedforwards, the yaw unset
        scale = 10.0 ** rng.uniform(-2, 1.5)
        pos_sp = rng.normal(size=3) * scale
        vel_sp = rng.normal(size=3) * scale
        acc_sp = rng.normal(size=3) * scale
        for v in (pos_sp, vel_sp, acc_sp):
            v[rng.random(3) < 0.25] = math.nan
        sp = Setpoint(pos_enu_m=pos_sp, vel_enu_m_s=vel_sp, acc_enu_m_s2=acc_sp,
                      yaw_rad=rng.uniform(-4, 4) if rng.random() < 0.7 else math.nan,
                      yawrate_rad_s=rng.normal() if rng.random() < 0.3 else math.nan)
        pos, vel = rng.normal(size=3), rng.normal(size=3) * 2
        landed = bool(rng.random() < 0.05)
        yaw_now = rng.uniform(-4, 4)
        if k == 1500:
            params.set("MPC_THR_MAX", 0.6)  # a parameter set in flight reaches the compiled law
            params.set("MPC_TILTMAX_AIR", 20.0)
        out = ctl.update(sp, pos, vel, 0.01, landed=landed, yaw_rad=yaw_now)
        ref = _law_plain(params, state, sp, pos, vel, 0.01, landed, yaw_now)
        assert out.thrust_norm == ref[0]
        np.testing.assert_array_equal(out.q_sp_wxyz, ref[1])
        assert out.yawrate_ff_rad_s == ref[2]
        np.testing.assert_array_equal(out.acc_sp_enu_m_s2, ref[3])
        np.testing.assert_array_equal(out.vel_sp_enu_m_s, ref[4])
        np.testing.assert_array_equal(ctl.vel_int, state[0])
    assert ctl.update(Setpoint(pos_enu_m=np.array([0, 0, 50.0])), np.zeros(3), np.zeros(3), 0.01,
                      landed=False).thrust_norm == 0.6


def test_compiled_ned_attitude_is_flightcore_frames():
    from flightcore import frames

    rng = np.random.default_rng(9)
    for k in range(3000):
        q = rng.normal(size=4)
        if k % 3 == 0:  # level, as on the ground: the matrix has zeros, whose signs reach roll and pitch
            q = np.array([math.cos(k), 0.0, 0.0, math.sin(k)])
        q /= np.linalg.norm(q)
        qs = rng.normal(size=4)
        qs /= np.linalg.norm(qs)
        R = frames.rot_enu_flu_to_ned_frd(frames.quat_to_rot(q))
        want = [R, frames.rot_to_quat(R), np.array(frames.euler_ned_frd(R)), frames.quat_enu_flu_to_ned_frd(qs)]
        got = [np.empty((3, 3)), np.empty(4), np.empty(3), np.empty(4)]
        _kernels.ned_frd_attitude(q, qs, *got)
        for g, w in zip(got, want):
            # the quaternions' norms are sums of squares here, BLAS's dot in numpy: allow their last bit
            np.testing.assert_allclose(g, w, rtol=2.3e-16, atol=0)
            assert (np.signbit(g) == np.signbit(w)).all()


def test_physics_computed_during_the_wait_is_the_physics_computed_after_it():
    """flowsim's runner integrates the next tick's physics while it waits for
    the companion (Simulation.prepare_advance): the flight must be the same
    bit for bit, the prepared result taken on every tick where nothing it
    read changed, and thrown away where a command in the wait changed it
    (the arming) or the scene changed."""
    from flowsim.autopilot.position_control import Setpoint
    from flowsim.headless import fly_offboard
    from flowsim.sim import Simulation

    def fly(prepare: bool):
        sim = Simulation("ground", residual=load_default(seed=0), seed=0)
        start = sim.pos_enu_m.copy()
        rows, calls = [], [0]
        integrate = sim._integrate

        def counted(*a):
            calls[0] += 1
            return integrate(*a)

        sim._integrate = counted

        def setpoint(t):
            return Setpoint(pos_enu_m=start + np.array([0.0, 0.0, 0.6 + 0.2 * math.sin(2.0 * t)]),
                            vel_enu_m_s=np.full(3, np.nan), yaw_rad=math.pi / 2)

        def on_tick(s, snap):  # where the runner publishes, then waits
            rows.append(np.concatenate([s.state, s.ctrl, snap.residual_true_enu_N, [snap.thrust_norm]]))
            if prepare:
                s.prepare_advance()

        n = fly_offboard(sim, setpoint, 3.0, arm_at_s=1.2, on_tick=on_tick, scene_changes=[(2.2, "duct")])
        return np.array(rows), calls[0], n

    plain, calls_plain, n = fly(False)
    prepared, calls_prepared, _ = fly(True)
    np.testing.assert_array_equal(prepared, plain)
    assert calls_plain == n
    # once a tick in the wait, and once more where the arming in the wait changed what it read
    assert calls_prepared == n + 1

    # a scene change between the two: the prepared physics is not taken
    sim = Simulation("ground", residual=load_default(seed=0), seed=0)
    sim.control()
    sim.prepare_advance()
    integrate, calls = sim._integrate, []
    sim._integrate = lambda *a: calls.append(1) or integrate(*a)
    sim.set_scene("duct")
    sim.advance()
    assert calls == [1]
