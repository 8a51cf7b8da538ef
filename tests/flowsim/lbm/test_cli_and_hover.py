"""``flowsim validate`` command line and the small-grid hover cases."""
import json
import subprocess
import sys

import numpy as np
import pytest

from flowsim.lbm import references
from flowsim.lbm.rotor import DEFAULT_INFLOW, INFLOWS
from flowsim.lbm.validate import main

SMALL = ["--dx", "0.08", "--time-s", "0.12", "--average-s", "0.04", "--half-width", "0.64", "--above", "1.0",
         "--below", "2.0", "--quiet", "--json"]


def _run(capsys, argv):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out


def test_cavity_json_keys(capsys):
    rc, out = _run(capsys, ["cavity", "--re", "100", "--n", "33", "--json", "--quiet"])
    res = json.loads(out.out)
    assert rc == 0 and res["passed"]
    for key in ("max_abs_dev_u", "max_abs_dev_v", "n", "re", "steps", "converged"):
        assert key in res
    assert out.err == ""  # --quiet


def test_cavity_fixed_steps_can_fail(capsys):
    # far from converged after 200 steps: the deviation is large and the
    # command says so through its exit status
    rc, out = _run(capsys, ["cavity", "--n", "33", "--steps", "200", "--json", "--quiet"])
    res = json.loads(out.out)
    assert rc == 1 and not res["passed"] and res["max_abs_dev_u"] > 0.05


def test_poiseuille_and_shear_wave_json(capsys):
    rc, out = _run(capsys, ["poiseuille", "--n", "16", "--json", "--quiet"])
    assert rc == 0 and json.loads(out.out)["max_rel_error"] < 0.01
    rc, out = _run(capsys, ["shear-wave", "--n", "32", "--json", "--quiet"])
    assert rc == 0 and json.loads(out.out)["rel_error_nu"] < 0.01


@pytest.mark.parametrize("argv,msg", [
    (["cavity", "--n", "0"], "positive"),
    (["cavity", "--re", "abc"], "expected a number"),
    (["nosuchcase"], "invalid choice"),
    (["ground-effect", "--dx", "0.2"], "cells per rotor radius"),
    (["ground-effect", "--time-s", "0.1", "--average-s", "0.2", "--dx", "0.08"], "average-s"),
    (["ground-effect", "--airframe-wall", "slip"], "invalid choice"),
    (["ground-effect", "--rotor-loading", "elliptic"], "invalid choice"),
    (["ceiling", "--rotor-inflow", "annulus"], "invalid choice"),
    (["ground-effect", "--above", "-1"], "positive"),
])
def test_bad_options_exit_2_with_a_message(capsys, argv, msg):
    rc, out = _run(capsys, argv)
    assert rc == 2
    assert msg in out.err


def test_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "flowsim.lbm.validate", "--help"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and "ground-effect" in r.stdout


