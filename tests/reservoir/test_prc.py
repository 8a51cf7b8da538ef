"""DeepPRC: determinism, fading memory, couplings, validation, modes."""

import numpy as np
import pytest

from reservoir import DeepPRC, Ridge, ReservoirStateError, db_to_field_ratio, db_to_power_ratio
from reservoir.calibration import compare_modes

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board

MODES = ["map", "laser"]


def _inputs(T, seed=0, n=3):
    return np.random.default_rng(seed).uniform(-1, 1, size=(T, n))


def test_db_conversions():
    assert db_to_field_ratio(-30) == pytest.approx(0.0316, abs=5e-5)
    assert db_to_field_ratio(-5) == pytest.approx(0.562, abs=5e-4)
    assert db_to_power_ratio(-30) == pytest.approx(1e-3)
    assert db_to_power_ratio(-5) == pytest.approx(0.316, abs=5e-4)
    assert db_to_field_ratio(-5) ** 2 == pytest.approx(db_to_power_ratio(-5))


def test_laser_couplings_use_field_ratios():
    from reservoir import _kernels as K

    r = DeepPRC(mode="laser", n_layers=1, n_nodes=5)
    tau_in = r.laser.tau_in
    kfr, kfi, kinj, delay = (r._lay[0, i] for i in (K.Y_KFR, K.Y_KFI, K.Y_KINJ, K.Y_DELAY))
    assert kfr * tau_in == pytest.approx(0.031623, rel=1e-4)
    assert kfi == 0.0
    assert kinj * tau_in == pytest.approx(0.562341, rel=1e-4)
    assert delay * r.laser.dt == pytest.approx(r.laser.theta * 5)
    assert r.delay_s == pytest.approx(r.laser.theta * 5)


@pytest.mark.parametrize("mode", MODES)
def test_shapes_and_determinism(mode):
    U = _inputs(40)
    a = DeepPRC(mode=mode, seed=3)
    b = DeepPRC(mode=mode, seed=3)
    c = DeepPRC(mode=mode, seed=4)
    assert a.n_features == 200
    Fa, Fb, Fc = a.run(U), b.run(U), c.run(U)
    assert Fa.shape == (40, 200)
    assert np.all(np.isfinite(Fa))
    np.testing.assert_array_equal(Fa, Fb)
    assert not np.allclose(Fa, Fc)
    # step() and run() agree, and reset() returns to the same rest state
    a.reset()
    steps = np.array([a.step(u) for u in U])
    np.testing.assert_allclose(steps, Fa, rtol=0, atol=1e-12)
    # step returns a fresh array each time (safe to keep until the target arrives)
    a.reset()
    f1 = a.step(U[0])
    f1c = f1.copy()
    a.step(U[1])
    np.testing.assert_array_equal(f1, f1c)


def test_seed_accepts_generator_and_none():
    g = np.random.default_rng(5)
    DeepPRC(seed=g).run(_inputs(3))
    DeepPRC(seed=None).run(_inputs(3))


@pytest.mark.parametrize("mode", MODES)
def test_fading_memory(mode):
    """Two different initial states driven by the same input converge."""
    U = _inputs(60, seed=1)
    a = DeepPRC(mode=mode, seed=0)
    b = DeepPRC(mode=mode, seed=0)
    st = b.get_state()
    rng = np.random.default_rng(9)
    if mode == "map":
        st["x"] = st["x"] * rng.uniform(0.3, 1.7, st["x"].shape)
    else:
        st["carriers"] = st["carriers"] * 1.02
        st["field_im"] = st["field_im"] + 60.0
        st["field_re"] = st["field_re"] * 0.7
    b.set_state(st)
    Fa, Fb = a.run(U), b.run(U)
    early = np.abs(Fa[0] - Fb[0]).max()
    late = np.abs(Fa[-10:] - Fb[-10:]).max()
    assert early > 1e-3
    assert late < 1e-6 * max(1.0, early)


@pytest.mark.parametrize("mode", MODES)
def test_state_snapshot_restore(mode):
    r = DeepPRC(mode=mode, seed=0)
    U = _inputs(20)
    r.run(U[:10])
    snap = r.get_state()
    tail = r.run(U[10:])
    r.set_state(snap)
    np.testing.assert_array_equal(r.run(U[10:]), tail)
    with pytest.raises(ReservoirStateError):
        r.set_state({"mode": mode})
    other = "laser" if mode == "map" else "map"
    with pytest.raises(ReservoirStateError, match="not a"):
        r.set_state({"mode": other})


