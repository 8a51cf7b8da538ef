"""D3Q19 solver checks: walls, momentum exchange, outlets, LES stability."""
import numpy as np
import pytest

from flowsim.lbm.geometry import Box, disk_weights, face_kinds, scene_solid
from flowsim.lbm.hover import build_hover
from flowsim.lbm.rotor import INFLOWS, BladeElementRotor
from flowsim.lbm.solver import LBMSolver
from flowsim.lbm.units import LatticeUnits
from flightcore.scenes import get_scene

AIR_DX8 = LatticeUnits(dx_m=0.08)  # small-grid versions: 0.08 m cells, dt 2e-4 s


def test_mass_conserved_in_closed_box_with_obstacle_and_stirring():
    solid = np.zeros((14, 12, 10), bool)
    solid[5:8, 4:7, 3:6] = True
    sim = LBMSolver(solid.shape, 0.01, solid=solid, smagorinsky=0.17)
    sim.force[2:5, 2:10, 2:8, 0] = 2e-4  # a stirring body force next to the obstacle
    sim.force[9:12, 2:10, 2:8, 0] = -2e-4
    m0 = sim.mass()
    sim.step(400)
    assert sim.is_finite()
    assert np.abs(sim.velocity()).max() > 1e-3  # the flow did move
    assert abs(sim.mass() - m0) / sim.fluid.sum() < 1e-6


def test_open_faces_let_fluid_leave():
    # the same stirring but with an open top: the pressure outlet holds the
    # density near 1 while flow crosses the face
    sim = LBMSolver((12, 12, 12), 0.01, boundaries={"z+": "open"})
    sim.force[4:8, 4:8, 2:10, 2] = 1e-4  # an upward jet out through the top
    sim.step(600)
    rho = sim.density()
    assert sim.is_finite()
    assert sim.velocity()[4:8, 4:8, -1, 2].mean() > 1e-3  # it leaves upward
    assert np.abs(rho - 1).max() < 0.01


def test_momentum_exchange_balances_body_force():
    # a periodic channel whose walls are interior solid rows registered as a
    # body: in steady state the walls carry the whole body force G * N_fluid
    n, g = 10, 1e-5
    solid = np.zeros((4, n + 2), bool)
    solid[:, 0] = solid[:, -1] = True
    sim = LBMSolver((4, n + 2), 0.1, solid=solid,
                    boundaries={"x-": "periodic", "x+": "periodic", "y-": "wall", "y+": "wall"})
    sim.add_body("walls", solid)
    sim.force[..., 0] = np.where(solid, 0.0, g)
    sim.step(4000)
    fx = sim.body_force["walls"][0]
    assert fx == pytest.approx(g * sim.fluid.sum(), rel=1e-3)
    assert abs(sim.body_force["walls"][1]) < 1e-9


def test_les_keeps_air_viscosity_stable_and_bgk_does_not():
    # lattice viscosity of air at 0.08 m / 2e-4 s is ~5e-7: four rotor disks
    # at hover push a 5 m/s wake onto the floor. With the Smagorinsky closure
    # the flow stays finite and bounded; plain BGK (C_s = 0) blows up.
    assert AIR_DX8.nu_lattice < 1e-6
    kw = dict(units=AIR_DX8, half_width_m=0.64, above_m=0.48)
    les = build_hover(get_scene("ground"), (0, 0, 0.13), **kw)
    les.step(1500)
    assert les.sim.is_finite()
    u = les.sim.velocity()
    assert 0.005 < np.abs(u).max() < 0.1  # wake present, far below the sound speed
    bgk = build_hover(get_scene("ground"), (0, 0, 0.13), smagorinsky=0.0, **kw)
    bgk.step(1500)  # (over the no-slip floor used before the wall function, within 900)
    assert not bgk.sim.is_finite()


def test_scene_voxelisation_puts_walls_on_faces():
    sc = get_scene("duct")
    box = Box((-0.4, -1.2, 0.0), (10, 60, 60), 0.04)
    solid = scene_solid(sc, box)
    kinds = face_kinds(solid)
    assert kinds["x-"] == kinds["x+"] == "open"  # the pipe runs on through x
    assert kinds["z-"] == "wall"  # the ground and pipe bottom
    # the pipe axis is fluid, a corner of its square cross-section is solid
    assert not solid[5, 31, 31] and solid[5, 1, 1]


