"""Free-slip and wall-function walls (LBMSolver boundaries "slip" and
"wall-function") against what they must do in a force-driven channel, and
the log law they use."""
import numpy as np
import pytest

from flowsim.lbm.solver import LBMSolver, friction_velocity, reichardt_u_plus

CHANNEL = {"x-": "periodic", "x+": "periodic"}


def _channel(kind: str, streaming: str, shape=(6, 12), nu=0.05, force=1e-6) -> LBMSolver:
    walls = ("y-", "y+") if len(shape) == 2 else ("z-", "z+")
    faces = dict(CHANNEL, **{w: kind for w in walls})
    if len(shape) == 3:
        faces.update({"y-": "periodic", "y+": "periodic"})
    sim = LBMSolver(shape, nu, boundaries=faces, streaming=streaming)
    sim.force[..., 0] = force
    return sim


@pytest.mark.parametrize("streaming", ["aa", "pull"])
@pytest.mark.parametrize("shape", [(6, 12), (5, 4, 8)])
def test_a_free_slip_channel_accelerates_as_a_plug(streaming, shape):
    # no wall stress at all: every cell gains F per step, the profile stays flat
    sim = _channel("slip", streaming, shape)
    m0 = sim.mass()
    n = 801
    sim.step(n)
    ux = sim.velocity()[..., 0]
    assert np.ptp(ux) < 1e-5 * ux.mean()  # float32 rounding
    assert ux.mean() == pytest.approx(1e-6 * n, rel=2e-3)
    assert sim.mass() == pytest.approx(m0, abs=1e-5)
    # against a no-slip channel, which loses momentum to its walls
    wall = _channel("wall", streaming, shape)
    wall.step(n)
    assert wall.velocity()[..., 0].mean() < 0.7 * ux.mean()


@pytest.mark.parametrize("streaming", ["aa", "pull"])
def test_a_wall_function_channel_balances_the_drive_with_its_wall_stress(streaming):
    # steady state: the force on the column (F H) is carried by the two walls
    sim = _channel("wall-function", streaming)
    sim.step(4001)
    assert sim.wall_stress_mean == pytest.approx(1e-6 * 12 / 2, rel=2e-3)
    # laminar here (y+ < 1 at the first cell): the law is u+ = y+, the same
    # wall shear as halfway bounce-back, so the profiles nearly agree
    wall = _channel("wall", streaming)
    wall.step(4001)
    u_wf, u_wall = sim.velocity()[..., 0].mean(axis=0), wall.velocity()[..., 0].mean(axis=0)
    assert np.abs(u_wf - u_wall).max() < 0.03 * u_wall.max()


def test_the_wall_stress_follows_the_log_law_in_a_fast_flow():
    # a uniform fast flow over wall-function walls at low viscosity: the
    # stress each wall cell feels is Reichardt's at its speed, and the flow
    # loses exactly that momentum per step
    nu = 1e-6
    sim = LBMSolver((4, 10), nu, boundaries=dict(CHANNEL, **{"y-": "wall-function", "y+": "wall-function"}))
    u0 = 0.05
    sim.set_equilibrium(u=np.broadcast_to([u0, 0.0], (4, 10, 2)).copy())
    p0 = sim.velocity()[..., 0].sum()
    sim.step(1)
    u_tau = friction_velocity(np.array([u0]), 0.5, nu)[0]
    assert u0 / u_tau == pytest.approx(reichardt_u_plus(0.5 * u_tau / nu), rel=1e-5)
    lost = p0 - sim.velocity()[..., 0].sum()
    assert lost == pytest.approx(2 * 4 * u_tau**2, rel=0.02)  # two walls of 4 cells
    assert 500 < 0.5 * u_tau / nu < 5000  # in the log layer, where the lattice cannot resolve the wall


def test_each_wall_of_a_corner_shears_with_its_own_tangential_velocity():
    # a square duct (walls y-, y+, z-, z+) with a flow along x and across z:
    # the z walls see the x component only, the y walls both; the x momentum
    # lost in one step is their log-law stresses' x components, corner cells
    # (on two walls) included once per wall
    nu, u0, w0 = 1e-6, 0.02, 0.1
    walls = {f: "wall-function" for f in ("y-", "y+", "z-", "z+")}
    sim = LBMSolver((4, 6, 6), nu, boundaries=dict(CHANNEL, **walls))
    sim.set_equilibrium(u=np.broadcast_to([u0, 0.0, w0], (4, 6, 6, 3)).copy())
    p0 = sim.velocity()[..., 0].sum()
    sim.step(1)
    speed_y_walls = np.hypot(u0, w0)
    ut_z, ut_y = friction_velocity(np.array([u0, speed_y_walls]), 0.5, nu)
    expected = 2 * 4 * 6 * ut_z**2 + 2 * 4 * 6 * ut_y**2 * u0 / speed_y_walls
    assert p0 - sim.velocity()[..., 0].sum() == pytest.approx(expected, rel=0.01)


