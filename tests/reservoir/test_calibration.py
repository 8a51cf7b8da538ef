"""The map's grid calibration: it follows the operating point, tracks the laser where the table says, refuses elsewhere."""
import numpy as np
import pytest

from reservoir import DeepPRC
from reservoir.calibration import compare_modes
from reservoir.prc import GRID_MAX_NRMSE, _map_grid

pytestmark = pytest.mark.board


def _drive(T=120, seed=7):
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (T, 3))


def test_the_grid_map_responds_to_the_feedback_level():
    U = _drive(60)
    a = DeepPRC(mode="map", calibration="grid", feedback_db=-30.0).run(U)
    b = DeepPRC(mode="map", calibration="grid", feedback_db=-36.0).run(U)
    assert np.abs(a - b).max() > 1e-3
    # the paper's calibration stays what it was and refuses to move
    assert DeepPRC(mode="map").config_hash() != DeepPRC(mode="map", calibration="grid").config_hash()
    with pytest.raises(ValueError, match="calibrated at operating point 'paper' only"):
        DeepPRC(mode="map", feedback_db=-36.0)


@pytest.mark.parametrize("fb", [-40.0, -30.0])
def test_the_grid_map_tracks_the_laser_as_its_fidelity_table_says(fb):
    kw = dict(injection_db=-5.0, feedback_db=fb, seed=0)
    m = DeepPRC(mode="map", calibration="grid", **kw)
    table = m.calibration_fidelity["held_out_nrmse"]
    assert m.calibration_fidelity["feedback_db"] == fb and max(table) <= GRID_MAX_NRMSE
    got = compare_modes(DeepPRC(mode="laser", **kw), m, _drive())["nrmse"]
    # a short fresh drive: within the table's held-out figure, with a margin
    for g, t in zip(got, table):
        assert g <= 1.3 * t + 0.05, (got, table)


def test_the_grid_map_refuses_outside_its_range_and_where_it_strays():
    with pytest.raises(ValueError, match=r"covers injection -15\.\.5 dB, feedback -40\.\.-10 dB"):
        DeepPRC(mode="map", calibration="grid", injection_db=8.0)
    with pytest.raises(ValueError, match=r"covers injection"):
        DeepPRC(mode="map", calibration="grid", n_nodes=30)
    with pytest.raises(ValueError, match=r"does not follow the laser near injection 0 dB, feedback -10 dB"):
        DeepPRC(mode="map", calibration="grid", injection_db=0.0, feedback_db=-10.0)
    with pytest.raises(ValueError, match="mode='map' only"):
        DeepPRC(mode="laser", calibration="grid")
    with pytest.raises(ValueError, match="calibration must be one of"):
        DeepPRC(calibration="everywhere")


def test_the_grid_file_says_how_it_was_made():
    g = _map_grid()
    prov = g["provenance"]
    assert prov["command"].startswith("python -m reservoir.calibration --grid")
    assert prov["git_commit"] and prov["created_utc"]
    assert len(g["points"]) == len(g["grid"]["injection_db"]) * len(g["grid"]["feedback_db"])
    for p in g["points"]:
        assert len(p["held_out_nrmse"]) == g["grid"]["n_layers"] and set(p["narma10_nrmse"]) == {"laser", "map"}


def test_a_grid_map_round_trips_through_its_config():
    m = DeepPRC(mode="map", calibration="grid", feedback_db=-33.0)
    m2 = DeepPRC.from_config(m.config(), m.masks)
    assert m2.config_hash() == m.config_hash()
    U = _drive(20)
    np.testing.assert_array_equal(m.run(U), m2.run(U))