def test_ground_effect_small_grid(capsys):
    rc, out = _run(capsys, ["ground-effect", "--z-over-r", "1", *SMALL])
    res = json.loads(out.out)
    assert isinstance(res["z_over_r"], list) and isinstance(res["thrust_ratio"], list)
    assert res["z_over_r"] == [1.0]
    # even on 2.4 cells per radius and 0.12 s the floor raises the thrust
    assert 1.02 < res["thrust_ratio"][0] < 1.4
    assert res["lift_ratio"][0] > res["thrust_ratio"][0]  # the fountain lifts the body
    assert res["induced_velocity_rel_error"] < 0.15
    assert rc in (0, 1)
    assert res["flat_walls"] == "wall-function"
    assert res["box_m"] == {"half_width": 0.64, "above": 1.0, "below": 2.0}  # the flags reach the box
    # the equal-speed image curve rides beside the band's references, under Cheeseman-Bennett's
    ref = res["reference"]
    assert 1.0 < ref["cheeseman_bennett_equal_speed"][0] < ref["cheeseman_bennett"][0]
    # the no-slip floor is still there to compare with, and is a different flow
    rc, out = _run(capsys, ["ground-effect", "--z-over-r", "1", "--walls", "wall", *SMALL])
    no_slip = json.loads(out.out)
    assert no_slip["flat_walls"] == "wall" and no_slip["thrust_ratio"][0] != res["thrust_ratio"][0]
    # so is the no-slip airframe block (the default's faces are wall functions)
    assert res["airframe_wall"] == "wall-function"
    rc, out = _run(capsys, ["ground-effect", "--z-over-r", "1", "--airframe-wall", "wall", *SMALL])
    block = json.loads(out.out)
    assert block["airframe_wall"] == "wall"
    assert block["runs"][0]["body_force_enu_N"][2] != res["runs"][0]["body_force_enu_N"][2]
    # the disks spread their thrust evenly unless told otherwise, and the choice reaches the flow
    assert res["rotor_loading"] == "uniform"
    rc, out = _run(capsys, ["ground-effect", "--z-over-r", "1", "--rotor-loading", "linear", *SMALL])
    tip_heavy = json.loads(out.out)
    assert tip_heavy["rotor_loading"] == "linear" and tip_heavy["thrust_ratio"][0] != res["thrust_ratio"][0]
    # the blade elements see the default's inflow unless told, and the choice reaches the flow
    assert res["rotor_inflow"] == DEFAULT_INFLOW
    other = next(k for k in INFLOWS if k != DEFAULT_INFLOW)
    rc, out = _run(capsys, ["ground-effect", "--z-over-r", "1", "--rotor-inflow", other, *SMALL])
    alt = json.loads(out.out)
    assert alt["rotor_inflow"] == other and alt["thrust_ratio"][0] != res["thrust_ratio"][0]
    assert 1.0 < alt["thrust_ratio"][0] < 1.4


def test_ceiling_and_duct_small_grid(capsys):
    rc, out = _run(capsys, ["ceiling", "--depth-over-r", "1.5", *SMALL])
    res = json.loads(out.out)
    # the distances come back as asked (1.5 * R / R is 1.5000000000000002)
    assert res["depth_over_r"] == [1.5] and np.isfinite(res["thrust_ratio"]).all()
    rc, out = _run(capsys, ["duct", "--clearance-over-r", "2", *SMALL])
    res = json.loads(out.out)
    assert res["floor_clearance_over_r"] == [2.0] and np.isfinite(res["thrust_ratio"]).all()


def test_reference_curves_match_the_table():
    # aero-and-lbm.md, P600: z/R = 0.5, 1, 2, 4
    z = np.array([0.5, 1, 2, 4]) * 0.19
    assert np.allclose(references.cheeseman_bennett(z), [1.333, 1.067, 1.016, 1.004], atol=6e-4)
    assert np.allclose(references.sanchez_cuevas(z, 2.0), [1.529, 1.228, 1.117, 1.041], atol=6e-4)
    assert np.allclose(references.sanchez_cuevas(z, 0.5), [1.438, 1.147, 1.063, 1.021], atol=6e-4)
    assert np.allclose(references.sanchez_cuevas(z, 0.0), [1.411, 1.123, 1.046, 1.014], atol=6e-4)
    assert references.induced_velocity_m_s(8.09) == pytest.approx(5.40, abs=0.01)


def test_cheeseman_bennett_at_equal_rotor_speed():
    # at equal speed a blade whose thrust falls with the inflow gains less
    # from the image-reduced inflow than the equal-power formula; a thrust
    # that ignores the inflow gains nothing
    from flowsim.lbm.rotor import BladeElementRotor

    b = BladeElementRotor()
    z = np.array([1, 2, 4]) * b.radius_m
    eq = references.cheeseman_bennett_equal_speed(z, lambda v: b.thrust_N(b.omega_hover_rad_s, v))
    assert np.allclose(eq, [1.053, 1.013, 1.003], atol=6e-4)
    assert np.all((1 < eq) & (eq < references.cheeseman_bennett(z)))
    assert references.cheeseman_bennett_equal_speed(z[1], lambda v: 8.0) == pytest.approx(1.0)
    assert isinstance(references.cheeseman_bennett_equal_speed(z[1], lambda v: 8.0), float)