def test_a_new_state_gets_its_wall_stress_at_the_next_step():
    # the live coupling hands a moved box its flow with set_populations; the
    # box must not run on the stress of the flow it held before (here: at
    # rest, none) until the update interval has passed
    faces = dict(CHANNEL, **{"y-": "wall-function", "y+": "wall-function"})
    moving = LBMSolver((4, 10), 1e-6, boundaries=faces)
    moving.set_equilibrium(u=np.broadcast_to([0.05, 0.0], (4, 10, 2)).copy())
    moved = LBMSolver((4, 10), 1e-6, boundaries=faces)
    moved.step(3)  # its stress taken at the first of these steps: zero
    assert moved.wall_stress_mean == 0.0
    moved.set_populations(moving.f)
    moved.step(1)
    assert moved.wall_stress_mean > 0


def test_reichardt_profile_and_its_inverse():
    y_plus = np.array([0.1, 1.0, 5.0, 30.0, 300.0, 3000.0])
    u_plus = reichardt_u_plus(y_plus)
    assert u_plus[0] == pytest.approx(0.1, rel=0.02)  # viscous sublayer
    # log law: Reichardt tends to ln(y+) / kappa + ln(kappa) / kappa + 7.8 = ... + 5.63
    assert u_plus[-1] == pytest.approx(np.log(3000.0) / 0.41 + 5.63, abs=0.02)
    assert np.all(np.diff(u_plus) > 0)
    # speed / u_tau = u+(y u_tau / nu), solved back
    nu, y = 1.5e-5, 0.02
    u_tau = np.array([1e-4, 0.01, 0.25, 1.0])
    speed = u_tau * reichardt_u_plus(y * u_tau / nu)
    assert friction_velocity(speed, y, nu) == pytest.approx(u_tau, rel=1e-5)
    assert friction_velocity(np.zeros(2), y, nu).tolist() == [0.0, 0.0]


def test_the_compiled_law_of_the_wall_lookup_is_np_interp():
    # the wall-function pass reads y+ off the table with a bucketed search, not bisection
    from flowsim.lbm import _bc
    from flowsim.lbm.solver import _LOG_RE, _LOG_RE_START, _LOG_Y_PLUS

    rng = np.random.default_rng(3)
    x = np.r_[rng.uniform(_LOG_RE[0], _LOG_RE[-1] + 1.0, 2000), _LOG_RE[::97], _LOG_RE[-1], _LOG_RE[0]]
    got = np.array([_bc._interp_bucketed(v, _LOG_RE, _LOG_Y_PLUS, _LOG_RE_START) for v in x])
    assert np.allclose(got, np.interp(x, _LOG_RE, _LOG_Y_PLUS), rtol=0, atol=1e-12)
    assert np.isnan(_bc._interp_bucketed(np.nan, _LOG_RE, _LOG_Y_PLUS, _LOG_RE_START))
    assert _bc._interp_bucketed(_LOG_RE[0] - 5.0, _LOG_RE, _LOG_Y_PLUS, _LOG_RE_START) == _LOG_Y_PLUS[0]


def test_a_diverged_flow_gives_a_nan_wall_stress_not_a_crash():
    sim = LBMSolver((8, 6, 8), 0.01, boundaries={"z-": "wall-function", "z+": "open"})
    f = sim.f
    f[4, 3, 1, 4] = np.nan  # a first cell over the floor, a population along the wall
    sim.set_populations(f)
    sim.step(1)  # the stress is due at the first step
    assert np.isnan(sim.wall_stress_mean) and not sim.is_finite()


def test_a_moving_slip_wall_is_refused():
    with pytest.raises(ValueError, match="not a wall"):
        LBMSolver((6, 6), 0.02, boundaries={"y+": "slip"}, moving_walls={"y+": (0.1, 0.0)})


