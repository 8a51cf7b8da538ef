"""The benchmark scripts run on small inputs and print what they promise."""
import importlib.util
import json
import sys

import numpy as np
import pytest

from flightcore import dataset, residual
from flightcore.dataset import DatasetWriter
from reservoir.baselines.ground_effect import sanchez_cuevas_ratio

from toolmod import load_tool as _load


def write_synthetic(path, T=900, seed=0):
    """A near-ground flight in the shared dataset format (written with DatasetWriter)."""
    rng = np.random.default_rng(seed)
    m, g, Ts = 3.3, 9.81, 0.01
    t = np.arange(T) * Ts
    z = 0.5 + 0.3 * np.sin(2 * np.pi * 0.37 * t) + 0.1 * np.sin(2 * np.pi * 1.1 * t)
    vz = np.gradient(z, Ts)
    thrust = m * g + 2.0 * np.sin(2 * np.pi * 0.8 * t) + 0.2 * rng.normal(size=T)
    true = (sanchez_cuevas_ratio(z + 0.06) - 1.0) * thrust + 0.3 * np.roll(vz, 2)
    meas = true + 0.05 * rng.normal(size=T)
    with DatasetWriter(path, meta={"source": "test synthetic", "mass_kg": m}) as w:
        for k in range(T):
            w.write({"t_s": t[k], "z_up_m": z[k], "vz_up_m_s": vz[k], "thrust_up_N": thrust[k],
                     "residual_N": meas[k], "residual_true_N": true[k]})
    return path


def test_bench_prediction_json(tmp_path, capsys):
    f = write_synthetic(tmp_path / "flight.csv")
    assert len(dataset.read(f)) == 900
    mod = _load("bench_prediction")
    names = "prc,esn,ground-effect"
    if importlib.util.find_spec("torch") is not None:
        names += ",mlp,tcn"
    figs = tmp_path / "figs"
    assert mod.main([str(f), "--predictors", names, "--epochs", "2", "--json", "--figures", str(figs)]) == 0
    out = json.loads(capsys.readouterr().out)
    res = {r["name"]: r for r in out["results"]}
    assert set(res) == set(names.split(","))
    for r in res.values():
        for k in ("nrmse", "rmse_N", "train_time_s", "step_median_us", "step_p99_us", "macs_per_step",
                  "history_len", "error_percentiles_N"):
            assert k in r
        assert r["n_train"] == 600
    assert res["prc"]["nrmse"] < 0.6  # learns the synthetic residual
    assert res["prc"]["history_len"] == 1
    if importlib.util.find_spec("matplotlib") is not None:
        assert (figs / "prediction_fig3.png").exists()
        assert (figs / "prediction_fig5_radar.png").exists()
    # text mode and the true-residual target
    assert mod.main([str(f), "--predictors", "ground-effect", "--target", "residual_true_N"]) == 0
    assert "ground-effect" in capsys.readouterr().out