def test_disk_weights_cover_the_rotor_area():
    box = Box((-1.0, -1.0, 0.0), (50, 50, 20), 0.04)
    cells, w = disk_weights(box, (0.1, -0.05, 0.3), 0.19)
    assert w.sum() == pytest.approx(np.pi * (0.19 / 0.04) ** 2)
    # z = 0.3 m is the centre of layer 7: Roma's kernel spreads it 1/6, 2/3, 1/6
    assert set(np.unique(cells[:, 2])) == {6, 7, 8}
    # the disk's self-sampling share sum(w_z^2) does not depend on where it
    # lies between cell centres (a linear split gave 1 on a centre, 1/2 midway)
    for z in (0.3, 0.31, 0.32, 0.335):
        cells, w = disk_weights(box, (0.1, -0.05, z), 0.19)
        wz = np.array([w[cells[:, 2] == k].sum() for k in np.unique(cells[:, 2])]) / w.sum()
        assert wz.sum() == pytest.approx(1.0)
        assert (wz ** 2).sum() == pytest.approx(0.5, abs=1e-3)
        zc = (np.unique(cells[:, 2]) + 0.5) * 0.04
        assert (wz * zc).sum() == pytest.approx(z, abs=1e-6)  # centred on the disk
    with pytest.raises(ValueError, match="leaves the lattice"):
        disk_weights(box, (0.95, 0.0, 0.3), 0.19)


def _hover_small(**kw):
    kw.setdefault("units", AIR_DX8)
    return build_hover(get_scene("ground"), (0, 0, 0.13), half_width_m=0.64, above_m=0.48, **kw)


@pytest.mark.parametrize("streaming,steps", [("pull", 60), ("aa", 60), ("aa", 61)])
def test_force_limited_to_the_disks_gives_the_forced_whole_box_update(streaming, steps, monkeypatch):
    # the rotor disks limit the forced sweep to their boxes; the result must
    # be the update the forced kernel gives on the whole box (with AA, in
    # place, in both the push and the local step). Rates computed at every
    # sweep: the boxes always compute theirs (held rates: test_stored_sgs_rates_*)
    from flowsim.lbm import solver as solver_mod

    monkeypatch.setattr(solver_mod, "SGS_EVERY", 1)
    rig = _hover_small(streaming=streaming)
    sim = rig.sim
    assert sim.force_boxes and len(sim.force_boxes) == 1  # the four disks tile their hull
    lo, hi = np.array(sim.force_boxes[0][0]), np.array(sim.force_boxes[0][1])
    for c in rig.disks.cells:
        assert (c >= lo).all() and (c < hi).all()
    rig.step(steps)
    rig.disks.step_forces()
    sim._apply_boundaries()
    k = sim._parity
    out = sim._view[0 if sim.streaming == "aa" else 1 - k]
    before = sim._view[0].copy()
    sim.collide_stream()
    split = out[sim.interior].copy()
    sim._view[0][...] = before
    sim._whole_box_kernel("compute", k).fn(**sim._kw["compute"][k])
    whole = out[sim.interior]
    assert np.abs(whole).max() > 1e-4
    assert np.abs(split - whole).max() < 1e-5 * np.abs(whole).max()
    with pytest.raises(ValueError, match="not zero outside"):
        sim.limit_force_to([((0, 0, 0), (2, 2, 2))])


