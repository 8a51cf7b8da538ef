"""The companion's pure parts: trajectories, the residual target, the feedforward."""
from __future__ import annotations

import math

import numpy as np
import pytest

from companion.estimator import LateralResidualEstimator, ResidualEstimator
from companion.feedforward import Feedforward
from companion.trajectory import A_MAX_M_S2, AMPS_GROUND_M, FREQS_HZ, V_MAX_M_S, LeadIn, Multisine, RandomWalk, make_trajectory
from flightcore.frames import thrust_axis_enu

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board


def test_multisine_uses_the_paper_frequencies_and_respects_limits_and_band():
    traj = Multisine(AMPS_GROUND_M, z_min_m=0.15, z_max_m=2.0, duration_s=200.0)
    t = np.arange(0, 200, 0.01)
    refs = [traj.at(x) for x in t]
    z = np.array([r.z_up_m for r in refs])
    v = np.array([r.vz_up_m_s for r in refs])
    a = np.array([r.az_up_m_s2 for r in refs])
    assert z.min() == pytest.approx(0.15, abs=1e-6) and z.max() <= 2.0 + 1e-9
    assert np.abs(v).max() <= V_MAX_M_S and np.abs(a).max() <= A_MAX_M_S2
    # derivatives are consistent with the position
    assert np.allclose(np.gradient(z, 0.01)[1:-1], v[1:-1], atol=2e-3)
    spectrum = np.abs(np.fft.rfft(z - z.mean()))
    f = np.fft.rfftfreq(len(z), 0.01)
    peaks = sorted(f[np.argsort(spectrum)[-5:]])
    assert np.allclose(peaks, FREQS_HZ, atol=0.006)


def test_random_walk_stays_in_band_within_limits_and_is_seeded():
    a = RandomWalk(0.0, 10.0, 200.0, seed=4)
    b = RandomWalk(0.0, 10.0, 200.0, seed=4)
    c = RandomWalk(0.0, 10.0, 200.0, seed=5)
    assert np.array_equal(a._z, b._z) and not np.array_equal(a._z, c._z)
    assert a._z.min() >= -0.05 and a._z.max() <= 10.05
    assert np.abs(a._v).max() <= V_MAX_M_S + 1e-9 and np.abs(a._a).max() <= A_MAX_M_S2 + 1e-9
    assert np.ptp(a._z) > 3.0  # it really wanders


def test_lead_in_starts_at_rest_and_joins_the_trajectory():
    inner = Multisine(AMPS_GROUND_M, 0.2, 2.0, 60.0)
    traj = LeadIn(inner, 3.0)
    r0 = traj.at(0.0)
    assert r0.vz_up_m_s == 0.0 and r0.az_up_m_s2 == 0.0 and r0.z_up_m == pytest.approx(inner.at(0).z_up_m)
    assert traj.at(3.5) == inner.at(3.5)
    with pytest.raises(ValueError):
        make_trajectory("zigzag", 0, 1, 10)


def test_residual_target_recovers_a_known_force():
    m, h = 3.3, 0.5
    est = ResidualEstimator(m, h, "velocity")
    dt, delta = 0.01, 2.0  # a 2 N upward residual on top of hover thrust
    vz = 0.0
    out = []
    for k in range(10):
        s = est.sample(k * dt, 1.0, vz, delta / m, 0.5, 1.0)
        out.append(est.update(s))
        vz += delta / m * dt
    assert math.isnan(out[0])
    assert np.allclose(out[1:], delta, atol=1e-9)
    acc = ResidualEstimator(m, h, "accel")
    acc.update(acc.sample(0.0, 1.0, 0.0, delta / m, 0.5, 1.0))
    assert acc.update(acc.sample(0.01, 1.0, 0.0, delta / m, 0.5, 1.0)) == pytest.approx(delta)
    # a gap in the telemetry gives no target rather than a wrong one
    assert math.isnan(est.update(est.sample(5.0, 1.0, 0.0, 0.0, 0.5, 1.0)))
    assert math.isnan(est.update(est.sample(5.01, 1.0, math.nan, 0.0, 0.5, 1.0)))


def test_motor_lag_aware_target_sees_no_residual_in_a_thrust_step():
    """Free air, no residual: the command steps up 20 % and the motors follow
    with a 30 ms lag (integrated finely here). The paper's target shows a
    spurious negative residual of -tau dT/dt; with motor_tau_s it stays ~0."""
    m, h, tau, dt = 3.3, 0.5, 0.03, 0.01
    g = 9.80665
    paper = ResidualEstimator(m, h, "velocity")
    lagged = ResidualEstimator(m, h, "velocity", motor_tau_s=tau)
    vz, T_act, sub = 0.0, m * g, 100
    r_paper, r_lag = [], []
    for k in range(40):
        u = h if k < 10 else 1.2 * h  # normalised command, held over the tick
        for est, out in ((paper, r_paper), (lagged, r_lag)):
            out.append(est.update(est.sample(k * dt, 1.0, vz, 0.0, u, 1.0)))
        T_cmd = u / h * m * g
        for _ in range(sub):  # the vehicle: motors lag the command, no residual force
            T_act += (T_cmd - T_act) * (1 - math.exp(-dt / sub / tau))
            vz += (T_act / m - g) * dt / sub
    r_paper, r_lag = np.array(r_paper[1:]), np.array(r_lag[1:])
    assert r_paper.min() < -3.0  # the step looks like a 3+ N downward residual
    assert np.abs(r_lag).max() < 0.05
    with pytest.raises(ValueError):
        ResidualEstimator(m, h, motor_tau_s=-0.01)