def test_bench_prediction_trains_on_the_truth_per_seed_and_across_the_flow(tmp_path, capsys):
    f = write_synthetic(tmp_path / "flight.csv")
    mod = _load("bench_prediction")
    # trained on the truth itself, scored against it
    assert mod.main([str(f), "--predictors", "prc", "--train-on", "residual_true_N", "--target", "residual_true_N",
                     "--json"]) == 0
    truth = json.loads(capsys.readouterr().out)["results"][0]
    assert truth["trained_on"] == "residual_true_N"
    assert mod.main([str(f), "--predictors", "prc", "--target", "residual_true_N", "--json"]) == 0
    meas = json.loads(capsys.readouterr().out)["results"][0]
    assert meas["trained_on"] == "residual_N" and truth["nrmse"] != meas["nrmse"]
    if importlib.util.find_spec("torch") is not None:
        assert mod.main([str(f), "--predictors", "mlp", "--epochs", "1", "--train-seeds", "0,1", "--json"]) == 0
        rows = json.loads(capsys.readouterr().out)["results"]
        assert [r["name"] for r in rows] == ["mlp[seed=0]", "mlp[seed=1]"] and rows[0]["nrmse"] != rows[1]["nrmse"]
    with pytest.raises(SystemExit):
        mod.main([str(f), "--train-seeds", "a,b"])
    capsys.readouterr()
    # across the flow: a flight without the lateral columns is refused by name
    with pytest.raises(dataset.DatasetError, match="no row has finite vy_enu_m_s"):
        mod.main([str(f), "--predictors", "prc", "--axis", "y"])
    # with them: the y residual is learned, the ground-effect model (vertical only) is skipped
    d = dataset.read(f)
    rng = np.random.default_rng(3)
    n = len(d)
    t = d["t_s"]
    y = 0.3 * np.sin(2 * np.pi * 0.3 * t) + 0.1 * np.sin(2 * np.pi * 0.9 * t)
    vy = np.gradient(y, 0.01)
    res_y = 0.5 * np.tanh(3 * y) + 0.05 * rng.normal(size=n)
    g = tmp_path / "lateral.csv"
    with DatasetWriter(g, meta={"source": "test synthetic"}) as w:
        for k in range(n):
            w.write({"t_s": d["t_s"][k], "z_up_m": d["z_up_m"][k], "vz_up_m_s": d["vz_up_m_s"][k],
                     "thrust_up_N": d["thrust_up_N"][k], "residual_N": d["residual_N"][k],
                     "y_enu_m": y[k], "vy_enu_m_s": vy[k], "thrust_y_N": -res_y[k], "residual_y_N": res_y[k]})
    assert mod.main([str(g), "--predictors", "prc,ground-effect", "--axis", "y", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["axis"] == "y" and out["target"] == "residual_y_N" and "ground-effect" in out["skipped"]
    assert out["results"][0]["trained_on"] == "residual_y_N" and out["results"][0]["nrmse"] < 0.8


def test_narma_tool_small(capsys, monkeypatch):
    mod = _load("narma")
    monkeypatch.setattr(mod, "N_TRAIN", 600)
    monkeypatch.setattr(mod, "N_TEST", 300)
    out = mod.run(seeds=1, laser=False)
    assert "prc_map_4x50" in out["nrmse"] and "esn_200" in out["nrmse"]
    for v in out["nrmse"].values():
        assert 0 < v["mean"] < 1.5


def test_bench_reservoir_small(capsys):
    mod = _load("bench_reservoir")
    assert mod.main(["--steps", "200", "--laser-steps", "60", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for k in ("prc_laser_4x50", "prc_map_4x50", "esn_200"):
        assert out["steps"][k]["median_us"] > 0
    assert out["ridge"]["solve_1000x200"]["median_ms"] > 0
    assert "targets_met" in out


def test_retarget_motor_lag_reproduces_the_papers_target_at_zero_and_reads_back(tmp_path):
    f = write_synthetic(tmp_path / "flight.csv")
    ds = dataset.read(f)
    # make the recorded target the paper's, from the same columns
    vz, T = ds["vz_up_m_s"], ds["thrust_up_N"]
    paper = np.full(len(T), np.nan)
    paper[:-1] = residual.residual_velocity_difference(vz[:-1], vz[1:], T[:-1], 3.3, 0.01)
    mod = _load("retarget_motor_lag")
    out0, out3 = tmp_path / "tau0.csv", tmp_path / "tau30.csv"
    assert mod.main([str(f), str(out0), "--motor-tau", "0"]) == 0
    assert mod.main([str(f), str(out3)]) == 0
    r0, r3 = dataset.read(out0)["residual_N"], dataset.read(out3)["residual_N"]
    np.testing.assert_allclose(r0[:-1], paper[:-1], rtol=1e-9, atol=1e-9)
    assert np.isnan(r0[-1])
    d = r3[:-1] - r0[:-1]
    # the lagged thrust differs where the command moves (here a 0.8 Hz sine plus noise)
    assert 0.01 < np.sqrt(np.mean(d**2)) < 1.0
    assert dataset.read(out3).meta["residual_target"]["motor_tau_s"] == 0.03
    with pytest.raises(SystemExit):
        mod.main([str(f), str(f)])  # never overwrite the recording


def test_map_narx_fits_a_surrogate_that_follows_the_lasers_first_layer(capsys):
    mod = _load("map_narx")
    assert mod.main(["--points=-10:-30", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    (pt,) = out["points"]
    assert (pt["injection_db"], pt["feedback_db"]) == (-10.0, -30.0)
    free = pt["free_running_nrmse"]
    assert len(free) == 4 and all(np.isfinite(free))
    assert free[0] < 0.1  # the first layer, free-running against the laser on fresh input
    with pytest.raises(SystemExit):
        mod.main(["--points=-10"])
    assert mod.main(["--points=-5:-30", "--phase-check", "--json"]) == 0
    (ph,) = json.loads(capsys.readouterr().out)["phase_check"]
    # more information cannot fit worse: the fields' phase is more than the intensities carry
    assert all(w <= wo + 1e-9 for w, wo in zip(ph["with_phase"], ph["without"])) and len(ph["without"]) == 3
