"""The LBM-derived reduced residual model (flowsim.lbm.reduced, .derive)."""
import json
import math
from pathlib import Path

import numpy as np
import pytest

from flowsim.aero.base import AeroInput
from flowsim.lbm import derive
from flowsim.lbm.reduced import (DEFAULT_PATH, ReducedLBMResidual, ReducedModelFileError, derivation_box,
                                 derivation_rotor_inflow, load_tables)
from flowsim.lbm.rotor import DEFAULT_INFLOW, LOADINGS
from flightcore.scenes import Scene, get_scene
from flowsim.vehicle.params import P600

R = P600["rotor_radius_m"]
DZ = P600["rotor_pos_body_m"][0, 2]
T_H = 3.3 * 9.80665 / 4


def _tables(tau=0.03, gain=0.8):
    ah, ac, aw = np.array([0.0, 0.5, 1.0]), np.array([0.0, 1.0]), np.array([0.0, 0.5])
    H, C, W = np.meshgrid(ah, ac, aw, indexing="ij")
    eta = 1.0 + 0.2 * H**2 + 0.1 * C - 0.05 * W  # a known map
    return {
        "format_version": np.array(1),
        "axis_r_over_h": ah, "axis_r_over_c": ac, "axis_r_over_w": aw,
        "eta_lift": eta, "eta_thrust": eta, "sigma_xyz": np.full(eta.shape + (3,), 0.01),
        "tau_unsteady_s": np.array(0.05),
        "dyn_r_over_h": np.array([0.0, 1.0]), "dyn_tau_s": np.array([tau, tau]),
        "dyn_gain": np.array([gain, gain]),
        "kappa_free_air": np.array(0.95), "dx_m": np.array(0.04),
        "provenance_json": np.array(json.dumps({"test": True})),
    }


def _write(tmp_path, **over):
    t = _tables()
    t.update(over)
    p = tmp_path / "m.npz"
    np.savez(p, **t)
    return p


def _inp(z_com, T=T_H):
    com = np.array([0.0, 0.0, z_com])
    return AeroInput(0.0, com, np.zeros(3), np.eye(3), com + P600["rotor_pos_body_m"], np.full(4, T))


def test_loads_and_reproduces_the_map_at_its_nodes(tmp_path):
    m = ReducedLBMResidual.from_file(_write(tmp_path), unsteady=False)
    t = _tables()
    for i, sh in enumerate(t["axis_r_over_h"]):
        for j, sc in enumerate(t["axis_r_over_c"]):
            for k, sw in enumerate(t["axis_r_over_w"]):
                h, c, w = (math.inf if s == 0 else R / s for s in (sh, sc, sw))
                assert float(m.eta(h, c, w)) == pytest.approx(t["eta_lift"][i, j, k], abs=1e-12)
    # clearances beyond the grid: free air; closer than its nearest node: held
    assert float(m.eta(100.0)) == pytest.approx(1.0, abs=1e-3)
    assert float(m.eta(0.5 * R)) == pytest.approx(float(m.eta(R)))
    # in a scene: static residual = sum (eta - 1) T at every rotor's own clearance
    f = m.step(_inp(R - DZ), get_scene("ground"), 0.01)
    assert f[2] == pytest.approx(0.2 * 4 * T_H, rel=1e-9)


@pytest.mark.parametrize("mutate,msg", [
    (lambda p: p.write_bytes(b"not a zip at all"), "corrupt"),
    (lambda p: p.write_bytes(p.read_bytes()[:200]), "corrupt"),
])
def test_refuses_a_corrupt_file(tmp_path, mutate, msg):
    p = _write(tmp_path)
    mutate(p)
    with pytest.raises(ReducedModelFileError, match=msg):
        ReducedLBMResidual.from_file(p)


@pytest.mark.parametrize("over,msg", [
    ({"eta_lift": np.ones((2, 2, 2))}, "shape"),
    ({"dyn_tau_s": np.array([0.03, -1.0])}, "positive"),
    ({"format_version": np.array(99)}, "format"),
    ({"sigma_xyz": np.full((3, 2, 2, 3), np.nan)}, "non-finite"),
    ({"axis_r_over_h": np.array([0.2, 0.5, 1.0])}, "start at 0"),
])
def test_refuses_inconsistent_tables(tmp_path, over, msg):
    with pytest.raises(ReducedModelFileError, match=msg):
        load_tables(_write(tmp_path, **over))


def test_missing_file_says_how_to_regenerate(tmp_path):
    with pytest.raises(ReducedModelFileError, match="flowsim.lbm.derive"):
        load_tables(tmp_path / "nope.npz")


def test_step_response_has_the_identified_time_constant(tmp_path):
    tau, gain = 0.03, 0.8
    m = ReducedLBMResidual.from_file(_write(tmp_path), unsteady=False)
    scene = Scene("free", "", ground_z_m=None)
    z = 10.0
    m.step(_inp(z, T_H), scene, 0.01)
    d = np.array([m.step(_inp(z, 1.2 * T_H), scene, 0.01)[2] for _ in range(20)])
    dT = 0.2 * 4 * T_H
    k = np.arange(1, 21)
    assert np.allclose(d, gain * dT * np.exp(-k * 0.01 / tau), rtol=1e-9)
    # and derive's fit recovers it from such a response
    tau_fit, g_fit, a = derive.fit_step(1.5 + d, dT)
    assert tau_fit == pytest.approx(tau, rel=0.03) and g_fit == pytest.approx(gain, rel=0.03)


def test_unsteady_part_is_seeded_and_has_its_std(tmp_path):
    m = ReducedLBMResidual.from_file(_write(tmp_path), seed=3)
    scene = Scene("free", "", ground_z_m=None)
    inp = _inp(10.0)
    a = np.array([m.step(inp, scene, 0.01) for _ in range(1500)])
    m.reset(3)
    b = np.array([m.step(inp, scene, 0.01) for _ in range(300)])
    assert np.array_equal(a[:300], b)
    assert a[:, 2].std() == pytest.approx(0.01 * 4 * T_H, rel=0.25)
    r1 = np.mean([np.corrcoef(a[1:, k], a[:-1, k])[0, 1] for k in range(3)])
    assert r1 == pytest.approx(math.exp(-0.01 / 0.05), abs=0.06)


@pytest.mark.skipif(not DEFAULT_PATH.exists(), reason="shipped reduced model not generated")
def test_shipped_file_is_sane():
    m = ReducedLBMResidual.from_file(DEFAULT_PATH, unsteady=False)
    p = m.provenance
    for key in ("dx_m", "dt_s", "date_utc", "cases", "runtime_s", "heldout", "git_commit"):
        assert key in p
    # derived with the rotors the validations run (flowsim validate, the live coupling)
    assert derivation_rotor_inflow(m.tables) == DEFAULT_INFLOW and p["rotor"].endswith(f", {DEFAULT_INFLOW} inflow")
    eta = [float(m.eta(z * R)) for z in (1.0, 2.0, 4.0)]
    # ground effect: more lift near the floor, falling with height, ~free air far away
    assert eta[0] > eta[1] > eta[2] > 0.97 and eta[0] > 1.05
    assert float(m.eta(math.inf)) == pytest.approx(1.0)


