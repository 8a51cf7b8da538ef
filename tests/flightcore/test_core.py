"""The core's pure parts: frames, scenes, the dataset format, the extras guard."""
from __future__ import annotations

import math

import numpy as np
import pytest

from flightcore import frames
from flightcore.dataset import DatasetWriter, read
from flightcore.scenes import SCENES, get_scene

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board


def test_enu_ned_round_trip_and_north_heading():
    v = np.array([1.0, 2.0, 3.0])  # east, north, up
    assert np.allclose(frames.enu_to_ned(v), [2.0, 1.0, -3.0])
    assert np.allclose(frames.ned_to_enu(frames.enu_to_ned(v)), v)
    # body x along world north (ENU yaw pi/2) is PX4 heading 0
    q = np.array([math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
    R = frames.rot_enu_flu_to_ned_frd(frames.quat_to_rot(q))
    roll, pitch, yaw = frames.euler_ned_frd(R)
    assert abs(roll) < 1e-12 and abs(pitch) < 1e-12 and abs(yaw) < 1e-12
    # pitching the nose up in FLU is a positive NED pitch
    th = 0.1
    q_pitch = np.array([math.cos(-th / 2), 0, math.sin(-th / 2), 0])  # FLU: nose up is -y rotation
    _, pitch, _ = frames.euler_ned_frd(frames.rot_enu_flu_to_ned_frd(frames.quat_to_rot(q_pitch)))
    assert pitch == pytest.approx(th)


def test_scene_clearances():
    c = get_scene("confined")
    down, up, side = c.clearances(0.0, 0.0, 1.0)
    assert down == pytest.approx(1.0) and up == pytest.approx(1.6) and side == pytest.approx(1.2)
    d = get_scene("duct")
    down, up, side = d.clearances(0.0, 0.0, 1.2)
    assert down == pytest.approx(1.2) and up == pytest.approx(1.2) and side == pytest.approx(1.2)
    o = get_scene("open")
    assert math.isinf(o.clearances(0, 0, 10)[1])
    with pytest.raises(ValueError, match="unknown scene"):
        get_scene("cave")
    assert set(SCENES) == {"open", "ground", "ceiling", "duct", "confined", "low-culvert"}


def test_dataset_round_trip_and_torn_last_line(tmp_path):
    p = tmp_path / "d.csv"
    with DatasetWriter(p, meta={"mass_kg": 3.3}) as w:
        for k in range(5):
            w.write({"t_s": k * 0.01, "z_up_m": 1.0 + k, "vz_up_m_s": 0.0, "thrust_up_N": 32.0})
    with open(p, "a") as f:
        f.write("0.05,1.5")  # a crash mid-line
    d = read(p)
    assert len(d) == 5 and d.meta["mass_kg"] == 3.3
    assert np.allclose(d["z_up_m"], [1, 2, 3, 4, 5]) and np.isnan(d["residual_N"]).all()
    assert d.inputs.shape == (5, 3) and np.allclose(d.inputs[:, 1], 32.0)


def test_a_writer_that_fsyncs_in_its_thread_writes_the_same_file(tmp_path):
    rows = [{"t_s": k * 0.01, "z_up_m": 1.0 + k / 7, "residual_N": math.nan if k % 3 else 0.5} for k in range(250)]
    paths = []
    for threaded, wait in ((False, True), (True, True), (True, False)):
        p = tmp_path / f"d-{threaded}-{wait}.csv"
        w = DatasetWriter(p, fsync_rows=20, fsync_in_thread=threaded)
        for r in rows:
            w.write(r)
        w.close(wait=wait)
        if threaded:
            w._fsync_thread.join(timeout=10)
            assert not w._fsync_thread.is_alive() and w._fh.closed  # the thread closed it
        paths.append(p)
    first = paths[0].read_bytes()
    assert all(p.read_bytes() == first for p in paths[1:])
    assert len(read(paths[1])) == 250


def test_every_value_type_is_written_as_the_format_says(tmp_path):
    # empty for None, a missing column or NaN; an int (or bool) as str(); any other number as
    # repr(float()): the all-Python-floats fast path and the general one write the same fields
    def spec(v):
        if v is None or (isinstance(v, float) and math.isnan(v)):
            return ""
        return repr(float(v)) if not isinstance(v, int) else str(v)

    rng = np.random.default_rng(3)
    pool = [0.1, -0.0, 1e-300, 1e300, math.inf, -math.inf, math.nan, 3, -7, True, False, None,
            np.float64(2.5), np.float64("nan"), np.float32(0.3), np.int64(7), np.bool_(True)]
    cols = [f"c{i}" for i in range(6)]
    rows, want = [], []
    for k in range(400):
        plain = k % 2 == 0  # every other row of Python floats, ints and NaNs only
        choice = pool[:10] if plain else pool
        row = {c: choice[int(rng.integers(len(choice)))] for c in cols}
        if not plain and k % 3 == 0:
            del row["c2"]
        if plain:
            row["c1"] = float(rng.normal())
        rows.append(row)
        want.append(",".join(spec(row.get(c)) for c in cols))
    w = DatasetWriter(tmp_path / "d.csv", columns=cols)
    for row in rows:
        w.write(row)
    w.close()
    assert (tmp_path / "d.csv").read_text().splitlines() == [",".join(cols)] + want
    assert any(",,," in line for line in want)  # NaNs side by side were in it


def test_ground_effect_ratios_at_one_rotor_radius():
    """Sanchez-Cuevas et al. 2017 for the P600 at z/R = 1, the values its
    docstring gives; Cheeseman-Bennett's 16/15 at z = R."""
    from flightcore.ground_effect import P600_GEOMETRY, cheeseman_bennett_ratio, sanchez_cuevas_ratio

    R = P600_GEOMETRY["R"]
    for k_b, want in ((2.0, 1.228), (0.5, 1.147), (0.0, 1.123)):
        assert sanchez_cuevas_ratio(R, K_b=k_b) == pytest.approx(want, abs=6e-4)
    assert cheeseman_bennett_ratio(R) == pytest.approx(16.0 / 15.0)
    # clamped below half a radius: finite on the ground
    assert math.isfinite(sanchez_cuevas_ratio(0.0))


def test_a_missing_extra_is_named_in_one_line(monkeypatch):
    import sys

    from flightcore.extras import MissingExtraError, require

    monkeypatch.setitem(sys.modules, "matplotlib", None)  # as if not installed
    with pytest.raises(MissingExtraError, match=r"pip install 'prc-companion\[plots\]'") as exc:
        require("matplotlib")
    assert "\n" not in str(exc.value)
    assert require("math").sqrt(4.0) == 2.0