def test_settling_tool_reports_blocks_of_both_hovers(capsys):
    from toolmod import load_tool

    mod = load_tool("lbm_settling")
    argv = ["--z", "0.3", "--dx", "0.08", "--time-s", "0.06", "--block-s", "0.03", "--half-width", "0.56",
            "--above", "0.4", "--below", "0.56", "--json"]
    assert mod.main(argv) == 0
    res = json.loads(capsys.readouterr().out)
    assert [b["t_end_s"] for b in res["blocks"]] == [0.03, 0.06]
    from flowsim.lbm.rotor import BladeElementRotor

    t_cmd = 4 * BladeElementRotor().thrust_hover_N
    for b in res["blocks"]:
        assert b["lift_N"] == pytest.approx(b["thrust_N"] + b["body_z_N"])
        assert b["lift_ratio"] == pytest.approx(b["lift_N"] / b["lift_free_N"])
        kappa = b["lift_free_N"] / t_cmd
        assert b["residual_z_N"] == pytest.approx(b["lift_N"] / kappa - t_cmd)
    assert np.isfinite(res["reduced_model_z_N"])
    with pytest.raises(SystemExit):
        mod.main(["--scene", "no-such-scene"])
    assert "unknown scene" in capsys.readouterr().err


def test_lbm_domain_tool_runs_the_nodes_in_each_box(capsys, tmp_path):
    from toolmod import load_tool

    mod = load_tool("lbm_domain")
    out = tmp_path / "domain.json"
    argv = ["--boxes", "0.56:0.4:0.56,0.72:0.56:0.72", "--dx", "0.08", "--time-s", "0.04", "--average-s", "0.02",
            "--json", "--out", str(out)]
    assert mod.main(argv) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res == json.loads(out.read_text())
    assert cap.err.count("kappa") == 2  # progress, one line per box
    from flowsim.lbm.rotor import BladeElementRotor

    t_cmd = 4 * BladeElementRotor().thrust_hover_N
    small, large = res["rows"]
    assert small["box_m"] == {"half_width": 0.56, "above": 0.4, "below": 0.56}
    for row in res["rows"]:
        free = row["nodes"]["free air"]
        assert row["kappa"] == pytest.approx(free["lift_N"] / t_cmd) and free["residual_N"] == pytest.approx(0.0)
        for g in row["nodes"].values():
            assert g["residual_N"] == pytest.approx(g["lift_N"] / row["kappa"] - t_cmd)
    # a larger box is a larger lattice
    assert np.prod(large["nodes"]["free air"]["box_cells"]) > np.prod(small["nodes"]["free air"]["box_cells"])
    for bad in ("1.0:0.8", "1.0:x:1.2", "1.0:-0.8:1.2"):
        with pytest.raises(SystemExit):
            mod.main(["--boxes", bad])
        assert "HALF_WIDTH:ABOVE:BELOW" in capsys.readouterr().err