def test_quick_derivation_end_to_end(tmp_path, monkeypatch):
    # the smallest sweep derive can run: two floor nodes, no roof/walls
    cfg = dict(derive.QUICK, r_over_h=(0.0, 1.0), r_over_c=(0.0,), r_over_w=(0.0,), t_s=0.06, average_s=0.03,
               step_s=0.04, half_width_m=0.8, heldout_static=((2.0, None, None),), heldout_step_h=2.0)
    tables = derive.derive(cfg, progress=lambda m: None)
    p = tmp_path / "q.npz"
    np.savez(p, **tables)
    m = ReducedLBMResidual.from_file(p)
    assert m.tables["eta_lift"].shape == (2, 1, 1)
    assert derivation_box(m.tables) == (0.8, 0.8, 1.2)  # the box its kappa and map were measured on
    assert float(m.tables["eta_lift"][1, 0, 0]) > 1.0  # floor at h = R lifts
    # one side wall 2 R from the near hubs, at both floor nodes: the lateral table
    assert m.tables["lat_coef"].shape == (2, 2) and m.tables["lat_coef"][:, 0].tolist() == [0.0, 0.0]
    assert len(m.provenance["lateral_runs"]) == 2 and np.isfinite(m.tables["lat_coef"]).all()
    held = json.loads(str(m.tables["heldout_json"]))
    assert np.isfinite(held["static_mean_nrmse"]) and np.isfinite(held["step"]["nrmse"])
    # the envelope check hovers the LBM off the grid (off centre in the culvert) against that file
    env = derive.check_envelope(p, cfg, cases=(derive.ENVELOPE[1],), progress=lambda m: None)
    (case,) = env["cases"]
    assert case["min_clearance_over_r"]["wall"] == pytest.approx((1.2 - 0.5 - derive.HUB_Y_M) / derive.R_M)
    assert case["error_z_N"] == pytest.approx(case["reduced_z_N"] - case["lbm_z_mean_N"])
    assert case["error_y_N"] == pytest.approx(case["reduced_y_N"] - case["lbm_y_mean_N"])
    assert np.isfinite(case["lbm_y_mean_N"]) and case["lbm_z_std_N"] > 0
    assert env["rms_error_z_N"] == pytest.approx(abs(case["error_z_N"]))


def test_multilinear_matches_scipy():
    from scipy.interpolate import RegularGridInterpolator

    from flowsim.lbm.reduced import multilinear

    rng = np.random.default_rng(1)
    axes = (np.array([0.0, 0.25, 0.5, 1.0]), np.array([0.0, 0.5, 1.0]), np.array([0.0, 0.5]))
    v = rng.normal(size=(4, 3, 2))
    q = rng.uniform(0, 1, size=(50, 3)) * np.array([1.0, 1.0, 0.5])
    ref = RegularGridInterpolator(axes, v)(q)
    assert np.allclose(multilinear(axes, v, q), ref, atol=1e-12)


def test_flight_terms_lag_the_map_and_add_the_climb_rate(tmp_path):
    tau, k_vz = 0.08, 0.05
    m = ReducedLBMResidual.from_file(_write(tmp_path, flight_tau_s=np.array(tau), flight_k_vz=np.array(k_vz)),
                                     unsteady=False)
    scene = get_scene("ground")
    m.step(_inp(10.0), Scene("free", "", ground_z_m=None), 0.01)  # free air: eta = 1
    # jump to h = R: the static residual approaches 0.2 * T_sum with tau
    f = np.array([m.step(_inp(R - DZ), scene, 0.01)[2] for _ in range(30)])
    k = np.arange(1, 31)
    assert np.allclose(f, 0.2 * 4 * T_H * (1 - np.exp(-k * 0.01 / tau)), rtol=1e-9)
    # a climb rate adds k_vz (v_z / v_i) T_sum
    com = np.array([0.0, 0.0, R - DZ])
    climb = AeroInput(0.0, com, np.array([0.0, 0.0, 1.0]), np.eye(3), com + P600["rotor_pos_body_m"],
                      np.full(4, T_H))
    for _ in range(200):
        m.step(_inp(R - DZ), scene, 0.01)
    f_hold = m.step(_inp(R - DZ), scene, 0.01)[2]
    f_climb = m.step(climb, scene, 0.01)[2]
    assert f_climb - f_hold == pytest.approx(k_vz / m.v_i * 4 * T_H, rel=1e-6)
    with pytest.raises(ReducedModelFileError, match="positive"):
        load_tables(_write(tmp_path, flight_tau_s=np.array(-1.0)))


def test_lateral_pull_towards_the_near_wall_and_none_midway(tmp_path):
    al = np.array([0.0, 0.25, 0.5, 1.0])
    lat = np.array([[0.0, 0.01, 0.03, 0.08]] * 3)  # per rotor, per commanded newton; same at every R/h
    m = ReducedLBMResidual.from_file(_write(tmp_path, lat_r_over_w=al, lat_coef=lat), unsteady=False)
    scene = get_scene("confined")  # box culvert, walls at y = +-1.2 m
    centred = m.step(_inp(1.0), scene, 0.01)
    assert centred[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    # 0.6 m towards +y: every rotor is pulled to the +y wall, by l at its own clearance
    com = np.array([0.0, 0.6, 1.0])
    hubs = com + P600["rotor_pos_body_m"]
    f = m.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, np.full(4, T_H)), scene, 0.01)
    want = sum(np.interp(R / (1.2 - h[1]), al, lat[0]) * T_H for h in hubs)
    assert f[0] == pytest.approx(0.0, abs=1e-9) and f[1] == pytest.approx(want, rel=1e-9) and want > 0.1
    # closer to the wall than the static map's last R/w node (0.5 here): the lateral table's own axis
    com = np.array([0.0, 0.85, 1.0])
    hubs = com + P600["rotor_pos_body_m"]
    f = m.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), hubs, np.full(4, T_H)), scene, 0.01)
    near = [R / (1.2 - h[1]) for h in hubs]
    assert max(near) > 0.5
    want_near = sum(np.interp(x, al, lat[0]) * T_H for x in near)
    assert f[1] == pytest.approx(want_near, rel=1e-9)
    # and mirrored
    com = np.array([0.0, -0.6, 1.0])
    f = m.step(AeroInput(0.0, com, np.zeros(3), np.eye(3), com + P600["rotor_pos_body_m"], np.full(4, T_H)),
               scene, 0.01)
    assert f[1] == pytest.approx(-want, rel=1e-9)
    # no side wall in the scene: no lateral force
    assert m.step(_inp(1.0), get_scene("ground"), 0.01)[:2] == pytest.approx([0.0, 0.0], abs=1e-12)
    with pytest.raises(ReducedModelFileError, match="come together"):
        load_tables(_write(tmp_path, lat_r_over_w=al))
    with pytest.raises(ReducedModelFileError, match="lat_coef"):
        load_tables(_write(tmp_path, lat_r_over_w=al, lat_coef=lat[:, :2]))