def test_laser_noise_is_seeded():
    U = _inputs(10)
    kw = dict(mode="laser", n_layers=2, n_nodes=10, laser={"noise_beta": 1e-5})
    a, b = DeepPRC(seed=2, **kw), DeepPRC(seed=2, **kw)
    quiet = DeepPRC(seed=2, mode="laser", n_layers=2, n_nodes=10)
    Fa, Fb, Fq = a.run(U), b.run(U), quiet.run(U)
    np.testing.assert_array_equal(Fa, Fb)
    assert not np.allclose(Fa, Fq)
    # run() draws the same noise as step() after step()
    c = DeepPRC(seed=2, **kw)
    np.testing.assert_array_equal(np.array([c.step(u) for u in U]), Fa)
    # the snapshot carries the noise generator: replay is exact
    a.reset()
    s = a.get_state()
    x1 = a.step(U[0])
    a.set_state(s)
    np.testing.assert_array_equal(a.step(U[0]), x1)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "bad, match",
    [
        (np.array([0.0, np.nan, 1.0]), "NaN"),
        (np.array([0.0, np.inf, 1.0]), "NaN or inf"),
        (np.zeros(2), "shape"),
        (np.zeros((3, 1)), "shape"),
    ],
)
def test_bad_input_refused(mode, bad, match):
    r = DeepPRC(mode=mode, seed=0)
    before = r.get_state()
    with pytest.raises(ValueError, match=match):
        r.step(bad)
    after = r.get_state()
    for k in before:
        if k != "mode":
            np.testing.assert_array_equal(before[k], after[k])
    U = _inputs(5)
    U[3, 1] = np.nan
    with pytest.raises(ValueError, match="row 3"):
        r.run(U)
    with pytest.raises(ValueError, match="shape"):
        r.run(np.zeros((5, 2)))


def test_constructor_validation():
    with pytest.raises(ValueError, match="mode"):
        DeepPRC(mode="optical")
    with pytest.raises(ValueError, match="n_nodes"):
        DeepPRC(n_nodes=0)
    with pytest.raises(ValueError, match="theta / dt"):
        DeepPRC(mode="laser", laser={"dt": 3e-12})
    with pytest.raises(ValueError, match="unknown laser"):
        DeepPRC(mode="laser", laser={"wavelength": 1.55e-6})


def test_scaling_is_part_of_the_model():
    U = np.column_stack([np.linspace(-3, 3, 50), np.linspace(20, 40, 50), np.full(50, 2.0)])
    r = DeepPRC(seed=0)
    h0 = r.config_hash()
    r.fit_scaling(U)
    sc = r.input_scaling
    assert sc["lo"][0] < -3 and sc["hi"][0] > 3
    assert sc["lo"][2] < 2.0 < sc["hi"][2]  # constant channel: finite range
    assert r.config_hash() != h0
    with pytest.raises(ValueError):
        r.set_scaling([0, 0, 0], [0, 1, 1])


def test_map_is_calibrated_against_laser():
    """The map tracks the laser's node intensities on a fresh input."""
    U = _inputs(120, seed=7)
    las = DeepPRC(mode="laser", seed=0)
    mp = DeepPRC(mode="map", seed=0)
    cmp = compare_modes(las, mp, U)
    assert cmp["corr"][0] > 0.95
    assert min(cmp["corr"]) > 0.75


def _recall_task(T=1200, seed=0):
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1, 1, T)
    # short memory and a nonlinearity: y(t) = u(t-1) * u(t-2) + 0.5 u(t-3)
    y = np.zeros(T)
    y[3:] = u[2:-1] * u[1:-2] + 0.5 * u[:-3]
    return u[:, None], y