def _slab_channel(streaming: str, shape=(6, 14), nu=0.05, force=1e-6) -> LBMSolver:
    # the channel of _channel with its walls as interior solid rows, registered
    # as a body whose faces are wall-function walls (the airframe's kind)
    solid = np.zeros(shape, bool)
    solid[:, 0] = solid[:, -1] = True
    sim = LBMSolver(shape, nu, solid=solid, wall_function_solid=solid, streaming=streaming,
                    boundaries=dict(CHANNEL, **{"y-": "wall", "y+": "wall"}))
    sim.add_body("walls", solid)
    sim.force[..., 0] = np.where(solid, 0.0, force)
    return sim


@pytest.mark.parametrize("streaming", ["aa", "pull"])
def test_an_interior_wall_function_solid_is_the_same_wall_as_a_wall_function_face(streaming):
    face = _channel("wall-function", streaming)
    slab = _slab_channel(streaming)
    face.step(4001)
    slab.step(4001)
    u_face = face.velocity()[..., 0]
    u_slab = slab.velocity()[:, 1:-1, 0]
    assert np.abs(u_slab - u_face).max() <= 1e-6 * np.abs(u_face).max()
    assert slab.wall_stress_mean == pytest.approx(face.wall_stress_mean, rel=1e-9)
    # and its momentum exchange carries the whole drive, along the flow only
    fx, fy = slab.body_force["walls"]
    assert fx == pytest.approx(1e-6 * slab.fluid.sum(), rel=1e-3)
    assert abs(fy) < 1e-8  # the two walls' pressures cancel (float32 rounding)


def test_a_wall_function_block_feels_the_log_law_stress_of_a_fast_flow():
    # a slab across a 3-D periodic box in a uniform fast flow along x: in one
    # step the air loses the log-law stress on the slab's two faces, and the
    # slab's momentum exchange takes exactly that (no-slip takes far more);
    # float64, so that the momentum lost is not float32 rounding
    nu, u0 = 1e-6, 0.05
    shape = (4, 5, 10)
    solid = np.zeros(shape, bool)
    solid[:, :, 4:6] = True
    out = {}
    for kind in ("wall-function", "wall"):
        sim = LBMSolver(shape, nu, solid=solid, wall_function_solid=solid if kind == "wall-function" else None,
                        dtype="float64", boundaries={f: "periodic" for f in ("x-", "x+", "y-", "y+", "z-", "z+")})
        sim.add_body("slab", solid)
        u = np.zeros(shape + (3,))
        u[..., 0] = np.where(solid, 0.0, u0)
        sim.set_equilibrium(u=u)
        p0 = sim.velocity()[..., 0][sim.fluid].sum()
        sim.step(1)
        out[kind] = (p0 - sim.velocity()[..., 0][sim.fluid].sum(), sim.body_force["slab"])
    lost, force = out["wall-function"]
    u_tau = friction_velocity(np.array([u0]), 0.5, nu)[0]
    assert lost == pytest.approx(2 * 4 * 5 * u_tau**2, rel=1e-9)  # two faces of 4 x 5 cells
    assert force[0] == pytest.approx(lost, rel=1e-9)
    assert abs(force[1]) < 1e-12 and abs(force[2]) < 1e-12  # the faces' pressures cancel
    assert out["wall"][1][0] > 10 * force[0]


def test_a_stirred_box_with_a_wall_function_block_keeps_its_mass():
    # edges and corners of the block bounce back; nothing leaks
    solid = np.zeros((14, 12, 10), bool)
    solid[5:8, 4:7, 3:6] = True
    sim = LBMSolver(solid.shape, 0.01, solid=solid, wall_function_solid=solid, smagorinsky=0.17)
    sim.add_body("block", solid)
    sim.force[2:5, 2:10, 2:8, 0] = 2e-4
    sim.force[9:12, 2:10, 2:8, 0] = -2e-4
    m0 = sim.mass()
    sim.step(400)
    assert sim.is_finite() and np.abs(sim.velocity()).max() > 1e-3
    assert abs(sim.mass() - m0) / sim.fluid.sum() < 1e-6
    assert len(sim._wf_links) > 0


def test_a_wall_function_solid_must_be_solid():
    solid = np.zeros((6, 6), bool)
    solid[2:4, 2:4] = True
    with pytest.raises(ValueError, match="covers fluid cells"):
        LBMSolver((6, 6), 0.02, solid=solid, wall_function_solid=np.ones((6, 6), bool))
    with pytest.raises(ValueError, match="shape"):
        LBMSolver((6, 6), 0.02, solid=solid, wall_function_solid=solid[:5])