def test_fit_lateral_recovers_per_rotor_coefficients():
    al = np.array([0.0, 0.25, 0.5, 1.0])
    truth = np.array([0.0, 0.01, 0.03, 0.08])
    # the single-wall hover at x feels two rotors at x and two at the far hubs' clearance
    far = lambda x: R / (R / x + 2 * derive.HUB_Y_M)  # noqa: E731
    f = [2 * np.interp(x, al, truth) + 2 * np.interp(far(x), al, truth) for x in al[1:]]
    assert derive.fit_lateral(al[1:], np.array(f), al) == pytest.approx(truth, abs=1e-12)


def test_low_culvert_adds_roof_suction_at_the_top_of_its_band_only():
    """The adaptation scene: the shipped model's roof suction lifts the vehicle
    at the top of the low culvert's band well above the ground scene's ground
    effect at the same height, and hardly at the bottom."""
    m = ReducedLBMResidual.from_file(DEFAULT_PATH, unsteady=False)
    low, ground = get_scene("low-culvert"), get_scene("ground")

    def static(scene, z):
        m.reset(0)
        return float(m.step(_inp(z), scene, 0.01)[2])

    top, bottom = low.z_max_m, low.z_min_m
    assert low.clearances(0, 0, top + DZ)[1] == pytest.approx(0.35, abs=1e-9)  # rotor plane to roof
    # 1.12 N (the map's residual there 1.59 N against the LBM's 1.03 N, see
    # docs/lbm/envelope-check.json; 1.44 N with the model of 2026-12-18,
    # whose disks saw their mean inflow, 1.02 N with the one derived in the
    # smaller box before it, 0.97 N with a no-slip airframe block); at the
    # bottom 0.17 N (0.21 N and 0.10 N before)
    top_gain = static(low, top) - static(ground, top)
    assert top_gain > 0.8
    assert abs(static(low, bottom) - static(ground, bottom)) < 0.2 * top_gain


def test_derive_cli_refuses_bad_run_settings(capsys):
    for argv, msg in ((["--time-s", "-1"], "--time-s must be a positive number"),
                      (["--half-width", "nan"], "--half-width must be a positive number"),
                      (["--time-s", "0.1", "--average-s", "0.2"], "longer than the run")):
        with pytest.raises(SystemExit) as exc:
            derive.main(["--out", "unused.npz", "--check-envelope", *argv])
        assert exc.value.code == 2 and msg in capsys.readouterr().err


def test_derive_cli_run_settings_reach_the_envelope_check(tmp_path, capsys, monkeypatch):
    # the flags replace the sweep's run length, window and box; the real check runs, on one case
    monkeypatch.setattr(derive, "QUICK_ENVELOPE", (derive.ENVELOPE[7],))
    rc = derive.main(["--out", str(DEFAULT_PATH), "--check-envelope", "--quick", "--quiet", "--time-s", "0.05",
                      "--average-s", "0.02", "--half-width", "0.72", "--above", "0.48", "--below", "0.64"])
    res = json.loads(capsys.readouterr().out)
    assert rc == 0 and res["run_s"] == 0.05 and res["average_s"] == 0.02
    assert res["box_m"] == {"half_width": 0.72, "above": 0.48, "below": 0.64}
    (case,) = res["cases"]
    assert np.isfinite(case["lbm_z_mean_N"]) and case["thrust_factor"] == derive.ENVELOPE[7][4]


N_RESOLUTION_ROWS = 16
LARGE_BOX_DEVELOPING_DX = (0.04, 0.0267, 0.02)


def _resolution_record() -> dict:
    """docs/lbm/ground-effect-resolution.json (docs/lbm/README.md)."""
    return json.loads((Path(__file__).parents[3] / "docs/lbm/ground-effect-resolution.json").read_text())


