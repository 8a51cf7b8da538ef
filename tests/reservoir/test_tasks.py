"""Reservoir benchmark tasks: memory capacity against known answers, Mackey–Glass, the bench tool."""
import json

import numpy as np
import pytest

from reservoir import DeepPRC
from reservoir.tasks import delay_targets, mackey_glass, memory_capacity

from toolmod import load_tool


def _iid(T=1500, seed=0):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, T)


@pytest.mark.board
def test_memory_capacity_of_a_delay_line_counts_its_taps():
    # features u(t), u(t-1), ..., u(t-4): delays 1..4 are recalled exactly, 5.. not at all
    u = _iid()
    F = np.nan_to_num(delay_targets(u, range(5)))
    m = memory_capacity(F, u, range(1, 11), slice(20, 1000), slice(1000, 1500))
    np.testing.assert_allclose(m["per_delay"][:4], 1.0, atol=1e-9)
    assert max(m["per_delay"][4:]) < 0.02
    assert m["mc"] == pytest.approx(4.0, abs=0.1)


@pytest.mark.board
def test_memory_capacity_of_one_leaky_linear_unit_is_a_squared():
    # x(n) = a x(n-1) + u(n): r^2 with u(n-k) is a^(2k) (1 - a^2), summing to a^2 over k >= 1
    u = _iid(4000, seed=1)
    a = 0.8
    x = np.zeros_like(u)
    for n in range(len(u)):
        x[n] = a * (x[n - 1] if n else 0.0) + u[n]
    m = memory_capacity(x[:, None], u, range(1, 31), slice(50, 2000), slice(2000, 4000))
    assert m["mc"] == pytest.approx(a * a * (1 - a**60), abs=0.03)
    with pytest.raises(ValueError, match="largest delay"):
        memory_capacity(x[:, None], u, range(1, 31), slice(0, 2000), slice(2000, 4000))


@pytest.mark.board
def test_mackey_glass_is_the_chaotic_attractor():
    x = mackey_glass(1500)
    assert 0.2 < x.min() < 0.6 and 1.1 < x.max() < 1.5  # the tau = 17 attractor's range
    assert not np.allclose(x, mackey_glass(1500, seed=1))
    with pytest.raises(ValueError, match="tau / dt"):
        mackey_glass(10, tau=17.05)


@pytest.mark.board
def test_the_memory_point_remembers_longer_than_the_papers():
    u = _iid(900, seed=2)
    mc = {}
    for point in ("paper", "memory"):
        res = DeepPRC(n_inputs=1, n_layers=1, n_nodes=30, mode="laser", point=point, seed=0)
        res.fit_scaling(u[:, None])
        mc[point] = memory_capacity(res.run(u[:, None]), u, range(1, 31), slice(40, 600), slice(600, 900))["mc"]
    assert mc["memory"] > 2.0 * mc["paper"]
    # explicit keywords win over the point's
    assert DeepPRC(mode="laser", point="memory", feedback_db=-20.0).feedback_db == -20.0
    with pytest.raises(ValueError, match="calibrated at operating point 'paper' only"):
        DeepPRC(mode="map", point="memory")
    # the map used to ignore these silently: now it says where it is calibrated
    for kw in ({"injection_db": -10.0}, {"feedback_db": -20.0}, {"delay_offset_nodes": 1}):
        with pytest.raises(ValueError, match=r"injection -5 dB, feedback -30 dB"):
            DeepPRC(mode="map", **kw)
    DeepPRC(mode="map", injection_db=-5.0, feedback_db=-30.0)  # the calibrated point itself
    with pytest.raises(ValueError, match="point must be one of"):
        DeepPRC(point="nowhere")


def test_bench_memory_small(capsys, monkeypatch):
    mod = load_tool("bench_memory")
    monkeypatch.setattr(mod, "T_ALL", 700)
    monkeypatch.setattr(mod, "N_TRAIN", 450)
    monkeypatch.setattr(mod, "MC_DELAYS", range(1, 11))
    assert mod.main(["--seeds", "1", "--no-laser", "--no-reservoirpy", "--tasks", "memory_capacity,narma10",
                     "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert {"prc_map", "esn_200"} <= set(out["scores"])
    for name, d in out["scores"].items():
        assert 0 < d["memory_capacity"]["mean"] < 10
        assert 0 < d["narma10"]["mean"] < 1.5
    with pytest.raises(SystemExit):
        mod.main(["--tasks", "nope"])


def test_bench_memory_takes_per_layer_points_for_the_laser_and_leaves_the_map_out(capsys, monkeypatch):
    mod = load_tool("bench_memory")
    monkeypatch.setattr(mod, "T_ALL", 500)
    monkeypatch.setattr(mod, "N_TRAIN", 350)
    monkeypatch.setattr(mod, "MC_DELAYS", range(1, 6))
    layers = '[{}, {"feedback_db": -6, "delay_offset_nodes": 2}, {}, {}]'
    assert mod.main(["--seeds", "1", "--no-reservoirpy", "--tasks", "memory_capacity", "--layers", layers,
                     "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out["scores"]) == {"prc_laser", "esn_200"}  # the map is calibrated for one point only
    assert out["prc_config"]["layers"][1]["feedback_db"] == -6.0
    assert mod.main(["--seeds", "1", "--no-laser", "--layers", "[{}]"]) == 2
    assert "one dict per layer" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        mod.main(["--layers", "{not json"])