def test_row_outlet_matches_the_cell_by_cell_outlet():
    from flowsim.lbm import _bc
    from flowsim.lbm.cases3d import FREE_AIR

    # the pull scheme's map (the AA ones: tests/lbm/test_streaming.py)
    sims = [_hover_small(streaming="pull").sim,
            LBMSolver((20, 16), 0.02, boundaries={"x-": "open", "x+": "open", "y-": "open", "y+": "open"},
                      streaming="pull"),
            LBMSolver((14, 12, 10), 0.02, boundaries={"x-": "open", "x+": "open", "y-": "periodic",
                                                      "y+": "periodic", "z+": "open"}, streaming="pull")]
    rig = build_hover(FREE_AIR, (0, 0, 10.0), units=AIR_DX8, half_width_m=0.48, above_m=0.4, below_m=0.4,
                      streaming="pull")
    rig.step(150)
    sims.append(rig.sim)
    for sim in sims[:3]:
        sim.force[(slice(4, 8),) * sim.d + (0,)] = 1e-4
        sim.force[(slice(4, 8),) * sim.d + (sim.d - 1,)] = -1e-4
        sim.step(150)
    for sim in sims:
        flat = sim._flat()
        f0 = flat.copy()
        _bc.pressure_outlet(flat, sim._open_ghost, sim._open_adj, sim._open_face, sim._open_inward,
                            sim._open_axis, sim._open_sign, sim.ncell_pad, sim._c_f, sim._w1)
        ref = flat.copy()
        flat[:] = f0
        sim._outlet_sweep(flat, "pull")
        assert np.array_equal(ref != f0, flat != f0)  # the same slots written
        assert np.abs(flat - ref).max() <= 1e-6 * np.abs(ref).max()


def test_open_faces_hold_their_velocity_between_refreshes():
    from flowsim.lbm import solver as solver_mod

    sim = LBMSolver((12, 10, 8), 0.01, boundaries={"x-": "open", "y+": "open", "z+": "open"})
    sim.force[4:8, 3:7, 2:6, 2] = 1e-4  # a jet out through the top
    sim.step(25)  # the jet reaches the faces
    every = solver_mod.OUTLET_VELOCITY_EVERY
    refreshed = []
    for _ in range(3 * every):
        before = sim._outlet_cache.copy()
        sim.step(1)
        refreshed.append(not np.array_equal(before, sim._outlet_cache))
    at = np.flatnonzero(refreshed)
    assert len(at) == 3 and (np.diff(at) == every).all()
    # a held sweep writes the last refresh's values whatever the flow now is
    flat = sim._flat()
    f0 = flat.copy()
    sim._outlet_sweep(flat, sim._next, True)
    ref = flat.copy()
    written = ref != f0
    assert written.sum() > 100
    flat[:] = 2.0 * f0  # twice the flow everywhere
    sim._outlet_sweep(flat, sim._next, False)
    assert np.array_equal(flat[written], ref[written])
    assert np.array_equal(flat[~written], 2.0 * f0[~written])
    sim._outlet_sweep(flat, sim._next, True)  # a refresh sees the new flow
    assert np.abs(flat[written] - ref[written]).max() > 0.5 * np.abs(ref[written]).max()
    # a new state refreshes at its next step
    other = LBMSolver((12, 10, 8), 0.01, boundaries={"x-": "open", "y+": "open", "z+": "open"})
    other.step(2)
    other.set_populations(sim.f)
    before = other._outlet_cache.copy()
    other.step(1)
    assert not np.array_equal(before, other._outlet_cache)


@pytest.mark.parametrize("held", ["OUTLET_VELOCITY_EVERY", "SGS_EVERY"])
def test_holding_the_outlet_velocity_or_the_sgs_rates_leaves_the_hover_flow_as_it_was(held, monkeypatch):
    from flowsim.lbm import solver as solver_mod

    runs = []
    for every in (1, getattr(solver_mod, held)):
        monkeypatch.setattr(solver_mod, held, every)
        rig = _hover_small()
        rig.step(300)
        runs.append((rig.sim.velocity(), rig.disks.sample_inflow_m_s()))
    (u1, v1), (u_held, v_held) = runs
    # 300 steps of start-up at 0.08 m (dt 0.2 ms), faces 3-6 cells from the
    # disks: outlets held 10 steps are 1.5 % RMS apart (most of it at the
    # faces), inflow 0.04 %
    assert np.sqrt(((u_held - u1) ** 2).mean() / (u1 ** 2).mean()) < 0.03
    assert np.allclose(v_held, v1, rtol=2e-3)