def test_the_ground_effect_resolution_record_adds_up():
    # docs/lbm/ground-effect-resolution.json (docs/lbm/README.md): every
    # row's ratios are its runs' forces over its free-air run, and the figures
    # quoted from it hold: the settled lift converges between 0.0267 and 0.02 m
    rec = _resolution_record()
    small = {"half_width": 1.2, "above": 1.0, "below": 2.0}  # the box before 8cdc9b2
    large = {"half_width": 2.0, "above": 1.6, "below": 2.4}  # validate's default from 8cdc9b2 (derive.FULL)
    assert all(r["box_m"] in (small, large) for r in rec["runs"])
    both = {(r["box_m"]["half_width"], r["airframe_wall"], r["window"], round(r["dx_m"], 4)): r for r in rec["runs"]}
    assert len(both) == len(rec["runs"]) == N_RESOLUTION_ROWS
    rows = {k[1:]: r for k, r in both.items() if k[0] == small["half_width"]}
    assert len(rows) == 11
    for r in rec["runs"]:
        free = r["free_air"]
        t, b = np.array(r["rotor_thrust_N"]), np.array(r["airframe_z_N"])
        assert r["z_over_r"] == [1.0, 2.0, 4.0]
        assert np.allclose(r["thrust_ratio"], t / free["rotor_thrust_N"], atol=2e-4)
        assert np.allclose(r["lift_ratio"], (t + b) / (free["rotor_thrust_N"] + free["airframe_z_N"]), atol=2e-4)
    for wall, agree in (("wall", 0.02), ("wall-function", 0.03)):
        fine, finer = rows[(wall, "settled", 0.0267)], rows[(wall, "settled", 0.02)]
        assert np.abs(np.subtract(fine["lift_ratio"], finer["lift_ratio"])).max() < agree
        assert all(x < 1.0 for x in finer["thrust_ratio"][1:])  # rotors below free air at z/R = 2, 4
    # the wall-function block: a smaller free-air download at 0.04 m, and the
    # rotor thrust ratio at z/R = 2 below the band (validate's passed: false)
    for window in ("developing", "settled"):
        old, new = rows[("wall", window, 0.04)], rows[("wall-function", window, 0.04)]
        assert new["free_air"]["airframe_z_N"] > old["free_air"]["airframe_z_N"] + 0.4
    dev = rows[("wall-function", "developing", 0.04)]
    assert dev["thrust_ratio_in_band"] == [True, False, True]
    assert dev["thrust_ratio"][1] < rec["references"]["cheeseman_bennett"][1] - 0.01
    # in the derivation's box (docs/lbm/README.md): the validation's numbers at
    # 0.04 m, and the rotor ratio at z/R = 2 falling on finer lattices
    big = {k[1:]: r for k, r in both.items() if k[0] == large["half_width"]}
    dev = big[("wall-function", "developing", 0.04)]
    assert dev["thrust_ratio"] == pytest.approx([1.116, 0.996, 1.002], abs=6e-4)
    assert dev["lift_ratio"] == pytest.approx([1.298, 1.123, 1.027], abs=6e-4)
    fine = [big[("wall-function", "developing", dx)]["thrust_ratio"][1] for dx in LARGE_BOX_DEVELOPING_DX]
    assert all(a > b for a, b in zip(fine, fine[1:])) and fine[-1] < 0.97
    # and so does the settled one, down to the 0.02 m row, whose lift ratio
    # is inside the band at z/R = 2 and 4 and rotor ratio at z/R = 1 only
    finest = rec["settled_finest_large_box"]["run"]
    assert (finest["window"], finest["dx_m"], finest["z_over_r"], finest["box_m"]) == (
        "settled", 0.02, [1.0, 2.0, 4.0], large)
    t, b, free = np.array(finest["rotor_thrust_N"]), np.array(finest["airframe_z_N"]), finest["free_air"]
    assert finest["thrust_ratio"] == pytest.approx(t / free["rotor_thrust_N"], abs=2e-4)
    assert finest["lift_ratio"] == pytest.approx((t + b) / (free["rotor_thrust_N"] + free["airframe_z_N"]), abs=2e-4)
    assert finest["thrust_ratio"] == pytest.approx([1.101, 0.955, 0.959], abs=6e-4)
    assert finest["lift_ratio"] == pytest.approx([1.269, 1.064, 1.015], abs=6e-4)
    settled = [big[("wall-function", "settled", dx)] for dx in (0.04, 0.0267)]
    assert settled[0]["thrust_ratio"][1] > settled[1]["thrust_ratio"][1] > finest["thrust_ratio"][1]
    assert [r["lift_ratio"][0] for r in settled] == pytest.approx([1.329, 1.279], abs=6e-4)
    ref = rec["references"]  # the band: Cheeseman-Bennett - 0.01 to Sanchez-Cuevas K_b = 2 + 0.01
    lo = np.array(ref["cheeseman_bennett"]) - 0.01
    hi = np.array(ref["sanchez_cuevas_kb2"]) + 0.01
    for key, inside in (("thrust_ratio", [True, False, False]), ("lift_ratio", [False, True, True])):
        v = np.array(finest[key])
        assert finest[key + "_in_band"] == inside == ((v >= lo) & (v <= hi)).tolist()
    # so does the four rotors' without the block, and one disk's does not
    # (docs/lbm/single-disk.json): the drop is the rotors' interaction
    # (developing at 0.04, 0.0267 and 0.02 m; settled at 0.02 m, under the
    # block's 0.955); the developing 0.02 m hover averages over a dip
    runs = rec["rotors_only"]["runs"]
    at_2r = [r["thrust_ratio"][r["z_over_r"].index(2.0)] for r in runs]
    assert [(r["dx_m"], r["window"]) for r in runs] == [
        (0.04, "developing"), (0.026667, "developing"), (0.02, "developing"), (0.02, "settled")]
    assert at_2r == pytest.approx([0.9998, 0.9584, 0.9058, 0.9645], abs=1e-4)
    assert at_2r[0] - at_2r[1] > 0.03 and at_2r[1] - at_2r[2] > 0.03
    for r in runs[2:]:
        assert r["thrust_ratio"] == pytest.approx(np.array(r["rotor_thrust_N"]) / r["free_air"]["rotor_thrust_N"], abs=2e-4)
    assert 0.95 < at_2r[3] < 1.0 and finest["thrust_ratio"][1] < at_2r[3]
    series = runs[2]["rotor_thrust_every_10ms_N"]
    floor, free = np.array(series["z_over_r_2"]), np.array(series["free_air"])
    peak = int(np.argmax(floor[10:])) + 10  # after the start-up transient
    assert 15 <= peak <= 25 and floor[peak:].min() < 0.93 * floor[peak] and free[-1] > free[peak]
    settled_series = runs[3]["rotor_thrust_every_10ms_N"]  # 1.2 s each, one run's samples apiece
    assert [len(settled_series[k]) for k in ("free_air", "z_over_r_2")] == [120, 120]
    disk = json.loads((Path(__file__).parents[3] / "docs/lbm/single-disk.json").read_text())
    one = [run["thrust_ratio"][1] for run in disk["runs"]]
    assert [run["settings"]["dx_m"] for run in disk["runs"]] == [0.04, 0.026667, 0.02]
    assert max(one) - min(one) < 0.002 and max(one) < min(run["cheeseman_bennett_equal_speed"][1] for run in disk["runs"]) - 0.02
    # nor does the LES closure's constant (0.10 and 0.25 beside flowsim's 0.17)
    cs = disk["smagorinsky_sensitivity"]["runs"]
    base = {k: v for k, v in disk["runs"][0]["settings"].items() if k not in ("smagorinsky", "loading")}
    assert [run["settings"]["smagorinsky"] for run in cs] == [0.10, 0.25] and disk["runs"][0]["settings"]["smagorinsky"] == 0.17
    assert all({k: run["settings"][k] for k in base} == base for run in cs)
    at2 = [run["thrust_ratio"][1] for run in cs]
    assert at2 == pytest.approx([0.989, 0.985], abs=6e-4)
    assert all(abs(r - one[0]) < 0.003 and r < run["cheeseman_bennett_equal_speed"][1] - 0.02 for r, run in zip(at2, cs))
    # nor is it a flow still developing: run 2 s, the ratio falls further, the
    # floor's inflow having risen while free air's held
    late = disk["long_run"]["run"]
    assert late["settings"]["t_s"] == 2.0 and late["z_over_r"] == [2.0]
    assert late["thrust_ratio"][0] == pytest.approx(0.978, abs=6e-4) and late["thrust_ratio"][0] < one[0] - 0.005
    early = disk["runs"][0]
    assert late["rows"][0]["inflow_m_s"] - early["rows"][1]["inflow_m_s"] > 0.03
    assert abs(late["free_air"]["inflow_m_s"] - early["free_air"]["inflow_m_s"]) < 0.01
    # where over the disk: inside 0.7 R the floor slows the inflow, as image
    # theory has it; on the edge ring it speeds it up, at both spacings, and
    # past the edge the air that rises round the disk in free air rises less
    radial = disk["radial"]["runs"]
    assert [run["settings"]["dx_m"] for run in radial] == [0.04, 0.02]
    assert radial[0]["thrust_ratio"] == pytest.approx(early["thrust_ratio"], abs=1e-5)
    for run in radial:
        f = run["free_air"]
        assert f["w_down_outside_m_s"] < -0.5  # rising past the edge
        for row in run["rows"]:
            assert row["w_down_inner_m_s"] < f["w_down_inner_m_s"]
            assert row["w_down_edge_m_s"] > f["w_down_edge_m_s"]
            assert row["w_down_outside_m_s"] > f["w_down_outside_m_s"] + 0.05
        at2 = next(r for r in run["rows"] if r["z_over_r"] == 2.0)
        assert at2["w_down_edge_m_s"] / f["w_down_edge_m_s"] == pytest.approx(1.041, abs=6e-4)
        assert 0.98 < at2["w_down_inner_m_s"] / f["w_down_inner_m_s"] < 0.991
    # nor the lattice's compressibility: half the lattice Mach number, the same ratio
    mach = disk["mach"]["run"]
    assert mach["settings"]["u_ref_lattice"] == 0.05 and mach["z_over_r"] == [2.0]
    assert abs(mach["thrust_ratio"][0] - one[0]) < 0.001
    # a larger box gives back half of that late fall, no more
    wide = disk["long_run_big_box"]["run"]
    assert (wide["settings"]["half_width_m"], wide["settings"]["above_m"], wide["settings"]["t_s"]) == (2.4, 2.0, 2.0)
    assert wide["thrust_ratio"][0] == pytest.approx(0.983, abs=6e-4)
    assert late["thrust_ratio"][0] < wide["thrust_ratio"][0] < wide["cheeseman_bennett_equal_speed"][0] - 0.025
    assert wide["rows"][0]["inflow_ratio"] > 1.01
    # far from the floor it meets Cheeseman-Bennett: the shortfall is the
    # floor's at z/R 1.5-4, not an offset between the boxes; the reference's
    # box depth moves only free air (the floor's boxes are the same, to float32 rounding)
    far = disk["far_field"]["runs"]
    assert [run["settings"]["below_m"] for run in far] == [1.0, 2.0, 4.0] and all(run["z_over_r"] == [4, 6, 8] for run in far)
    assert far[1]["rows"][0]["rotor_thrust_N"] == pytest.approx(early["rows"][2]["rotor_thrust_N"], rel=1e-6)
    assert all(run["rows"][k]["rotor_thrust_N"] == pytest.approx(far[0]["rows"][k]["rotor_thrust_N"], rel=1e-5)
               for run in far for k in range(3))
    ref = [run["free_air"]["rotor_thrust_N"] for run in far]
    assert ref == pytest.approx([8.243, 8.265, 8.275], abs=6e-4) and ref[0] < ref[1] < ref[2]
    two = far[1]
    assert np.abs(np.subtract(two["thrust_ratio"][1:], two["cheeseman_bennett_equal_speed"][1:])).max() < 0.001
    assert two["thrust_ratio"][0] < two["cheeseman_bennett_equal_speed"][0] - 0.006
    # nor is it the open faces' floating pressure: the still air sits several
    # pascals under the faces in the small box and under 0.5 Pa in the large
    # one, and the ratio at z/R = 2 is the same; against the still air the
    # floor raises the pressure under the disk and deepens the suction over it
    small, large = disk["pressure"]["runs"]
    assert (small["settings"]["half_width_m"], large["settings"]["half_width_m"]) == (1.2, 2.4)
    assert small["thrust_ratio"] == pytest.approx(early["thrust_ratio"], abs=1e-5)
    assert max(run["p_top_Pa"] for run in (small["free_air"], *small["rows"])) < -4.9
    assert max(abs(run["p_top_Pa"]) for run in (large["free_air"], *large["rows"])) < 0.5
    assert large["z_over_r"] == [2.0] and abs(large["thrust_ratio"][0] - small["thrust_ratio"][1]) < 0.002
    for run, rows in ((small, small["rows"]), (large, large["rows"])):
        f = run["free_air"]
        for row in rows:
            assert row["p_below_disk_Pa"] - row["p_top_Pa"] > f["p_below_disk_Pa"] - f["p_top_Pa"] + 0.5
            assert row["p_above_disk_Pa"] - row["p_top_Pa"] < f["p_above_disk_Pa"] - f["p_top_Pa"] - 0.3


