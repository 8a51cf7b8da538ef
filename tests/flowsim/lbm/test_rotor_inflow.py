"""Which inflow the rotor disks' blade elements see: the disk's mean, or each cell its own."""
import numpy as np
import pytest

from flowsim.lbm.geometry import Box
from flowsim.lbm.rotor import INFLOWS, ActuatorDisks, BladeElementRotor
from flowsim.lbm.solver import LBMSolver
from flowsim.lbm.units import LatticeUnits

DX = 0.08
UNITS = LatticeUnits(dx_m=DX)
BLADE = BladeElementRotor()
HUB = np.array([[0.0, 0.0, 0.4]])


def _lattice(u_down_lat):
    """A 12 x 12 x 10 box whose air moves down at ``u_down_lat(x)`` (lattice units)."""
    box = Box((-0.48, -0.48, 0.0), (12, 12, 10), DX)
    sim = LBMSolver(box.shape, UNITS.nu_lattice, boundaries={f: "open" for f in ("x-", "x+", "y-", "y+", "z-", "z+")})
    x, _, _ = box.centres()
    u = np.zeros(box.shape + (3,))
    u[..., 2] = -u_down_lat(x)[:, None, None]
    sim.set_equilibrium(u=u)
    return sim, box


def _force_on_disk_cells(sim, disks):
    fz = sim.force[..., 2]
    return np.array([fz[tuple(c)] for c in disks.cells[0]])


def test_each_cell_takes_the_blade_thrust_at_its_own_inflow_and_the_total_is_the_blades_at_the_mean():
    # the air comes down faster on the +x side of the disk: the local blade
    # elements there push less, those on the -x side more; the blade's thrust
    # is linear in the inflow, so the rotor's total is the disk-mean model's
    sim0, box = _lattice(lambda x: 0.01 + 0.01 * x / 0.48)  # 2-6 m/s over the disk
    disk = ActuatorDisks(sim0, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow_lag_s=0.0, inflow="disk")
    disk.step_forces()
    f_disk = _force_on_disk_cells(sim0, disk)
    sim, _ = _lattice(lambda x: 0.01 + 0.01 * x / 0.48)  # the same air, no force in it yet
    local = ActuatorDisks(sim, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow_lag_s=0.0, inflow="local")
    local.step_forces()
    f_local = _force_on_disk_cells(sim, local)

    assert local.inflow == "local" and disk.inflow == "disk"
    assert local.inflow_m_s[0] == pytest.approx(disk.inflow_m_s[0], rel=1e-9)  # the same area mean
    assert 3.0 < local.inflow_m_s[0] < 5.0  # 0.01 lattice units is 4 m/s at 0.08 m
    assert local.thrust_N[0] == pytest.approx(BLADE.thrust_N(BLADE.omega_hover_rad_s, local.inflow_m_s[0]), rel=1e-9)
    assert local.thrust_N[0] == pytest.approx(disk.thrust_N[0], rel=1e-9)
    # every cell: its area share of the blade's thrust at its own inflow, pushing the air down
    v = local.inflow_cell_m_s
    assert np.ptp(v) > 2.0 and v.max() < 8.0  # none so fast that the blade would pull
    want = -local.weights[0] * BLADE.thrust_N_array(np.full(v.size, BLADE.omega_hover_rad_s), v)
    np.testing.assert_allclose(f_local * UNITS.force_unit_N, want, rtol=1e-5)
    per_area_local, per_area_disk = f_local / local.weights[0], f_disk / disk.weights[0]
    assert np.ptp(per_area_disk) < 1e-6 * abs(per_area_disk).max()  # the disk model: even
    x = local.cells[0][:, 0]
    assert per_area_local[x == x.min()].mean() < per_area_local[x == x.max()].mean() < 0  # more push where less air
    assert f_local.sum() == pytest.approx(f_disk.sum(), rel=1e-5)


def test_in_uniform_inflow_both_give_every_cell_the_same_force():
    forces = {}
    for kind in INFLOWS:
        sim, box = _lattice(lambda x: np.full_like(x, 0.015))
        d = ActuatorDisks(sim, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow_lag_s=0.0, inflow=kind)
        d.step_forces()
        forces[kind] = _force_on_disk_cells(sim, d)
    np.testing.assert_allclose(forces["local"], forces["disk"], rtol=1e-5)


def test_the_cells_inflow_lags_and_is_carried_over_when_the_disks_are_placed_again():
    sim, box = _lattice(lambda x: 0.01 + 0.01 * x / 0.48)
    a = ActuatorDisks(sim, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow="local")
    a.step_forces()  # the air starts at rest for the blades: one step of the 5 ms lag
    lag = min(1.0, UNITS.dt_s / a.inflow_lag_s)
    sim2, _ = _lattice(lambda x: 0.01 + 0.01 * x / 0.48)
    b = ActuatorDisks(sim2, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow="local", inflow_lag_s=0.0)
    b.step_forces()
    np.testing.assert_allclose(a.inflow_cell_m_s, lag * b.inflow_cell_m_s, rtol=1e-9)
    # same disks again: each cell's inflow and the thrusts come along
    c = ActuatorDisks(sim, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow="local")
    c.take_state(b)
    np.testing.assert_array_equal(c.inflow_cell_m_s, b.inflow_cell_m_s)
    assert c.thrust_N[0] == b.thrust_N[0]
    # from disks that saw only their mean (or hold other cells): the mean on every cell
    mean = ActuatorDisks(sim2, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow="disk", inflow_lag_s=0.0)
    mean.step_forces()
    c.take_state(mean)
    np.testing.assert_array_equal(c.inflow_cell_m_s, np.full_like(c.inflow_cell_m_s, mean.inflow_m_s[0]))


def test_the_blade_thrust_of_arrays_is_the_scalar_one_and_refuses_an_unknown_inflow():
    omega = np.array([0.0, 300.0, BLADE.omega_hover_rad_s, BLADE.omega_hover_rad_s])
    inflow = np.array([5.0, 5.4, BLADE.inflow_hover_m_s, 80.0])  # stopped; slow; hover; so much inflow the blade would pull
    got = BLADE.thrust_N_array(omega, inflow)
    assert got.tolist() == pytest.approx([BLADE.thrust_N(o, v) for o, v in zip(omega, inflow)], rel=1e-12)
    assert got[0] == 0.0 and got[3] == 0.0 and got[2] == pytest.approx(BLADE.thrust_hover_N, rel=1e-9)
    sim, box = _lattice(lambda x: np.zeros_like(x))
    with pytest.raises(ValueError, match="rotor inflow must be one of disk, local"):
        ActuatorDisks(sim, box, UNITS, HUB, BLADE.omega_hover_rad_s, BLADE, inflow="annulus")
