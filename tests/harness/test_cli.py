"""The command lines: help, clear errors for bad flags, the subcommands."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest


def run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", *args], capture_output=True, text=True, timeout=timeout)


def test_flowsim_help_and_bad_flags():
    r = run("flowsim", "--help")
    assert r.returncode == 0 and "--lockstep" in r.stdout and "--scene" in r.stdout
    r = run("flowsim", "--scene", "cave")
    assert r.returncode == 2 and "invalid choice: 'cave'" in r.stderr
    r = run("flowsim", "--speed", "-2")
    assert r.returncode == 2 and "--speed must be >= 0" in r.stderr
    r = run("flowsim", "--param", "NOT_A_PARAM=1")
    assert r.returncode == 2 and "unknown parameter" in r.stderr
    r = run("flowsim", "--scene-change", "abc")
    assert r.returncode == 2 and "TIME:SCENE" in r.stderr
    r = run("flowsim", "validate", "no-such-case")
    assert r.returncode == 2


def test_flowsim_runs_for_a_duration_and_reports(tmp_path):
    r = run("flowsim", "--speed", "0", "--duration", "2", "--log-dir", str(tmp_path), "--truth-port", "0",
            "--onboard-local-port", "0", "--gcs-local-port", "0")
    assert r.returncode == 0, r.stderr
    assert "stopped at t=2.00 s after 200 ticks" in r.stderr
    assert list(tmp_path.glob("flowsim-*.csv")) and list(tmp_path.glob("flowsim-*.events.log"))


def test_flowsim_flies_the_reduced_model_it_is_given_and_refuses_a_bad_one(tmp_path):
    from flowsim.lbm.reduced import DEFAULT_PATH

    mine = tmp_path / "derived.npz"
    shutil.copy(DEFAULT_PATH, mine)
    ports = ("--truth-port", "0", "--onboard-local-port", "0", "--gcs-local-port", "0")
    r = run("flowsim", "--speed", "0", "--duration", "0.5", "--reduced-model", str(mine),
            "--log-dir", str(tmp_path), *ports)
    assert r.returncode == 0, r.stderr
    assert f"residual reduced ({mine})" in r.stderr
    (meta_path,) = tmp_path.glob("flowsim-*.meta.json")
    meta = json.loads(meta_path.read_text())
    # the log says which model it was flown against, and how that model was derived
    assert meta["reduced_model_file"] == str(mine)
    assert meta["reduced_model_provenance"]["dx_m"] == 0.04 and meta["reduced_model_provenance"]["run_s"] > 0

    bad = tmp_path / "cut.npz"
    bad.write_bytes(mine.read_bytes()[:1000])  # a copy stopped part way
    r = run("flowsim", "--speed", "0", "--duration", "0.5", "--reduced-model", str(bad), "--no-log", *ports)
    assert r.returncode == 2 and f"reduced residual file {bad} is corrupt" in r.stderr
    r = run("flowsim", "--residual", "analytic", "--reduced-model", str(mine), "--no-log", *ports)
    assert r.returncode == 2 and "--reduced-model is a file for --residual reduced" in r.stderr


def test_companion_demo_refuses_a_bad_model_file_before_it_flies(tmp_path):
    bad = tmp_path / "cut.npz"
    bad.write_bytes(b"PK\x03\x04 not the rest of a zip")
    r = run("harness", "demo", "--duration", "2", "--reduced-model", str(bad), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and f"--reduced-model: reduced residual file {bad} is corrupt" in r.stderr
    r = run("harness", "demo", "--residual", "analytic", "--reduced-model", str(bad), "--out", str(tmp_path / "out"))
    assert r.returncode == 2 and "is a file for --residual reduced" in r.stderr
    assert not (tmp_path / "out").exists()


def test_companion_demo_flies_both_flights_against_the_model_file_it_is_given(tmp_path):
    from flowsim.lbm.reduced import DEFAULT_PATH

    mine = tmp_path / "derived.npz"
    shutil.copy(DEFAULT_PATH, mine)
    r = run("harness", "demo", "--duration", "3", "--reduced-model", str(mine), "--out", str(tmp_path / "out"),
            "--json", timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    for label in ("no-ff", "ff"):
        (meta,) = (tmp_path / "out" / f"flowsim-{label}").glob("flowsim-*.meta.json")
        assert json.loads(meta.read_text())["reduced_model_file"] == str(mine)


def test_a_flight_whose_flowsim_refused_to_start_says_why(tmp_path):
    from harness.lockstep import fly_lockstep
    from companion.predictors import make_predictor
    from companion.trajectory import make_trajectory

    with pytest.raises(RuntimeError, match="flowsim exited with status 2: .*unknown parameter") as err:
        fly_lockstep("confined", make_trajectory("multisine", 0.5, 1.5, 2.0, seed=0), make_predictor("none"),
                     out_dir=tmp_path, label="bad", seed=0, flowsim_args=["--param", "NOT_A_PARAM=1"],
                     flight_kw={"connect_timeout_s": 3.0})
    assert str(tmp_path / "flowsim-bad.stderr") in str(err.value)


def test_companion_daemon_check_and_bad_config(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[link]\nendpoint = "udpin:0.0.0.0:14540"\n')
    r = run("companion", "daemon", "--config", str(cfg), "--set", "feedforward.max_fraction_of_weight=0.2", "--check")
    assert r.returncode == 0, r.stderr
    c = json.loads(r.stdout)
    assert c["feedforward"]["max_fraction_of_weight"] == 0.2 and c["link"]["endpoint"] == "udpin:0.0.0.0:14540"
    cfg.write_text('[link]\nendpont = "udpin:0.0.0.0:14540"\n')
    r = run("companion", "daemon", "--config", str(cfg), "--check")
    assert r.returncode == 2 and "endpont" in r.stderr
    r = run("companion", "retrain", "--help")
    assert r.returncode == 0 and "--out" in r.stdout
    r = run("harness", "demo", "--duration", "-1")
    assert r.returncode == 2


def test_companion_run_flies_a_trajectory_against_flowsim_and_lands(tmp_path):
    from harness.sitl import FlowsimProcess
    from flightcore.dataset import read

    with FlowsimProcess("ground", lockstep=True, speed=0.0, seed=3, stderr_path=tmp_path / "fs.err") as fs:
        r = run("companion", "run", "--connect", fs.endpoint, "--duration", "3", "--scene-band", "0.3:1.0",
                "--dataset", str(tmp_path / "run.csv"), timeout=180)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "landed and disarmed" in r.stderr
    d = read(tmp_path / "run.csv")
    m = d["tracking"] == 1
    assert m.sum() >= 290 and 0.25 < d["z_up_m"][m].min() and d["z_up_m"][m].max() < 1.05


def test_help_says_loopback_by_default_and_how_to_force_a_model(capsys):
    from companion import cli
    from companion.retrain import build_parser

    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    assert "default udpin:127.0.0.1:14540" in out and "udpin:0.0.0.0:14540 when the autopilot is on another host" in out
    text = " ".join(build_parser().format_help().split())
    assert "--force" in text and "fails its validation" in text
    # a malformed --connect is one line, exit 2, before anything opens
    assert cli.main(["run", "--connect", "udpin:999.1.1.1:14540"]) == 2
    err = capsys.readouterr().err.strip()
    assert "not an IPv4 address" in err and "\n" not in err


@pytest.mark.skipif(sys.platform == "win32", reason="needs POSIX RLIMIT_FSIZE (Windows has no file-size limit)")
def test_a_disk_that_fills_in_flight_stops_the_recording_not_the_flight(tmp_path):
    """The companion may write no file past 60 kB (RLIMIT_FSIZE: every write
    beyond it fails with EFBIG, as a full disk's with ENOSPC): the dataset
    fills 1.5 s into the flight. It says so in one line, flies on and lands;
    what was written stays readable."""
    import resource

    from harness.sitl import FlowsimProcess
    from flightcore.dataset import read

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))

    with FlowsimProcess("ground", lockstep=True, speed=0.0, seed=3, stderr_path=tmp_path / "fs.err") as fs:
        r = subprocess.run([sys.executable, "-m", "companion", "run", "--connect", fs.endpoint, "--duration", "3",
                            "--scene-band", "0.3:1.0", "--dataset", str(tmp_path / "run.csv")],
                           capture_output=True, text=True, timeout=180, preexec_fn=limit)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "Traceback" not in r.stderr
    assert "landed and disarmed" in r.stderr
    said = [ln for ln in r.stderr.splitlines() if "cannot write the dataset" in ln]
    assert len(said) == 1 and "recording stopped, the flight goes on" in said[0], r.stderr[-2000:]
    assert "closing the dataset" not in r.stderr  # one line, not one per thing that then fails
    d = read(tmp_path / "run.csv")  # the rows before the limit, whole
    assert 50 <= len(d["t_s"]) and (tmp_path / "run.csv").stat().st_size <= 60_000