def test_the_vortex_ring_record_falls_short_of_cheeseman_bennett_as_the_lattice_does():
    # docs/lbm/vortex-ring-disk.json (docs/lbm/README.md): the inviscid free
    # wake of the same disk is under Cheeseman-Bennett at z/R = 2 and 4, for
    # every ring core, step and run length tried, with the lattice's split
    # between the inside and the edge ring
    root = Path(__file__).parents[3] / "docs/lbm"
    rec = json.loads((root / "vortex-ring-disk.json").read_text())
    runs = rec["runs"]
    assert [r["settings"]["core_over_r"] for r in runs] == [0.05, 0.1, 0.05, 0.05]
    for r in runs:
        assert r["z_over_r"] == [1.0, 2.0, 4.0]
        assert r["thrust_ratio"][1] < r["cheeseman_bennett_equal_speed"][1] - 0.015
        assert r["thrust_ratio"][2] < r["cheeseman_bennett_equal_speed"][2] - 0.002
        assert all(i < 1.0 < e for i, e in zip(r["inner_inflow_ratio"], r["edge_inflow_ratio"]))
        for row, t in zip(r["rows"], r["thrust_ratio"]):
            assert t == pytest.approx(row["rotor_thrust_N"] / r["free_air"]["rotor_thrust_N"])
    default, coarse, longer, finer = runs
    assert default["free_air"]["inflow_m_s"] == pytest.approx(default["momentum_inflow_m_s"], rel=0.002)
    assert default["thrust_ratio"] == pytest.approx([1.028, 0.993, 0.999], abs=6e-4)
    assert coarse["thrust_ratio"] == pytest.approx([1.020, 0.985, 0.995], abs=6e-4)
    assert all(abs(r["thrust_ratio"][1] - default["thrust_ratio"][1]) < 0.001 for r in (longer, finer))
    assert default["inner_inflow_ratio"][1] == pytest.approx(0.989, abs=6e-4)
    assert default["edge_inflow_ratio"][1] == pytest.approx(1.034, abs=6e-4)
    # the wake just under the disk: 0.755 R in free air, barely wider at z/R = 2
    wake = [default["free_air"]["wake_radius_r"]] + [row["wake_radius_r"] for row in default["rows"]]
    assert wake == pytest.approx([0.755, 0.842, 0.761, 0.757], abs=6e-4)
    # within 0.011 of the lattice's disk at every height (1.018 / 0.988 / 0.996)
    lattice = json.loads((root / "single-disk.json").read_text())["runs"][0]
    assert np.abs(np.subtract(default["thrust_ratio"], lattice["thrust_ratio"])).max() < 0.011


