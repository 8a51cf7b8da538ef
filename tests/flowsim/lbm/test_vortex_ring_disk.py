"""research/tools/vortex_ring_disk.py: the inviscid free-wake check on one disk over a floor."""
import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

TOOL = Path(__file__).resolve().parents[3] / "research" / "tools" / "vortex_ring_disk.py"


@pytest.fixture(scope="module")
def mod():
    spec = importlib.util.spec_from_file_location("vortex_ring_disk", TOOL)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_ring_field_is_a_vortex_ring_and_the_image_closes_the_floor(mod):
    # a line ring blows G / 2a through its centre
    _, u_z = mod.ring_velocity([0.0], [0.0], [0.3], [0.0], [1.5], 1e-9)
    assert u_z[0] == pytest.approx(1.5 / (2 * 0.3), rel=1e-9)
    # rings stacked into a semi-infinite cylinder (strength g per metre):
    # at its open end g / 2 inside and nothing outside
    z0 = -np.arange(0.0, 200.0, 0.005)
    ones = np.ones_like(z0)
    _, u_z = mod.ring_velocity([0.0, 0.5, 1.5], [0.0, 0.0, 0.0], ones, z0, 0.005 * ones * 2.0, 1e-4)
    assert u_z[:2] == pytest.approx([1.0, 1.0], abs=0.01) and abs(u_z[2]) < 0.01
    # with their images, rings over a floor leave no flow through it
    rings = (np.array([0.2, 0.5]), np.array([-0.1, -0.3]), np.array([-0.3, -0.2]), 0.01)
    r = np.linspace(0.0, 1.5, 7)
    u_r, u_z = mod._field(r, np.full_like(r, -0.38), rings, -0.38)
    assert np.abs(u_z).max() < 1e-12 and np.abs(u_r).max() > 0.1


def test_tool_reports_the_ratios_and_the_inside_and_edge_inflow(mod, capsys, tmp_path):
    out = tmp_path / "rings.json"
    argv = ["--z-over-r", "1", "--time-s", "0.12", "--average-s", "0.04", "--dt", "0.002", "--wake-depth", "6",
            "--json", "--out", str(out)]
    assert mod.main(argv) == 0
    cap = capsys.readouterr()
    res = json.loads(cap.out)
    assert res == json.loads(out.read_text()) and cap.err.count("rings (") == 2
    free, row = res["free_air"], res["rows"][0]
    assert row["thrust_ratio"] == pytest.approx(row["rotor_thrust_N"] / free["rotor_thrust_N"])
    assert row["inner_inflow_ratio"] == pytest.approx(row["inflow_inner_m_s"] / free["inflow_inner_m_s"])
    # free air's inflow near momentum theory's; one radius over the floor the
    # inside of the disk draws less and the thrust at this speed is higher
    assert free["inflow_m_s"] == pytest.approx(res["momentum_inflow_m_s"], rel=0.2)
    assert row["inner_inflow_ratio"] < 0.97 and row["thrust_ratio"] > 1.0
    assert 0.5 < free["wake_radius_r"] < 1.0  # the free wake contracts under the disk
    assert res["cheeseman_bennett_equal_power"][0] == pytest.approx(1 / (1 - (1 / 4) ** 2))
    for bad, msg in ((["--core", "0"], "--core"), (["--dt", "0.1"], "--dt"), (["--z-over-r", "0.05"], "two ring cores"),
                     (["--wake-depth", "2"], "--wake-depth")):
        with pytest.raises(SystemExit) as e:
            mod.main(bad)
        assert e.value.code == 2 and msg in capsys.readouterr().err
