"""The LBM-derived reduced residual model (flowsim.lbm.reduced, .derive)."""
import json
import math

import numpy as np
import pytest

from flowsim.aero.base import AeroInput
from flowsim.lbm import derive
from flowsim.lbm.reduced import (DEFAULT_PATH, ReducedLBMResidual, ReducedModelFileError, derivation_box,
                                 derivation_rotor_inflow, load_tables)
from flowsim.lbm.rotor import DEFAULT_INFLOW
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
    # research/lbm/envelope-check.json; 1.44 N with the model of 2026-12-18,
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
    # --check-envelope --lbm-from: that check's own record rescored with the
    # same model gives it back, without running the lattice again
    record = tmp_path / "envelope.json"
    record.write_text(json.dumps(res))
    assert derive.main(["--out", str(DEFAULT_PATH), "--check-envelope", "--lbm-from", str(record)]) == 0
    again = json.loads(capsys.readouterr().out)
    assert again["rms_error_z_N"] == pytest.approx(res["rms_error_z_N"], rel=1e-9)
    assert [c["reduced_z_N"] for c in again["cases"]] == pytest.approx([c["reduced_z_N"] for c in res["cases"]])
    assert (again["run_s"], again["average_s"], again["box_m"]) == (res["run_s"], res["average_s"], res["box_m"])
    assert again["lbm_from"]["wall_s"] == res["wall_s"]
    # another model on the same recorded hovers: the LBM's side as recorded, the model's its own
    other = derive.rescore_envelope(_write(tmp_path), res)
    (o,) = other["cases"]
    for key in ("lbm_z_mean_N", "lbm_z_std_N", "lbm_y_mean_N", "kappa"):
        assert o[key] == case[key]
    assert o["reduced_z_N"] != pytest.approx(case["reduced_z_N"])
    assert o["error_z_N"] == pytest.approx(o["reduced_z_N"] - o["lbm_z_mean_N"])
    # what it refuses, in one line naming the file
    bad = tmp_path / "bad.json"
    for text, msg in (("{not json", "Expecting"), ('{"cases": [{"case": "x"}]}', "not an envelope check"),
                      ('{"cases": []}', "no cases"), ("[1, 2]", "no cases")):
        bad.write_text(text)
        assert derive.main(["--out", str(DEFAULT_PATH), "--check-envelope", "--lbm-from", str(bad)]) == 2
        assert msg in capsys.readouterr().err
    broken = tmp_path / "broken.npz"
    broken.write_bytes(b"not a model")
    assert derive.main(["--out", str(broken), "--check-envelope", "--lbm-from", str(record)]) == 2
    assert f"--out {broken}" in capsys.readouterr().err
    for extra in ([], ["--check-flight"]):
        with pytest.raises(SystemExit) as exc:
            derive.main(["--out", str(DEFAULT_PATH), "--lbm-from", str(bad), *extra])
        assert exc.value.code == 2 and "goes with --check-envelope" in capsys.readouterr().err


def test_the_derivation_box_of_a_file_from_before_the_box_arrays():
    # files from before 2026-12-18 name their box in the provenance only, or not at all
    old = {"box_half_width_m": np.array(1.2),
           "provenance": {"box": {"half_width_m": 1.2, "above_m": 1.0, "below_m": 1.2}}}
    assert derivation_box(old) == (1.2, 1.0, 1.2)
    assert derivation_box({"box_half_width_m": np.array(0.9), "provenance": {}}) == (0.9, 0.8, 1.2)
    assert derivation_box({"provenance": None}) == (1.0, 0.8, 1.2)