def test_the_rotor_loading_record_adds_up():
    # docs/lbm/rotor-loading.json (docs/lbm/README.md): the uniform rows are the
    # validation's and the single-disk record's; no loading puts the P600's
    # rotor ratio inside the band at all three heights; the propeller's shape
    # meets Cheeseman-Bennett at z/R = 1 for one disk and falls further at 2
    rec = json.loads((Path(__file__).parents[3] / "docs/lbm/rotor-loading.json").read_text())
    disk, veh = rec["single_disk"], rec["vehicle"]
    assert set(disk) == set(veh) == set(LOADINGS)
    big = {(r["box_m"]["half_width"], r["airframe_wall"], r["window"], round(r["dx_m"], 4)): r
           for r in _resolution_record()["runs"]}
    assert veh["uniform"]["thrust_ratio"] == pytest.approx(big[(2.0, "wall-function", "developing", 0.04)]["thrust_ratio"],
                                                           abs=6e-5)  # the record keeps 4 decimals
    old = json.loads((Path(__file__).parents[3] / "docs/lbm/single-disk.json").read_text())["runs"][0]
    assert disk["uniform"]["thrust_ratio"] == pytest.approx(old["thrust_ratio"], abs=1e-9)
    for kind in LOADINGS:
        v = veh[kind]
        assert v["rotor_loading"] == kind and not v["passed"] and not all(v["thrust_ratio_in_band"])
        assert disk[kind]["settings"]["loading"] == kind
        assert disk[kind]["thrust_ratio"][1] < disk[kind]["cheeseman_bennett_equal_speed"][1]
    quoted = {"uniform": ([1.018, 0.988, 0.996], [1.116, 0.996, 1.002]),
              "propeller": ([1.050, 0.983, 0.995], [1.105, 0.948, 1.007]),
              "linear": ([1.185, 1.007, 0.997], [1.289, 1.054, 1.004])}
    for kind, (one, four) in quoted.items():
        assert disk[kind]["thrust_ratio"] == pytest.approx(one, abs=6e-4)
        assert veh[kind]["thrust_ratio"] == pytest.approx(four, abs=6e-4)
    prop = disk["propeller"]
    assert abs(prop["thrust_ratio"][0] - prop["cheeseman_bennett_equal_speed"][0]) < 0.005
    assert veh["linear"]["thrust_ratio"][0] > veh["linear"]["reference"]["sanchez_cuevas_kb2"][0] + 0.01


def test_the_settled_model_file_loads_and_is_what_it_says():
    # flowsim/lbm/data/README.md: settled flow (1.2 s runs) at 0.04 m, in the
    # default's boxes, walls and grid; no flight terms (they made the held-out
    # climb worse); its floor-only lift as the settled validation's
    m = ReducedLBMResidual.from_file(DEFAULT_PATH.with_name("reduced-residual-settled.npz"))
    p = m.provenance
    shipped = load_tables(DEFAULT_PATH)
    assert p["dx_m"] == pytest.approx(0.04) and p["run_s"] == 1.2 and p["average_s"] == 0.4
    assert derivation_box(m.tables) == derivation_box(shipped) == (2.0, 1.6, 2.4)
    assert str(m.tables["airframe_wall"]) == "wall-function" and p["git_commit"].startswith("8d9e82b")
    for axis in ("axis_r_over_h", "axis_r_over_c", "axis_r_over_w"):
        np.testing.assert_array_equal(m.tables[axis], shipped[axis])
    assert m.flight_tau == 0.0 and m.flight_k_vz == 0.0 and "worse" in p["git_commit_note"]
    assert p["heldout"]["static_mean_nrmse"] == pytest.approx(0.128, abs=5e-4)
    (settled,) = [r for r in _resolution_record()["runs"] if r["window"] == "settled" and r["dx_m"] == 0.04
                  and r["airframe_wall"] == "wall-function" and r["box_m"]["half_width"] == 2.0]
    eta = [float(m.eta(z * R)) for z in (1.0, 2.0, 4.0)]
    assert eta == pytest.approx(settled["lift_ratio"], abs=0.02)  # same flow, the derivation's own rig


def test_a_recorded_envelope_check_rescores_a_map_on_its_hovers(tmp_path, capsys):
    # --check-envelope --lbm-from: the map that docs/lbm/envelope-check-settled.json
    # was made with (the default before 2026-12-21, whose disks saw their mean
    # inflow) on the settled hovers it recorded gives that record back, and
    # the settled map is no closer to them (docs/lbm/README.md)
    docs = Path(__file__).parents[3] / "docs/lbm"
    rec = json.loads((docs / "envelope-check-settled.json").read_text())
    before = DEFAULT_PATH.with_name("reduced-residual-disk-inflow.npz")
    assert derivation_rotor_inflow(load_tables(before)) == "disk"
    assert derive.main(["--out", str(before), "--check-envelope", "--lbm-from",
                        str(docs / "envelope-check-settled.json")]) == 0
    res = json.loads(capsys.readouterr().out)
    assert res["rms_error_z_N"] == pytest.approx(rec["rms_error_z_N"], rel=1e-9)
    assert [c["reduced_z_N"] for c in res["cases"]] == pytest.approx([c["reduced_z_N"] for c in rec["cases"]])
    assert res["run_s"] == 2.0 and res["lbm_from"]["git_commit"] == rec["git_commit"]
    mine = json.loads((docs / "envelope-check-settled-map.json").read_text())
    settled = derive.rescore_envelope(DEFAULT_PATH.with_name("reduced-residual-settled.npz"), rec)
    assert settled["rms_error_z_N"] == pytest.approx(mine["rms_error_z_N"]) == pytest.approx(1.073, abs=5e-4)
    assert settled["rms_error_z_N"] > res["rms_error_z_N"]
    bad = tmp_path / "bad.json"
    for text, msg in (("{not json", "Expecting"), ('{"cases": [{"case": "x"}]}', "not an envelope check"),
                      ('{"cases": []}', "no cases"), ("[1, 2]", "no cases")):
        bad.write_text(text)
        assert derive.main(["--out", str(DEFAULT_PATH), "--check-envelope", "--lbm-from", str(bad)]) == 2
        assert msg in capsys.readouterr().err
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a model")
    assert derive.main(["--out", str(broken), "--check-envelope", "--lbm-from",
                        str(docs / "envelope-check-settled.json")]) == 2
    assert f"--out {broken}" in capsys.readouterr().err
    for other in ([], ["--check-flight"]):
        with pytest.raises(SystemExit) as exc:
            derive.main(["--out", str(DEFAULT_PATH), "--lbm-from", str(bad), *other])
        assert exc.value.code == 2 and "goes with --check-envelope" in capsys.readouterr().err


def test_the_derivation_box_of_a_file_from_before_the_box_arrays():
    # files from before 2026-12-18 name their box in the provenance only, or not at all
    old = {"box_half_width_m": np.array(1.2),
           "provenance": {"box": {"half_width_m": 1.2, "above_m": 1.0, "below_m": 1.2}}}
    assert derivation_box(old) == (1.2, 1.0, 1.2)
    assert derivation_box({"box_half_width_m": np.array(0.9), "provenance": {}}) == (0.9, 0.8, 1.2)
    assert derivation_box({"provenance": None}) == (1.0, 0.8, 1.2)