def test_single_disk_tool_floor_raises_thrust_and_reports_the_references(capsys, tmp_path):
    from toolmod import load_tool

    from flowsim.lbm.rotor import BladeElementRotor

    mod = load_tool("lbm_single_disk")
    out = tmp_path / "disk.json"
    argv = ["--z-over-r", "1", "2", "--dx", "0.08", "--time-s", "0.04", "--average-s", "0.02", "--json", "--out", str(out)]
    assert mod.main(argv) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res == json.loads(out.read_text())
    assert cap.err.count("thrust") == 3  # progress: free air and each floor
    free = res["free_air"]
    for row in res["rows"]:
        assert row["thrust_ratio"] == pytest.approx(row["rotor_thrust_N"] / free["rotor_thrust_N"])
        assert np.isfinite([row["down_1r_above_m_s"], row["radial_2r_m_s"], row["radial_2r_free_air_m_s"]]).all()
        depth = row["disk_height_m"] - 0.5 * res["radius_m"]
        band = [u for d, u in row["radial_2r_profile"] if d <= depth + 1e-9]
        assert row["radial_2r_m_s"] == pytest.approx(np.mean(band))
    # the floor one radius down slows the inflow and so raises the thrust at this speed
    one_r = res["rows"][0]
    assert one_r["z_over_r"] == 1.0 and one_r["inflow_ratio"] < 0.98 and one_r["thrust_ratio"] > 1.02
    # the disk pushes the air down: the pressure is higher under it than over
    # it, and the floor one radius down raises it under the disk further
    for run in (free, *res["rows"]):
        assert run["p_below_disk_Pa"] - run["p_above_disk_Pa"] > 10.0
        assert np.isfinite([run["p_top_Pa"], run["p_1r_above_Pa"], run["p_total_1r_above_Pa"]]).all()
    under = [run["p_below_disk_Pa"] - run["p_top_Pa"] for run in (free, one_r)]
    assert under[1] > under[0] + 10.0
    # on the disk's layers the air comes down fastest inside and slowest past its edge
    for run in (free, *res["rows"]):
        assert run["w_down_inner_m_s"] > run["w_down_edge_m_s"] > run["w_down_outside_m_s"]
        bins = run["w_down_by_radius"]
        assert bins and all(0 <= lo < hi <= 1.5 for lo, hi, _ in bins) and np.isfinite([w for *_, w in bins]).all()
    z = np.array([0.16, 0.40])  # 1 R and 2 R, to whole 0.08 m cells
    assert res["z_over_r_lattice"] == pytest.approx((z / res["radius_m"]).tolist())
    assert res["cheeseman_bennett_equal_power"] == pytest.approx(references.cheeseman_bennett(z).tolist())
    b = BladeElementRotor()
    eq = references.cheeseman_bennett_equal_speed(z, lambda v: b.thrust_N(b.omega_hover_rad_s, v))
    assert res["cheeseman_bennett_equal_speed"] == pytest.approx(eq.tolist())
    assert res["settings"]["walls"] == "wall-function" and res["settings"]["u_ref_lattice"] == 0.1 and free["box_cells"][0] == 30
    assert res["settings"]["inflow"] == DEFAULT_INFLOW
    for bad, msg in ((["--z-over-r", "0.1"], "two cells"), (["--dx", "0.2"], "1.5 cells"),
                     (["--average-s", "1", "--time-s", "0.5"], "--average-s"), (["--walls", "mud"], "invalid choice"),
                     (["--loading", "elliptic"], "--loading must be one of"),
                     (["--inflow", "annulus"], "--inflow must be one of"),
                     (["--u-ref-lattice", "0.5"], "--u-ref-lattice must lie")):
        with pytest.raises(SystemExit) as e:
            mod.main(bad)
        assert e.value.code == 2 and msg in capsys.readouterr().err