@pytest.mark.parametrize("parity", [0, 1])  # AA: the push and the local step
def test_stored_sgs_rates_give_the_computed_update(parity):
    from flowsim.lbm.kernels import stream_collide_kernel

    sim = LBMSolver((12, 10, 8), 1e-5, boundaries={"x-": "open", "y+": "open"}, smagorinsky=0.17)
    assert sim.fast_axis == 0  # x, as in every rotor rig: the kernels they build
    sim.set_equilibrium(u=np.zeros((12, 10, 8, 3)) + [0.0, 0.0, 0.04] * np.sin(np.arange(12) / 2.0)[:, None, None, None])
    sim.limit_force_to([])
    sim.step(40 + parity)
    assert sim._parity == parity
    before = sim._view[0].copy()
    sim.sgs_rate[...] = 0.0
    out = {}
    for mode in ("compute", "store", "load"):
        sim._view[0][...] = before
        fn = stream_collide_kernel("D3Q19", "float32", False, True, streaming=sim._kinds[parity],
                                   fast_axis=sim.fast_axis, sgs_rate=mode).fn
        fn(**{k: v for k, v in sim._kernel_args(parity, (slice(None),) * 3, mode).items() if k != "F"})
        out[mode] = sim._view[0][sim.interior].copy()
    rate = sim.sgs_rate[sim.interior]
    assert rate.max() <= sim.omega * (1 + 1e-6)  # eddy viscosity only ever lowers the rate
    assert (1.0 / rate.min() - 0.5) / 3.0 > 5 * sim.nu  # the shear adds it, many times nu
    ref = np.abs(out["compute"]).max()
    for mode in ("store", "load"):
        assert np.abs(out[mode] - out["compute"]).max() <= 1e-6 * ref


def test_a_new_state_gets_its_own_sgs_rates_at_the_next_sweep():
    kw = dict(boundaries={"x-": "open", "y+": "open"}, smagorinsky=0.17)
    jet = LBMSolver((12, 10, 8), 1e-5, **kw)
    jet.force[4:8, 3:7, 2:6, 2] = 2e-4
    jet.limit_force_to([((4, 3, 2), (8, 7, 6))])
    jet.step(41)
    still = LBMSolver((12, 10, 8), 1e-5, **kw)
    still.limit_force_to([])
    still.step(2)  # rates stored at rest, two sweeps ago
    still.set_populations(jet.f)
    still.step(1)
    assert (1.0 / still.sgs_rate[still.interior].min() - 0.5) / 3.0 > 5 * still.nu


@pytest.mark.parametrize("inflow", INFLOWS)
@pytest.mark.parametrize("steps", [100, 101])  # AA: after a local step, after a push
def test_compiled_disk_sampling_matches_numpy(steps, inflow):
    rig = _hover_small(rotor_inflow=inflow)
    rig.step(steps)
    sim, dk = rig.sim, rig.disks
    f = sim.f
    ref = []
    for cells, w in zip(dk.cells, dk.weights):
        cf = tuple((cells + 1).T)
        uz = f[cf] @ sim.st.c[:, 2] - 0.5 * sim._fview[cf][:, 2]
        ref.append(-float(w @ uz))
    got = dk.units.velocity_to_lattice(dk.sample_inflow_m_s())
    assert np.allclose(got, ref, rtol=1e-6, atol=0)
    assert (np.array(ref) > 0).all()  # the disks blow downward
    f = sim.force[..., 2]
    if inflow == "disk":  # the rotor's one thrust, spread by area
        for c, w, t in zip(dk.cells, dk.weights, dk.thrust_N):
            assert np.allclose(f[tuple(c.T)], -t * w / dk.units.force_unit_N, rtol=1e-6)
    else:  # each cell's area share of the blade's thrust at its own inflow
        starts = np.r_[0, np.cumsum([len(c) for c in dk.cells])]
        for r, (c, w) in enumerate(zip(dk.cells, dk.weights)):
            v = dk.inflow_cell_m_s[starts[r]:starts[r + 1]]
            t_cell = w * dk.blade.thrust_N_array(np.full(len(v), dk.omega[r]), v)
            assert np.allclose(f[tuple(c.T)], -t_cell / dk.units.force_unit_N, rtol=1e-6)
            assert dk.thrust_N[r] == pytest.approx(t_cell.sum(), rel=1e-9)