def test_the_ground_effect_curve_record_adds_up():
    # docs/lbm/ground-effect-curve.json (docs/lbm/README.md): between and beyond
    # the validation's heights. One disk falls short of Cheeseman-Bennett at
    # equal speed from z/R = 1.5 to 4 and meets it at 6; at 0.04 m the P600's
    # rotors are inside the band except at z/R = 2, at 0.0267 m under it from
    # 1.5 to 3
    rec = json.loads((Path(__file__).parents[3] / "docs/lbm/ground-effect-curve.json").read_text())
    disk = rec["single_disk_0.04"]
    assert disk["z_over_r"] == [1.5, 2.0, 2.5, 3.0, 4.0, 6.0]
    short = np.subtract(disk["cheeseman_bennett_equal_speed"], disk["thrust_ratio"])
    assert (short[:-1] > 0.006).all() and abs(short[-1]) < 0.002
    assert disk["thrust_ratio"] == pytest.approx([0.987, 0.988, 0.989, 0.992, 0.996, 1.001], abs=6e-4)
    v4, v27 = rec["vehicle_0.04"], rec["vehicle_0.0267"]
    assert v4["thrust_ratio"] == pytest.approx([1.040, 0.996, 1.018, 1.022, 0.993], abs=6e-4)
    assert v4["thrust_ratio_in_band"] == [True, False, True, True, True]
    z2 = v4["z_over_r"].index(2.0)
    assert v4["thrust_ratio"][z2] < min(v4["thrust_ratio"][z2 - 1], v4["thrust_ratio"][z2 + 1]) - 0.02  # a dip
    assert v27["dx_m"] == pytest.approx(0.026667) and v27["z_over_r"] == pytest.approx([1.5, 2.5, 3.0])
    assert v27["thrust_ratio"] == pytest.approx([0.965, 0.973, 0.995], abs=6e-4)
    assert not any(v27["thrust_ratio_in_band"])
    rows = {(round(r["dx_m"], 4), r["box_m"]["half_width"], r["window"], r["airframe_wall"]): r
            for r in _resolution_record()["runs"]}
    # the 0.0267 m free-air reference is the resolution record's (the same run)
    ref = rows[(0.0267, 2.0, "developing", "wall-function")]
    assert sum(v27["free_air"]["rotor_thrust_N"]) == pytest.approx(ref["free_air"]["rotor_thrust_N"], abs=6e-4)


def test_the_rotor_gap_record_adds_up():
    # docs/lbm/rotor-gap.json (docs/lbm/README.md): the four rotors without the
    # airframe, with the gap between neighbouring disks varied. Closed, the
    # rotors are inside the band at all three heights; opened to 2-3 cells
    # they lose 0.10-0.13 at z/R = 2 (0.04 m), and the P600's own gap, about a cell at
    # 0.04 m, lies between; the P600-gap rows are the resolution record's
    rec = json.loads((Path(__file__).parents[3] / "docs/lbm/rotor-gap.json").read_text())
    res = _resolution_record()
    p600 = rec["p600_gap_m"]
    assert p600 == pytest.approx(0.0443, abs=1e-4)
    runs = {(r["window"], round(r["dx_m"], 4)): r for r in rec["runs"]}
    assert sorted(runs) == [("developing", 0.0267), ("developing", 0.04), ("settled", 0.04)]
    for run in rec["runs"]:
        assert not run["airframe"] and run["git_commit"] and "lbm_rotor_gap.py" in run["command"]
        for row in run["rows"]:
            assert row["thrust_ratio"] == pytest.approx(np.array(row["thrust_floor_N"]) / row["thrust_free_N"], abs=2e-4)
            assert row["adjacent_hub_spacing_m"] == pytest.approx(2 * R + row["gap_m"], abs=1e-9)
            assert row["gap_cells"] == pytest.approx(row["gap_m"] / run["dx_m"])
            assert row["z_over_r"] == row["sweep"]["z_over_r"] and row["sweep"]["rotor_pos_body_m"]
    at = {key: {round(row["gap_m"], 4): row for row in run["rows"]} for key, run in runs.items()}
    coarse, fine, settled = at[("developing", 0.04)], at[("developing", 0.0267)], at[("settled", 0.04)]
    only = res["rotors_only"]["runs"]  # the P600's gap, recorded by flowsim validate ground-effect --no-body
    assert coarse[0.0443]["thrust_ratio"] == pytest.approx(only[0]["thrust_ratio"], abs=2e-4)
    assert fine[0.0443]["thrust_ratio"][0] == pytest.approx(only[1]["thrust_ratio"][1], abs=1.5e-3)
    ref = res["references"]
    lo = np.array(ref["cheeseman_bennett"]) - 0.01
    hi = np.array(ref["sanchez_cuevas_kb2"]) + 0.01
    closed = np.array(coarse[0.0]["thrust_ratio"])
    assert coarse[0.0]["z_over_r"] == [1.0, 2.0, 4.0] and ((closed >= lo) & (closed <= hi)).all()
    assert closed == pytest.approx([1.202, 1.019, 0.995], abs=6e-4)
    for rows in (coarse, fine, settled):
        z2 = [rows[g]["thrust_ratio"][rows[g]["z_over_r"].index(2.0)] for g in (0.0, 0.0443, 0.12)]
        assert z2[0] > z2[1] > z2[2]
        assert lo[1] <= z2[0]  # closed: inside the band at z/R = 2 on both lattices, in both windows
    # docs/lbm/README.md's table: developing 0.04 m at z/R = 1 / 2 / 4, then
    # z/R = 2 settled at 0.04 m and developing at 0.0267 m
    table = {0.0: ([1.202, 1.019, 0.995], 1.029, 1.009), 0.0443: ([1.113, 1.000, 0.995], 1.008, 0.958),
             0.08: ([1.038, 0.921, 0.995], None, None), 0.12: ([1.033, 0.891, 1.002], 0.938, 0.857),
             0.2: ([0.992, 0.920, 1.015], None, 0.925), 0.3: ([0.974, 0.901, 1.001], None, None)}
    assert sorted(coarse) == sorted(table)
    for g, (dev, late, finer) in table.items():
        assert coarse[g]["thrust_ratio"] == pytest.approx(dev, abs=6e-4)
        for rows, v in ((settled, late), (fine, finer)):
            assert (g in rows) == (v is not None)
            if v is not None:
                assert rows[g]["thrust_ratio"] == pytest.approx([v], abs=6e-4)
    # opened to 2 cells and beyond, the four rotors stay under one disk alone
    # (docs/lbm/single-disk.json) at z/R = 2 out to 1.6 R apart, and from
    # 0.2 m at z/R = 1 too
    disk = json.loads((Path(__file__).parents[3] / "docs/lbm/single-disk.json").read_text())["runs"][0]
    for g in (0.08, 0.12, 0.2, 0.3):
        assert coarse[g]["thrust_ratio"][1] < disk["thrust_ratio"][1] - 0.05
    assert all(coarse[g]["thrust_ratio"][0] < disk["thrust_ratio"][0] for g in (0.2, 0.3))
    # where the air goes in (--halves): the floor slows the inboard halves
    # with the gap closed or sub-cell and speeds them up with it open; the
    # probe leaves the flow as it was (the same ratios as the sweep's)
    halves = rec["halves"]
    assert halves["dx_m"] == 0.04 and "--halves" in halves["command"]
    for row in halves["rows"]:
        g = round(row["gap_m"], 4)
        assert row["thrust_ratio"][0] == pytest.approx(coarse[g]["thrust_ratio"][1], abs=1e-4)
        assert row["inflow_inboard_free_m_s"] > row["inflow_outboard_free_m_s"]
        d_in = row["inflow_inboard_floor_m_s"][0] - row["inflow_inboard_free_m_s"]
        d_out = row["inflow_outboard_floor_m_s"][0] - row["inflow_outboard_free_m_s"]
        assert d_out > 0.1
        assert (d_in < -0.3) if g in (0.0, 0.0443) else (d_in > 0.3)
        assert (d_in, d_out) == pytest.approx({0.0: (-0.435, 0.298), 0.0443: (-0.414, 0.406), 0.12: (0.396, 0.469),
                                               0.3: (0.688, 0.143)}[g], abs=6e-3)