@pytest.mark.parametrize("mode", MODES)
def test_learns_short_memory_task_better_than_linear(mode):
    U, y = _recall_task(800 if mode == "laser" else 1200)
    n = len(y)
    tr, te = slice(20, 2 * n // 3), slice(2 * n // 3, n)
    res = DeepPRC(n_inputs=1, mode=mode, seed=0)
    res.fit_scaling(U)
    R = res.run(U)
    rd = Ridge(alpha=1e-6).fit(R[tr], y[tr])
    err_prc = np.sqrt(np.mean((rd.predict(R[te]) - y[te]) ** 2)) / y[te].std()
    lin = Ridge(alpha=1e-9).fit(U[tr], y[tr])
    err_lin = np.sqrt(np.mean((lin.predict(U[te]) - y[te]) ** 2)) / y[te].std()
    assert err_lin > 0.95  # memoryless linear cannot do it
    assert err_prc < 0.5, (err_prc, err_lin)


def test_config_roundtrip():
    r = DeepPRC(mode="map", seed=11, n_layers=2, n_nodes=8)
    r.fit_scaling(_inputs(30) * 5)
    r2 = DeepPRC.from_config(r.config(), r.masks)
    assert r2.config_hash() == r.config_hash()
    U = _inputs(10)
    r.reset()
    np.testing.assert_array_equal(r.run(U), r2.run(U))


# ------------------------------------------------------------------ WDM
@pytest.mark.board
def test_wdm_at_zero_detuning_is_the_summed_field_split_in_power():
    # n carriers of amplitude E_ref/sqrt(n), all at the slave's frequency, add up
    # to the summed field sqrt(n) times stronger: 10 log10(3) dB more injection
    # (one layer: the same dB also sets the coupling between layers)
    U = np.random.default_rng(0).uniform(-1, 1, (40, 3))
    kw = dict(mode="laser", n_layers=1, n_nodes=10, seed=1)
    summed = DeepPRC(injection_db=-5.0, **kw).run(U)
    wdm = DeepPRC(injection_db=-5.0 - 10 * np.log10(3), wdm_detuning_GHz=(0, 0, 0), **kw).run(U)
    np.testing.assert_allclose(wdm, summed, rtol=1e-9, atol=1e-12)


@pytest.mark.board
def test_wdm_carriers_tell_channels_apart_that_a_shared_mask_mixes():
    # one mask for all three inputs: the summed field carries only their sum,
    # the detuned carriers let a readout recover each input (and its recent past)
    from reservoir.prc import WDM_DETUNING_GHZ
    from reservoir.tasks import memory_capacity

    U = np.random.default_rng(3).uniform(-1, 1, (900, 3))
    mc = {}
    for name, det in (("summed", None), ("wdm", WDM_DETUNING_GHZ)):
        r = DeepPRC(mode="laser", n_layers=1, n_nodes=20, point="memory", seed=0, wdm_detuning_GHz=det)
        r.masks[:] = r.masks[0]
        r.fit_scaling(U)
        r.reset()
        F = r.run(U)
        mc[name] = [memory_capacity(F, U[:, c], range(0, 4), slice(10, 600), slice(600, 900))["mc"]
                    for c in range(3)]
    assert min(mc["wdm"]) > max(mc["summed"]) + 0.5, mc


def test_wdm_is_refused_where_it_is_not_emulated_and_round_trips_its_config():
    with pytest.raises(ValueError, match="laser mode only"):
        DeepPRC(mode="map", wdm_detuning_GHz=(-25, 0, 25))
    with pytest.raises(ValueError, match="whole multiples of the clock rate 1 GHz"):
        DeepPRC(mode="laser", wdm_detuning_GHz=(-25.5, 0, 25))
    with pytest.raises(ValueError, match="needs 3 finite values"):
        DeepPRC(mode="laser", wdm_detuning_GHz=(0, 25))
    r = DeepPRC(mode="laser", n_layers=1, n_nodes=10, wdm_detuning_GHz=(-20, 0, 20))
    r2 = DeepPRC.from_config(r.config(), r.masks)
    assert r2.config_hash() == r.config_hash() != DeepPRC(mode="laser", n_layers=1, n_nodes=10).config_hash()
    U = np.random.default_rng(0).uniform(-1, 1, (10, 3))
    r.reset()
    np.testing.assert_array_equal(r.run(U), r2.run(U))


def test_each_layer_can_have_its_own_feedback_loop_and_injection():
    """Per-layer points: the layers alike give the reservoir-wide features;
    changing one layer's loop changes that layer and those downstream of it,
    never the ones before it (the injection is one-way); the config keeps it."""
    U = _inputs(60, seed=5)
    base = DeepPRC(mode="laser", n_layers=3, n_nodes=8, seed=2)
    alike = DeepPRC(mode="laser", n_layers=3, n_nodes=8, seed=2, layers=[{}, {}, {}])
    F = base.run(U)
    np.testing.assert_array_equal(alike.run(U), F)
    own = [{}, {"feedback_db": -6.0, "feedback_phase": 1.2, "delay_offset_nodes": 2}, {"injection_db": 0.0}]
    het = DeepPRC(mode="laser", n_layers=3, n_nodes=8, seed=2, layers=own)
    H = het.run(U)
    np.testing.assert_array_equal(H[:, :8], F[:, :8])
    for layer in (1, 2):
        assert np.abs(H[:, 8 * layer : 8 * (layer + 1)] - F[:, 8 * layer : 8 * (layer + 1)]).max() > 1e-3
    assert het.layer_points()[1] == {"injection_db": -5.0, "feedback_db": -6.0, "feedback_phase": 1.2,
                                     "delay_offset_nodes": 2}
    assert base.config() != het.config() and base.config_hash() != het.config_hash()
    het.fit_scaling(U)
    again = DeepPRC.from_config(het.config(), het.masks)
    het.reset()
    np.testing.assert_array_equal(again.run(U), het.run(U))
    assert again.config_hash() == het.config_hash()


@pytest.mark.parametrize("kw, match", [
    ({"mode": "map", "layers": [{}] * 4}, "mode='laser' only"),
    ({"mode": "laser", "layers": [{}] * 3}, "one dict per layer"),
    ({"mode": "laser", "layers": [{"gain": 1.0}] + [{}] * 3}, "unknown key"),
    ({"mode": "laser", "layers": [{"feedback_db": float("nan")}] + [{}] * 3}, "finite number"),
    ({"mode": "laser", "layers": [{"delay_offset_nodes": -1}] + [{}] * 3}, "non-negative integer"),
    ({"mode": "laser", "layers": 5}, "sequence"),
])
def test_bad_per_layer_points_are_refused_with_the_reason(kw, match):
    with pytest.raises(ValueError, match=match):
        DeepPRC(**kw)