def test_lateral_residual_from_a_tilted_thrust():
    """Beyond the paper: across world x/y. Level, the thrust has no horizontal
    part; rolled by phi (right wing down, facing north) it pushes east (ENU
    +x), so a vehicle that holds still while tilted is being pushed back by a
    residual force of T sin(phi) the other way."""
    level = thrust_axis_enu((1.0, 0.0, 0.0, 0.0))
    assert level == pytest.approx([0.0, 0.0, 1.0])
    phi = 0.1
    q_roll = (math.cos(phi / 2), math.sin(phi / 2), 0.0, 0.0)  # roll about the FRD x (north) axis
    b = thrust_axis_enu(q_roll)
    # right wing down, facing north: the thrust tilts east (ENU +x)
    assert b == pytest.approx([math.sin(phi), 0.0, math.cos(phi)], abs=1e-12)
    m, h, g = 3.3, 0.5, 9.80665
    est = LateralResidualEstimator(m, h)
    thrust = h / math.cos(phi)  # enough to hold the height while tilted
    T = thrust / h * m * g
    f_tilt = est.thrust_xy_N(thrust, b)
    assert f_tilt == pytest.approx((T * math.sin(phi), 0.0), abs=1e-9)
    assert math.isnan(est.update(0.0, 0.0, 0.0, thrust, f_tilt)[0])  # first tick: nothing to difference
    assert est.update(0.01, 0.0, 0.0, thrust, f_tilt) == pytest.approx((-T * math.sin(phi), 0.0), abs=1e-9)
    # accelerating east at 0.2 m/s^2 with a level thrust: a residual of m a pushed it
    est.reset()
    level_f = est.thrust_xy_N(h, level)
    est.update(1.0, 0.0, 0.0, h, level_f)
    assert est.update(1.01, 0.002, 0.0, h, level_f) == pytest.approx((m * 0.2, 0.0))
    # a gap, or a NaN attitude: no target
    assert np.isnan(est.update(1.5, 0.0, 0.0, h, level_f)).all()
    assert np.isnan(est.update(1.51, 0.0, 0.0, h, est.thrust_xy_N(h, thrust_axis_enu((math.nan, 0.0, 0.0, 0.0))))).all()
    with pytest.raises(ValueError):
        LateralResidualEstimator(m, h, motor_tau_s=-1.0)


def test_feedforward_sign_clamp_rate_limit_nan_and_stale_ramp():
    ff = Feedforward(3.3, max_fraction_of_weight=0.3, rate_limit_m_s3=100.0, stale_ramp_s=0.1)
    # an upward residual needs less thrust: negative (downward) feedforward
    for _ in range(100):
        a = ff.update(3.3, 0.01)
    assert a == pytest.approx(-1.0)
    # clamp at 30 % of g
    for _ in range(100):
        a = ff.update(-1000.0, 0.01)
    assert a == pytest.approx(0.3 * 9.80665)
    # rate limit: at most 1 m/s^2 per 10 ms tick
    b = ff.update(0.0, 0.01)
    assert a - b == pytest.approx(1.0)
    # NaN is no prediction: the feedforward goes towards zero, never NaN
    for _ in range(10):
        c = ff.update(math.nan, 0.01)
    assert c == 0.0 and ff.rejected == 10
    # stale telemetry: gone within the ramp time
    for _ in range(100):
        ff.update(-30.0, 0.01)
    assert ff.acc_up_m_s2 > 2.9
    for _ in range(10):
        ff.decay(0.01)
    assert ff.acc_up_m_s2 == 0.0


def test_the_latency_ring_keeps_the_newest_in_order_and_does_not_grow():
    from companion.ring import FloatRing

    r = FloatRing(4)
    nbytes = r._buf.nbytes
    for x in range(3):
        r.append(float(x))
    assert list(r.values()) == [0.0, 1.0, 2.0] and len(r) == 3
    for x in range(3, 10):
        r.append(float(x))
    assert list(np.asarray(r)) == [6.0, 7.0, 8.0, 9.0] and len(r) == 4
    assert r._buf.nbytes == nbytes
    with pytest.raises(ValueError):
        FloatRing(0)