def test_the_rotor_inflow_record_adds_up():
    # docs/lbm/rotor-inflow.json (docs/lbm/README.md, "Which inflow the blades
    # see"): with each disk cell's blade element at its own inflow the
    # ground-effect validation passes at 0.04 and 0.0267 m, where with each
    # disk's mean inflow (ground-effect-resolution.json) z/R = 2 fell under
    # the band; at 0.02 m it falls under it too, 0.034 above the disk mean's;
    # the cells' own inflow loads the ring the lattice smears the
    # slipstream's edge over
    rec = json.loads((Path(__file__).parents[3] / "docs/lbm/rotor-inflow.json").read_text())
    val = rec["validate"]
    ge, ceil, duct = val["ground_effect"], val["ceiling"], val["duct"]
    fine, finest = rec["ground_effect_finer"]
    for res in (ge, ceil, duct, fine, finest):
        assert res["rotor_inflow"] == "local" and res["passed"] == (res is not finest)
        assert "--rotor-inflow local" in res["command"]
        t_free = sum(res["free_air"]["rotor_thrust_N"])
        assert res["thrust_ratio"] == pytest.approx([sum(r["rotor_thrust_N"]) / t_free for r in res["runs"]], rel=1e-9)
        assert res["induced_velocity_rel_error"] < 0.10
    lo, hi = np.array(rec["band"]["low"]), np.array(rec["band"]["high"])
    ref = ge["reference"]
    assert lo == pytest.approx(np.array(ref["cheeseman_bennett"]) - 0.01, abs=1e-4)
    assert hi == pytest.approx(np.array(ref["sanchez_cuevas_kb2"]) + 0.01, abs=1e-4)
    assert (ge["dx_m"], round(fine["dx_m"], 4), finest["dx_m"]) == (0.04, 0.0267, 0.02)
    for res in (ge, fine, finest):
        idx = [[1.0, 2.0, 4.0].index(z) for z in res["z_over_r"]]
        tr = np.array(res["thrust_ratio"])
        assert res["thrust_ratio_in_band"] == ((tr >= lo[idx]) & (tr <= hi[idx])).tolist()
        assert all(res["thrust_ratio_in_band"]) == (res is not finest) and res["case"] == "ground-effect"
    # the figures docs/lbm/README.md and the README quote
    assert ge["thrust_ratio"] == pytest.approx([1.196, 1.034, 1.006], abs=6e-4)
    assert ge["lift_ratio"] == pytest.approx([1.380, 1.149, 1.029], abs=6e-4)
    assert ge["induced_velocity_free_m_s"] == pytest.approx(5.613, abs=6e-4)
    assert ge["thrust_per_rotor_free_N"] == pytest.approx(7.63, abs=6e-3)
    assert ceil["thrust_ratio"] == pytest.approx([1.114, 1.033, 1.007], abs=6e-4)
    assert duct["thrust_ratio"] == pytest.approx([1.257, 0.983, 1.010], abs=6e-4)
    assert fine["thrust_ratio"] == pytest.approx([1.174, 1.021, 1.018], abs=6e-4)
    assert finest["z_over_r"] == [2.0] and finest["thrust_ratio"] == pytest.approx([0.990], abs=6e-4)
    assert lo[1] - finest["thrust_ratio"][0] == pytest.approx(0.016, abs=6e-4)
    # against each disk's mean inflow, the resolution record's developing rows in the same box
    disk = {round(r["dx_m"], 4): r for r in _resolution_record()["runs"] if r["window"] == "developing"
            and r["airframe_wall"] == "wall-function" and r["box_m"]["half_width"] == 2.0}
    assert disk[0.04]["thrust_ratio"][1] < lo[1] and disk[0.0267]["thrust_ratio"][1] < lo[1]
    for res, key in ((ge, 0.04), (fine, 0.0267), (finest, 0.02)):
        assert res["thrust_ratio"][res["z_over_r"].index(2.0)] > disk[key]["thrust_ratio"][1] + 0.03
    # one disk alone: it gains at z/R = 1, nearly to Cheeseman-Bennett at equal speed, hardly at 2
    one = rec["single_disk"]
    assert one["settings"]["inflow"] == "local"
    assert [r["thrust_ratio"] for r in one["rows"]] == pytest.approx([1.046, 0.994, 0.998], abs=6e-4)
    assert abs(one["rows"][0]["thrust_ratio"] - one["cheeseman_bennett_equal_speed"][0]) < 0.005
    assert one["rows"][1]["thrust_ratio"] < one["cheeseman_bennett_equal_speed"][1] - 0.01
    # the rings: even load, uneven inflow; each cell's own load, the edge ring loaded
    prof = rec["profiles"]
    keys = ("local_free_air", "local_z_over_r_2", "disk_free_air", "disk_z_over_r_2")
    for key in keys:
        p = prof[key]
        rings = p["rings"]
        assert p["rotor_inflow"] == key.split("_")[0] and p["dx_m"] == 0.04
        assert sum(r["area_share"] for r in rings) == pytest.approx(1.0)
        assert sum(r["area_share"] * r["load_over_mean"] for r in rings) == pytest.approx(1.0)
        # 20 snapshots of the window against the disks' own lagged mean over all its steps
        assert sum(r["area_share"] * r["inflow_m_s"] for r in rings) == pytest.approx(p["inflow_m_s"], abs=0.02)
    edge = {key: next(r for r in prof[key]["rings"] if r["r_over_r"] == [0.85, 1.0]) for key in keys}
    assert edge["local_free_air"]["load_over_mean"] == pytest.approx(1.49, abs=6e-3)
    assert edge["disk_free_air"]["load_over_mean"] == 1.0
    assert edge["local_free_air"]["inflow_m_s"] > edge["disk_free_air"]["inflow_m_s"] + 1.0
    # over the floor the edge ring speeds up by half as much with each cell's own load
    gain = {k: edge[f"{k}_z_over_r_2"]["inflow_m_s"] - edge[f"{k}_free_air"]["inflow_m_s"] for k in ("local", "disk")}
    assert gain == pytest.approx({"local": 0.31, "disk": 0.61}, abs=6e-3)
    for k, want in (("local", 1.034), ("disk", 0.996)):
        assert prof[f"{k}_z_over_r_2"]["thrust_N"] / prof[f"{k}_free_air"]["thrust_N"] == pytest.approx(want, abs=6e-4)
