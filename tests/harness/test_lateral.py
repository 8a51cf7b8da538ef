"""Beyond the paper: the residual across the flow (world ENU x and y).

A real flowsim over loopback, in lockstep: the P600 takes off 0.6 m off the
confined culvert's centre line, where the reduced LBM model pulls it towards
the near wall; the companion's lateral estimate from telemetry must find the
same force as flowsim applied.
"""
from __future__ import annotations

import subprocess
import sys

import numpy as np

from harness.lockstep import fly_lockstep
from companion.predictors import make_predictor
from companion.trajectory import band_above_home, make_trajectory


def test_off_centre_in_the_culvert_the_wall_pull_is_measured(tmp_path):
    lo, hi = band_above_home("confined")
    traj = make_trajectory("multisine", lo, hi, 8.0, seed=2)
    f = fly_lockstep("confined", traj, make_predictor("none"), out_dir=tmp_path, label="wall", seed=2,
                     feedforward=False, flowsim_args=["--start-y", "0.6"], timeout_s=240)
    c = f.columns
    m = c["tracking"] == 1
    est_y, true_y = c["residual_y_N"][m], c["residual_true_y_N"][m]
    est_x, true_x = c["residual_x_N"][m], c["residual_true_x_N"][m]
    ok = np.isfinite(est_y) & np.isfinite(true_y)
    assert ok.sum() > 700
    # the wall (ENU +y) pulls; PX4 leans away to hold position; the estimate finds the pull
    assert np.mean(true_y[ok]) > 0.1
    assert abs(np.mean(est_y[ok]) - np.mean(true_y[ok])) < 0.05
    assert np.mean(c["thrust_y_N"][m]) < -0.1
    # nothing along the culvert
    assert abs(np.mean(true_x[ok])) < 0.02 and abs(np.mean(est_x[ok])) < 0.05
    # the position the companion sees is PX4's local frame: relative to home
    assert np.nanmax(np.abs(c["y_enu_m"][m])) < 0.05


def test_flowsim_refuses_a_start_inside_the_wall():
    r = subprocess.run([sys.executable, "-m", "flowsim", "--scene", "confined", "--start-y", "1.0", "--duration", "0.1",
                        "--no-log", "--truth-port", "0", "--onboard-local-port", "0", "--gcs-local-port", "0"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--start-y" in r.stderr and "wall" in r.stderr
