"""Small-grid versions of the 2-D validation cases (D2Q9)."""
import numpy as np
import pytest

from flowsim.lbm import cases2d
from flowsim.lbm.solver import LBMSolver


@pytest.fixture(scope="module")
def cavity_runs():
    return {n: cases2d.cavity(100.0, n) for n in (33, 65)}


def test_ghia_data_is_packaged():
    g = cases2d.load_ghia()
    assert set(g) == {"y", "u_re100", "u_re1000", "x", "v_re100", "v_re1000"}
    assert len(g["y"]) == 17 and g["u_re100"][0] == 1.0


def test_cavity_re100_65_matches_ghia(cavity_runs):
    # 65^2 is half the 129^2 grid the 0.01 target is set for; BGK with halfway
    # bounce-back is second order, so the bound stays 0.01 here, and the
    # measured value is about 0.006 (u) / 0.004 (v). A wrong wall position
    # (half a cell) or lid speed sign gives > 0.03.
    r = cavity_runs[65]
    assert r["converged"]
    assert r["max_abs_dev_u"] <= 0.01
    assert r["max_abs_dev_v"] <= 0.01


def test_cavity_error_shrinks_with_resolution(cavity_runs):
    coarse = max(cavity_runs[33]["max_abs_dev_u"], cavity_runs[33]["max_abs_dev_v"])
    fine = max(cavity_runs[65]["max_abs_dev_u"], cavity_runs[65]["max_abs_dev_v"])
    assert fine < 0.8 * coarse


def test_poiseuille_profile_second_order():
    e8 = cases2d.poiseuille(8)["max_rel_error"]
    e16 = cases2d.poiseuille(16)["max_rel_error"]
    assert e16 < 0.005
    assert e16 < 0.35 * e8  # about 1/4 for a second-order scheme


def test_shear_wave_decay_rate():
    r = cases2d.shear_wave(32, nu=0.02)
    assert r["rel_error_nu"] < 0.01


def test_smagorinsky_adds_viscosity_only_where_strained():
    # the LES closure must raise the effective viscosity of a strained flow...
    plain = cases2d.shear_wave(32, nu=0.005, u0=0.08)["nu_fit"]
    les = cases2d.shear_wave(32, nu=0.005, u0=0.08, smagorinsky=0.3)["nu_fit"]
    assert les > 1.1 * plain
    # ...and leave a fluid at rest at rest
    sim = LBMSolver((16, 16), 0.01, smagorinsky=0.3)
    sim.step(50)
    assert np.abs(sim.velocity()).max() == 0.0


def test_mass_conserved_in_cavity_with_moving_lid():
    sim = LBMSolver((40, 40), 0.02, moving_walls={"y+": (0.1, 0.0)})
    m0 = sim.mass()
    sim.step(3000)
    # float32 round-off only (~1e-7 per cell per 1000 steps); a lid term that
    # does not cancel would inject ~1e-3 per step
    assert abs(sim.mass() - m0) / sim.fluid.sum() < 1e-5


def test_bad_arguments_are_refused():
    with pytest.raises(ValueError, match="tau"):
        cases2d.cavity(5000.0, 16)
    with pytest.raises(ValueError, match="periodic faces come in pairs"):
        LBMSolver((8, 8), 0.1, boundaries={"x-": "periodic"})
    with pytest.raises(ValueError, match="unknown face"):
        LBMSolver((8, 8), 0.1, boundaries={"z+": "open"})
    with pytest.raises(ValueError, match="viscosity"):
        LBMSolver((8, 8), 0.0)
