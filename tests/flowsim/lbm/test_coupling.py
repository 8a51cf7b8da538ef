"""Live LBM coupling (flowsim.lbm.coupling) on small grids."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from flowsim.aero.base import AeroInput
from flowsim.lbm.coupling import DEFAULT_DATA, LBMResidual, file_kappa, omega_for_thrust
from flowsim.lbm.reduced import derivation_box, load_tables
from flowsim.lbm.rotor import DEFAULT_INFLOW, INFLOWS, BladeElementRotor
from flightcore.scenes import get_scene
from flowsim.vehicle.params import P600

R = P600["rotor_radius_m"]
DZ = P600["rotor_pos_body_m"][0, 2]
T_H = BladeElementRotor().thrust_hover_N


def _inp(com, T=T_H, t=0.0, vel=(0.0, 0.0, 0.0), R_att=None):
    com = np.asarray(com, dtype=float)
    Ra = np.eye(3) if R_att is None else R_att
    return AeroInput(t, com, np.asarray(vel, float), Ra, com + P600["rotor_pos_body_m"] @ Ra.T, np.full(4, T))


def _hover_residual(h_over_r, ticks=10, kappa=0.9):
    r = LBMResidual(dx_m=0.08, half_width_m=0.8, kappa=kappa, spinup_s=0.08)
    com = (0.0, 0.0, h_over_r * R - DZ)
    scene = get_scene("ground")
    f = np.array([r.step(_inp(com, t=k * 0.01), scene, 0.01) for k in range(ticks)])
    return f, r


def test_omega_for_thrust_inverts_the_blade_at_hover():
    b = BladeElementRotor()
    w = omega_for_thrust(np.array([b.thrust_hover_N, 4.0, 0.0]))
    assert w[0] == pytest.approx(b.omega_hover_rad_s, rel=1e-6)
    v = math.sqrt(4.0 / (2 * b.rho_kg_m3 * b.area_m2))
    assert b.thrust_N(w[1], v) == pytest.approx(4.0, rel=1e-6)
    assert w[2] == 0.0


def test_ground_effect_positive_and_decays_with_height():
    near, r = _hover_residual(1.5)
    far, _ = _hover_residual(4.0)
    # lockstep: 10 ms of flow per call
    assert r.last["steps"] == round(0.01 / r.units.dt_s)
    fz_near, fz_far = near[-5:, 2].mean(), far[-5:, 2].mean()
    assert fz_near > 0.03 * 4 * T_H  # ground effect: several percent of the weight
    assert fz_far < fz_near
    assert np.isfinite(near).all() and np.isfinite(far).all()


def test_domain_follows_the_vehicle_and_keeps_the_flow():
    r = LBMResidual(dx_m=0.08, half_width_m=0.8, kappa=0.9, spinup_s=0.04)
    scene = get_scene("ground")
    z0 = 2.5 * R - DZ
    r.step(_inp((0, 0, z0)), scene, 0.01)
    box0 = r.dom.box.origin_enu_m
    # climb two cells: the box is rebuilt around the vehicle, the wake carried over
    for k in range(1, 6):
        f = r.step(_inp((0.0, 0.05 * k, z0 + 0.04 * k), t=0.01 * k), scene, 0.01)
    assert r.rebuilds >= 2 and r.dom.box.origin_enu_m != box0
    assert np.isfinite(f).all()
    assert r.dom.disks.inflow_m_s.mean() > 1.0  # the wake survived the moves


@pytest.mark.parametrize("scene,com,msg", [
    ("ground", (0.0, 0.0, -0.03), "less than one lattice cell"),
    ("ground", (0.0, 0.0, -0.5), "outside the fluid"),
    ("duct", (0.0, 0.9, 1.2), "cuts a surface"),
    ("duct", (0.0, 1.1, 1.2), "outside the fluid"),
])
def test_unsupported_positions_raise_clear_errors(scene, com, msg):
    r = LBMResidual(dx_m=0.08, half_width_m=0.8, kappa=0.9, spinup_s=0.0)
    with pytest.raises(ValueError, match=msg):
        r.step(_inp(com), get_scene(scene), 0.01)


def test_duct_takeoff_position_is_supported():
    # landed in the round pipe the outer rotors are < R from the curved wall
    # (Euclidean) but their disks lie in the air: the coupling runs
    r = LBMResidual(dx_m=0.08, half_width_m=0.8, kappa=0.9, spinup_s=0.0)
    f = r.step(_inp((0.0, 0.0, 0.2)), get_scene("duct"), 0.01)
    assert np.isfinite(f).all()


def test_kappa_comes_from_the_shipped_file_only_on_its_own_box():
    # the free-air kappa of the derivation is reused only by a coupling on the
    # same lattice and box: a smaller box draws a different free-air flow
    # (research/tools/lbm_domain.py), so any other box calibrates its own
    t = load_tables(DEFAULT_DATA)
    hw, above, below = derivation_box(t)
    r = LBMResidual(dx_m=float(t["dx_m"]), half_width_m=hw, above_m=above, below_m=below)
    kappa, source = r._find_kappa()
    assert kappa == float(t["kappa_free_air"]) and DEFAULT_DATA.name in source
    for box in ((hw, above / 2, below), (hw, above, below / 2)):
        r = LBMResidual(dx_m=float(t["dx_m"]), half_width_m=box[0], above_m=box[1], below_m=box[2],
                        calibrate_s=0.002)
        kappa, source = r._find_kappa()
        assert "calibration" in source and kappa != float(t["kappa_free_air"])
    # nor by rotors whose blades see another inflow than the derivation's
    assert file_kappa(t, float(t["dx_m"]), (hw, above, below), True) == float(t["kappa_free_air"])
    other = dict(t, rotor_inflow=np.array(next(k for k in INFLOWS if k != DEFAULT_INFLOW)))
    assert file_kappa(other, float(t["dx_m"]), (hw, above, below), True) is None


def test_box_culvert_side_walls_lie_on_the_box_faces_as_wall_functions():
    # voxelised inside the box the side walls would bounce back (no-slip under
    # the Smagorinsky closure); on the box's faces they are log-law walls like
    # the floor and the roof
    from flowsim.lbm.coupling import _Domain
    from flowsim.lbm.units import LatticeUnits
    from flightcore.scenes import Duct, Scene

    duct = Duct("box", y_c_m=0.1, z_c_m=1.0, half_width_m=0.62, half_height_m=0.8)
    scene = Scene("culvert", "a narrow box culvert", ground_z_m=None, duct=duct)
    com = np.array([0.0, 0.1, 1.0])
    dom = _Domain(scene, com, com + P600["rotor_pos_body_m"], LatticeUnits(dx_m=0.08), 1.6, 0.8, 1.2, True,
                  BladeElementRotor(), 0.17)
    assert {dom.sim.boundaries[f] for f in ("y-", "y+", "z-", "z+")} == {"wall-function"}
    lo_y = dom.box.origin_enu_m[1]
    assert lo_y == pytest.approx(duct.y_c_m - duct.half_width_m, abs=0.04 + 1e-9)  # half a cell at most
    assert lo_y + dom.box.extent_m[1] == pytest.approx(duct.y_c_m + duct.half_width_m, abs=0.04 + 1e-9)
    from flowsim.lbm.geometry import box_solid
    from flowsim.lbm.hover import BODY_HALF_EXTENT_M

    body = box_solid(dom.box, dom.anchor - np.array(BODY_HALF_EXTENT_M), dom.anchor + np.array(BODY_HALF_EXTENT_M))
    assert body.any()
    np.testing.assert_array_equal(~dom.sim.fluid, body)  # no wall cells inside the box: the airframe block only


def test_bad_configuration_is_refused():
    with pytest.raises(ValueError, match="cells per rotor radius"):
        LBMResidual(dx_m=0.2)
    with pytest.raises(ValueError, match="half width"):
        LBMResidual(dx_m=0.08, half_width_m=0.4)


def test_cli_residual_lbm_runs_and_exits_0(tmp_path):
    env = dict(os.environ, FLOWSIM_LBM_DX="0.08", FLOWSIM_LBM_HALF_WIDTH="0.8")
    cmd = [sys.executable, "-m", "flowsim", "--residual", "lbm", "--duration", "0.2", "--no-log", "--speed", "0",
           "--onboard-local-port", "0", "--gcs-local-port", "0", "--truth-port", "0"]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=120, env=env)
    assert r.returncode == 0, r.stderr
    assert "residual lbm" in r.stderr and "stopped at t=0.2" in r.stderr
