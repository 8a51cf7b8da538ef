"""The in-place AA streaming gives the flow of the two-array pull scheme.

Both run lbmpy's same collision; only where the populations are kept
differs, and with it every boundary's index map. Each case is stepped an
odd and then an even number of steps (the AA state lies differently after
each) and compared population by population with the pull scheme, to
float32 rounding: walls, a moving lid, open faces, periodic faces (also
beside open ones), solids with momentum exchange, a force limited to boxes,
and the rotor disks' sampling.
"""
import numpy as np
import pytest

from flowsim.lbm import solver as solver_mod
from flowsim.lbm.hover import build_hover
from flowsim.lbm.solver import LBMSolver
from flowsim.lbm.units import LatticeUnits
from flightcore.scenes import get_scene

AIR_DX8 = LatticeUnits(dx_m=0.08)


def _run_pair(make, steps, sim_of=lambda x: x, check=lambda pull, aa: None):
    """Build the case with either streaming, step both by each of ``steps``
    and compare after each (then ``check`` what else the case has)."""
    pull, aa = make("pull"), make("aa")
    for n in steps:
        pull.step(n)
        aa.step(n)
        _assert_same_flow(sim_of(pull), sim_of(aa))
        check(pull, aa)
    return pull, aa


def _close(a: np.ndarray, b: np.ndarray, scale: float) -> float:
    return float(np.abs(a - b).max() / scale)


def _assert_same_flow(pull: LBMSolver, aa: LBMSolver, rtol: float = 2e-5) -> None:
    fp, fa = pull.f[pull.interior], aa.f[aa.interior]
    fluid = pull.fluid
    scale = float(np.abs(fp[fluid]).max())
    assert scale > 1e-5  # there is a flow to compare
    assert _close(fp[fluid], fa[fluid], scale) < rtol
    up, ua = pull.velocity(), aa.velocity()
    assert _close(up, ua, float(np.abs(up).max())) < rtol
    assert pull.mass() == pytest.approx(aa.mass(), abs=1e-4 * scale * fluid.sum())
    for name in pull.body_force:  # a symmetric component is rounding noise around 0
        bp, ba = pull.body_force[name], aa.body_force[name]
        assert np.abs(bp - ba).max() <= rtol * 10 * np.abs(bp).max() + 1e-12


def test_aa_matches_pull_in_a_lid_driven_cavity():
    _run_pair(lambda s: LBMSolver((24, 20), 0.02, moving_walls={"y+": (0.1, 0.0)}, streaming=s), (37, 38))


def test_aa_matches_pull_with_open_and_periodic_faces_solids_and_force():
    solid = np.zeros((14, 12, 10), bool)
    solid[5:8, 4:7, 3:6] = True  # an obstacle, with momentum exchange on it

    def make(streaming):
        sim = LBMSolver(solid.shape, 0.01, boundaries={"x-": "open", "x+": "open", "y-": "periodic",
                                                       "y+": "periodic", "z+": "open"},
                        solid=solid, smagorinsky=0.17, streaming=streaming)
        sim.add_body("obstacle", solid)
        sim.force[2:5, 2:10, 2:8, 0] = 2e-4
        sim.force[9:12, 0:3, 2:8, 2] = 1e-4  # across the periodic y faces
        # two force boxes far apart: swept apart, their slots saved apart
        sim.limit_force_to([((2, 2, 2), (5, 10, 8)), ((9, 0, 2), (12, 3, 8))])
        assert len(sim.force_boxes) == 2
        return sim

    _, aa = _run_pair(make, (51, 50))
    assert np.abs(aa.body_force["obstacle"]).max() > 0


def test_aa_matches_pull_in_a_doubly_periodic_box():
    def make(streaming):
        sim = LBMSolver((10, 12), 0.05, boundaries={f: "periodic" for f in ("x-", "x+", "y-", "y+")},
                        streaming=streaming)
        sim.force[2:5, 3:7, 0] = 1e-4
        sim.force[6:9, 8:11, 1] = -1e-4
        return sim

    _run_pair(make, (25, 26))


