"""tools/evidence.py end to end (quick mode) and a two-task tools/sweep.py on a Dask LocalCluster."""
from __future__ import annotations

import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[2]

STAGES = (
    "## 1. Data collection",
    "## 2. Prediction comparison (Fig. 3)",
    "## 3. Closed-loop tracking (Fig. 4)",
    "## 4. Cost comparison (Fig. 5)",
    "## 5. Online adaptation (Fig. 6)",
    "## Targets",
    "## Commands and seeds",
)


@pytest.mark.slow
def test_evidence_quick_writes_every_stage(tmp_path):
    pytest.importorskip("matplotlib", reason="the paper's figures need the plots extra: pip install 'prc-companion[plots]'")
    out = tmp_path / "ev"
    # shorter than --quick's defaults so the test stays within a few minutes on 2 cores
    cmd = [sys.executable, "-m", "tools.evidence", "--quick", "--out", str(out),
           "--duration", "10", "--adapt-duration", "30", "--epochs", "2", "--seeds", "0"]  # seed 0: the paper's multisine
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=420)
    assert p.returncode == 0, p.stderr[-3000:]
    report = (out / "report.md").read_text()
    for s in STAGES:
        assert s in report, s
    figs = out / "figures"
    assert (figs / "closed_loop_fig4.png").stat().st_size > 0
    assert (figs / "adaptation_fig6.png").stat().st_size > 0
    assert (figs / "cost" / "prediction_fig5_radar.png").stat().st_size > 0
    assert (figs / "ground-multisine" / "prediction_fig3.png").stat().st_size > 0
    # every figure the report links exists
    import re

    for rel in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", report):
        assert (out / rel).is_file(), rel
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["prediction"]) >= {"high-multisine", "ground-multisine", "confined-multisine"}
    assert {r["scene"] for r in summary["closed_loop"]} == {"open", "confined"}
    assert summary["adaptation"]["refits"], "the PRC refit in flight"
    # scored against flowsim's truth too; entering the low culvert is felt:
    # the frozen PRC's error against the truth rises after the change
    assert summary["adaptation"]["scenes"] == ["ground", "low-culvert"]
    frozen = next(r for r in summary["adaptation"]["table_true"] if r["predictor"] == "prc (frozen)")
    assert frozen["post_rmse_N"] > 1.5 * frozen["pre_rmse_N"], frozen
    assert "MET" in report or "MISSED" in report


def test_evidence_one_stage_only(tmp_path):
    """--stages redoes one stage (here the closed loop, one short trial) and
    says 'not run' for the others; a bad stage name is refused."""
    out = tmp_path / "ev"
    cmd = [sys.executable, "-m", "tools.evidence", "--quick", "--out", str(out), "--duration", "4",
           "--stages", "closed-loop", "--workers", "1"]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["config"]["stages"] == ["closed-loop"]
    assert {r["scene"] for r in summary["closed_loop"]} == {"open", "confined"}
    assert summary["prediction"] == {} and summary["adaptation"] is None
    report = (out / "report.md").read_text()
    assert "(not run)" in report and "Near-ground prediction" not in report
    assert set(summary["targets"]) == {"closed loop confined"}
    p = subprocess.run(cmd[:-4] + ["--stages", "landing"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--stages" in p.stderr
    p = subprocess.run(cmd + ["--adapt-scenes", "ground:cave"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode == 2 and "--adapt-scenes" in p.stderr


def test_sweep_two_tasks_on_local_cluster(tmp_path):
    if importlib.util.find_spec("dask") is None or importlib.util.find_spec("distributed") is None:
        pytest.skip("dask[distributed] not installed: pip install 'prc-companion[cluster]'")
    out = tmp_path / "sw"
    cmd = [sys.executable, "-m", "tools.sweep", "--param", "injection_db=-10,-5",
           "--duration", "6", "--workers", "2", "--out", str(out)]
    p = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    assert len(data["results"]) == 2
    assert sorted(r["params"]["injection_db"] for r in data["results"]) == [-10, -5]
    # each task had its own flowsim: two distinct output directories with their own flights
    assert len({r["out_dir"] for r in data["results"]}) == 2
    for r in data["results"]:
        assert r["rmse_no_ff_m"] > 0 and r["rmse_ff_m"] > 0
    md = (out / "sweep.md").read_text()
    assert "injection_db" in md and "| -10 |" in md
    # prc-laser (the default): the injection ratio acts, so the two tasks differ
    a, b = data["results"]
    assert a["nrmse"] != b["nrmse"]


def test_sweep_rejects_unknown_parameter(tmp_path):
    if importlib.util.find_spec("dask") is None:
        pytest.skip("dask[distributed] not installed: pip install 'prc-companion[cluster]'")
    p = subprocess.run([sys.executable, "-m", "tools.sweep", "--param", "bogus=1,2",
                        "--out", str(tmp_path)], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert p.returncode != 0 and "bogus" in p.stderr


def test_offline_sweep_scores_recorded_data_without_flying(tmp_path):
    if importlib.util.find_spec("dask") is None or importlib.util.find_spec("distributed") is None:
        pytest.skip("dask[distributed] not installed: pip install 'prc-companion[cluster]'")
    csv = tmp_path / "ground.csv"
    rec = subprocess.run([sys.executable, "-m", "tools.record_flight", "--scene", "ground",
                          "--duration", "10", "--seed", "3", "--out", str(csv)],
                         cwd=REPO, capture_output=True, text=True, timeout=300)
    assert rec.returncode == 0, rec.stderr[-3000:]
    out = tmp_path / "sw"
    p = subprocess.run([sys.executable, "-m", "tools.sweep", "--param", "feedback_db=-40,-20",
                        "--datasets", str(csv), "--workers", "2", "--out", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    assert data["config"]["datasets"] == [str(csv.resolve())]
    a, b = sorted(data["results"], key=lambda r: r["params"]["feedback_db"])
    assert np.isfinite(a["nrmse"]) and np.isfinite(b["nrmse"]) and a["nrmse"] != b["nrmse"]
    assert not any((out / d).is_dir() for d in ("task-000-seed0", "task-001-seed0"))  # nothing flown
    assert "offline" in (out / "sweep.md").read_text()
    bad = subprocess.run([sys.executable, "-m", "tools.sweep", "--param", "feedback_db=-40",
                          "--datasets", str(tmp_path / "missing.csv"), "--out", str(out)],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "no such file" in bad.stderr