def test_rotor_gap_tool_moves_the_hubs_and_reports_each_gap(capsys, tmp_path):
    from toolmod import load_tool

    from flowsim.lbm.hover import build_hover
    from flightcore.scenes import get_scene

    mod = load_tool("lbm_rotor_gap")
    assert mod.P600_GAP_M == pytest.approx(0.3 * np.sqrt(2) - 0.38)  # adjacent hubs 0.424 m apart
    out = tmp_path / "gap.json"
    argv = ["--gap-m", "0", "0.16", "--z-over-r", "2", "--dx", "0.08", "--time-s", "0.04", "--average-s", "0.02",
            "--threads", "1", "--halves", "--json", "--out", str(out)]
    assert mod.main(argv) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res == json.loads(out.read_text())
    assert res["airframe"] is False and [r["gap_m"] for r in res["rows"]] == [0.0, 0.16]
    assert cap.err.count("thrust ratio") == 2  # one summary line a gap
    for row in res["rows"]:
        # the hubs moved along their arms, so the disks are the gap apart
        assert row["adjacent_hub_spacing_m"] == pytest.approx(0.38 + row["gap_m"])
        hubs = np.array(row["sweep"]["rotor_pos_body_m"])
        assert np.hypot(*(hubs[0, :2] - hubs[2, :2])) == pytest.approx(0.38 + row["gap_m"])
        assert hubs[:, 2] == pytest.approx(0.06)  # the rotor plane stays where it was
        assert row["thrust_ratio"][0] == pytest.approx(row["thrust_floor_N"][0] / row["thrust_free_N"])
        assert row["z_over_r"] == [2.0] and row["lift_ratio"] is None and row["gap_cells"] == pytest.approx(row["gap_m"] / 0.08)
        # --halves: the inflow over each disk's inboard and outboard half, in free air and per floor
        assert row["inflow_inboard_free_m_s"] > 0 and row["inflow_outboard_free_m_s"] > 0
        assert len(row["inflow_inboard_floor_m_s"]) == len(row["inflow_outboard_floor_m_s"]) == 1
    # the layout reaches the flow: two cells of gap is another free-air hover
    assert res["rows"][0]["thrust_free_N"] != res["rows"][1]["thrust_free_N"]
    for bad, msg in ((["--gap-m", "-0.1"], "overlaps"), (["--z-over-r", "0.1"], "two cells"),
                     (["--dx", "0.2"], "1.5 cells"), (["--average-s", "1", "--time-s", "0.5"], "--average-s")):
        with pytest.raises(SystemExit) as e:
            mod.main(bad)
        assert e.value.code == 2 and msg in capsys.readouterr().err
    with pytest.raises(ValueError, match="n x 3"):
        build_hover(get_scene("ground"), (0.0, 0.0, 1.0), rotor_pos_body_m=[[0.2, 0.2]])


def test_a_hover_probe_is_averaged_and_the_halves_split_each_disk():
    # run_hover's probe is called on snapshots of the averaging window and
    # averaged; the rotor-gap tool's probe splits each disk's inflow into the
    # half facing the vehicle's centre and the half facing away, which
    # together make up the disks' own inflow sample
    from toolmod import load_tool

    from flowsim.lbm.hover import PROBE_SNAPSHOTS, build_hover, run_hover
    from flowsim.lbm.units import LatticeUnits
    from flightcore.scenes import get_scene

    mod = load_tool("lbm_rotor_gap")
    units = LatticeUnits(dx_m=0.08)
    rig = build_hover(get_scene("ground"), (0.0, 0.0, 0.5), units=units, half_width_m=0.8, above_m=0.5,
                      below_m=0.8, body=False, rotor_pos_body_m=mod.hubs_for_gap(0.16))
    rig.step(30)
    halves = mod.inflow_halves_m_s(rig)
    inb, outb = halves["inflow_inboard_m_s"], halves["inflow_outboard_m_s"]
    disk = rig.disks.sample_inflow_m_s()
    assert np.ptp(disk) < 1e-5 * disk.mean()  # four disks alike by symmetry
    assert min(inb, outb) < disk.mean() < max(inb, outb) and abs(inb - outb) > 0.01
    assert 0.5 * (inb + outb) == pytest.approx(disk.mean(), rel=0.01)  # two halves of about equal weight
    calls = []

    def probe(r):
        calls.append(len(calls))
        return {"k": float(len(calls))}

    res = run_hover(rig, 0.05, 0.03, probe=probe)
    n_avg = units.steps(0.03)
    assert min(n_avg, PROBE_SNAPSHOTS) <= len(calls) <= n_avg
    assert res["probe"] == {"k": pytest.approx(np.mean(np.arange(1, len(calls) + 1)))}
    assert "probe" not in run_hover(rig, 0.01, 0.01)