def test_aa_matches_pull_for_a_hovering_p600_over_the_ground():
    # walls, four open faces, the airframe body and the rotor disks, whose
    # force is limited to their boxes (the forced sweep in place, for AA)
    def make(streaming):
        return build_hover(get_scene("ground"), (0, 0, 0.13), units=AIR_DX8, half_width_m=0.64,
                           above_m=0.48, streaming=streaming)

    def check(pull, aa):
        assert aa.sim.force_boxes and len(aa.sim.force_boxes) == 1  # the four disks' hull
        assert np.allclose(pull.disks.inflow_m_s, aa.disks.inflow_m_s, rtol=1e-4)
        assert np.allclose(pull.disks.thrust_N, aa.disks.thrust_N, rtol=1e-5)
        bp, ba = pull.body_force_N(), aa.body_force_N()
        assert np.abs(bp - ba).max() <= 1e-5 * np.abs(bp).max()

    _run_pair(make, (41, 40), sim_of=lambda rig: rig.sim, check=check)


def test_set_populations_round_trips_in_either_phase(monkeypatch):
    # a new state refreshes its open faces' velocity and its Smagorinsky
    # rates at once (tested in test_solver_3d); here both are taken at every
    # step, so that the two runs keep the same schedule
    monkeypatch.setattr(solver_mod, "OUTLET_VELOCITY_EVERY", 1)
    monkeypatch.setattr(solver_mod, "SGS_EVERY", 1)
    sim = LBMSolver((8, 7, 6), 0.02, boundaries={"z+": "open"}, smagorinsky=0.1)
    sim.force[2:5, 2:5, 1:4, 2] = 1e-4
    for n in (3, 4):
        sim.step(n)
        f = sim.f.copy()
        other = LBMSolver((8, 7, 6), 0.02, boundaries={"z+": "open"}, smagorinsky=0.1)
        other.force[...] = sim.force
        other.set_populations(f)
        assert np.array_equal(other.f[other.interior], f[sim.interior])
        sim.step(5)
        other.step(5)
        assert np.allclose(other.f, sim.f, atol=1e-7)
    with pytest.raises(ValueError, match="shape"):
        sim.set_populations(np.zeros((3, 3, 3, 19)))


def test_unknown_streaming_is_refused():
    with pytest.raises(ValueError, match="streaming must be one of aa, pull"):
        LBMSolver((6, 6), 0.02, streaming="push")


def test_memory_layout_does_not_change_the_flow():
    # over a floor the solver puts x fastest in memory (no solid face across
    # it, see default_fast_axis); z fastest, the floor and the force box
    # across it, must give the same flow, with either streaming
    for streaming in ("aa", "pull"):
        rig = build_hover(get_scene("ground"), (0, 0, 0.13), units=AIR_DX8, half_width_m=0.64,
                          above_m=0.48, streaming=streaming)
        assert rig.sim.fast_axis == 0
        z_fast = build_hover(get_scene("ground"), (0, 0, 0.13), units=AIR_DX8, half_width_m=0.64,
                             above_m=0.48, streaming=streaming, fast_axis=2)
        assert z_fast.sim.fast_axis == 2
        for n in (33, 34):
            rig.step(n)
            z_fast.step(n)
            _assert_same_flow(rig.sim, z_fast.sim)
        assert np.allclose(rig.disks.thrust_N, z_fast.disks.thrust_N, rtol=1e-5)
    pull, aa = (LBMSolver((16, 12), 0.02, moving_walls={"y+": (0.1, 0.0)}, streaming="aa", fast_axis=k)
                for k in (0, 1))
    for n in (21, 22):
        pull.step(n)
        aa.step(n)
        _assert_same_flow(pull, aa)
    with pytest.raises(ValueError, match="fast_axis"):
        LBMSolver((6, 6), 0.02, fast_axis=2)


def test_fastest_axis_in_memory_avoids_solid_faces_then_short_axes():
    axis = solver_mod.default_fast_axis
    hover = {"x-": "open", "x+": "open", "y-": "open", "y+": "open", "z-": "wall-function", "z+": "open"}
    assert axis((96, 96, 96), hover) == 0  # over a floor: not z
    assert axis((60, 90, 40), hover) == 1  # the longer of the two without a floor
    culvert = dict(hover, **{"y-": "wall-function", "y+": "wall-function"})
    assert axis((40, 60, 46), culvert) == 0  # x, the culvert's open ends
    ceiling = dict(hover, **{"z-": "open", "z+": "wall"})
    assert axis((50, 50, 80), ceiling) == 0  # not z, however long
    assert axis((64, 32), {f: "wall" for f in ("x-", "x+", "y-", "y+")}) == 0  # a cavity: the longer
    assert LBMSolver((6, 8, 5), 0.02, boundaries={"x-": "open", "x+": "open"}).fast_axis == 0
    assert LBMSolver((6, 8, 5), 0.02, boundaries={"y-": "periodic", "y+": "periodic"}).fast_axis == 1