def test_rotor_loading_spreads_the_same_thrust_by_radius():
    blade = BladeElementRotor()
    x = (np.arange(4000) + 0.5) / 4000
    da = 2 * np.pi * x / 4000 * blade.radius_m**2
    assert np.all(blade.radial_loading(x, "uniform") == 1.0)
    assert np.allclose(blade.radial_loading(x, "linear"), x)
    prop = blade.radial_loading(x, "propeller")
    # the constant-pitch blade's sections give the hover thrust at the hover point
    assert np.sum(prop * da) == pytest.approx(blade.thrust_hover_N, rel=1e-4)
    mean = np.sum(prop * da) / np.sum(da)
    assert np.all(prop[x < blade.root_cutout] == 0) and blade.radial_loading([1.0], "propeller")[0] == 0
    assert 0.25 < x[np.argmax(prop)] < 0.4 and prop.max() / mean == pytest.approx(1.30, abs=0.01)
    assert prop[np.searchsorted(x, 0.9)] / mean == pytest.approx(0.89, abs=0.01)  # Prandtl's tip loss
    with pytest.raises(ValueError, match="uniform, propeller, linear"):
        blade.radial_loading(x, "elliptic")
    # on the lattice the force follows the loading; the inflow stays the area mean
    rigs = {k: _hover_small(units=LatticeUnits(dx_m=0.04), rotor_loading=k) for k in ("uniform", "propeller", "linear")}
    for kind, rig in rigs.items():
        assert rig.info["rotor_loading"] == kind
        rig.step(1)
        dk, fz = rig.disks, rig.sim.force[..., 2]
        for c, w, t, h in zip(dk.cells, dk.weights, dk.thrust_N, dk.hubs):
            assert fz[tuple(c.T)].sum() == pytest.approx(-t / dk.units.force_unit_N, rel=1e-5)
            ctr = rig.box.cell_of(h)
            r = np.hypot(c[:, 0] - ctr[0], c[:, 1] - ctr[1]) * rig.box.dx_m / blade.radius_m
            per_area = fz[tuple(c.T)] / w
            inner, outer = per_area[r < 0.45].mean(), per_area[r > 0.75].mean()
            if kind == "uniform":
                assert np.allclose(per_area, per_area[0], rtol=1e-5)
            elif kind == "linear":
                assert outer / inner > 2.0  # tip-heavy
            else:
                assert inner / outer > 1.1 and np.all(fz[tuple(c[r < blade.root_cutout].T)] == 0)
        for a, b in zip(dk.weights, rigs["uniform"].disks.weights):
            assert np.array_equal(a, b)
    with pytest.raises(ValueError, match="rotor loading"):
        _hover_small(rotor_loading="elliptic")


def test_the_round_duct_wall_is_a_wall_function_where_the_flat_walls_are():
    # the pipe's stair faces reflect with the log law's stress, like the flat
    # floors and the airframe block; --walls wall gives the bounce-back back
    duct = get_scene("duct")
    com = (0.0, 0.0, duct.duct.z_c_m - duct.duct.half_width_m + 2 * 0.19 - 0.05)
    kw = dict(units=AIR_DX8, half_width_m=duct.duct.half_width_m, length_x_m=0.96, above_m=1.0, below_m=1.0)
    rigs = {w: build_hover(duct, com, flat_walls=w, **kw) for w in ("wall-function", "wall")}
    pipe = scene_solid(duct, rigs["wall"].box)[1:-1, 1:-1, 1:-1]
    assert pipe.any()
    wf, bb = rigs["wall-function"].sim, rigs["wall"].sim
    block = wf.solid_pad[1:-1, 1:-1, 1:-1] & ~pipe  # the airframe's cells
    assert block.any() and np.array_equal(wf._wf_solid_pad[1:-1, 1:-1, 1:-1], pipe | block)
    assert not (bb._wf_solid_pad[1:-1, 1:-1, 1:-1] & pipe).any()
    assert len(wf._wf_links) > len(bb._wf_links) + 100  # the airframe block's links plus the pipe's
    for rig in rigs.values():
        rig.step(300)
    assert rigs["wall-function"].disks.thrust_N.sum() != rigs["wall"].disks.thrust_N.sum()
