"""A derivation resumes from its run cache (flowsim.lbm.runcache)."""
import json

import numpy as np
import pytest

from flowsim.lbm import derive, runcache
from flowsim.lbm.runcache import RunCache

# two floor nodes (one with its thrust step), the free-air step, one held-out
# hover and the held-out step: five LBM runs, no lateral ones
TINY = dict(derive.QUICK, r_over_h=(0.0, 1.0), r_over_c=(0.0,), r_over_w=(0.0,), lat_r_over_w=(0.0,),
            t_s=0.05, average_s=0.03, step_s=0.03, half_width_m=0.8,
            heldout_static=((2.0, None, None),), heldout_step_h=2.0)
TABLES = ("eta_lift", "eta_thrust", "sigma_xyz", "dyn_tau_s", "dyn_gain", "kappa_free_air", "tau_unsteady_s")


class _NoLBM:
    def __init__(self, *a, **k):
        raise AssertionError("the derivation ran the LBM although the cache held the run")


def test_a_second_derivation_reads_every_run_back_and_gives_the_same_model(tmp_path, monkeypatch):
    warned = []
    first = RunCache(tmp_path / "runs", warn=warned.append)
    t1 = derive.derive(TINY, progress=lambda m: None, cache=first)
    files = sorted((tmp_path / "runs").glob("*.npz"))
    assert first.hits == 0 and first.misses == len(files) == 5
    assert not list((tmp_path / "runs").glob("*.tmp*"))  # written whole, nothing half left

    monkeypatch.setattr(derive, "Run", _NoLBM)  # from here on, any LBM run fails the test
    second = RunCache(tmp_path / "runs", warn=warned.append)
    t2 = derive.derive(TINY, progress=lambda m: None, cache=second)
    assert second.hits == 5 and second.misses == 0 and warned == []
    for k in TABLES:
        np.testing.assert_array_equal(t2[k], t1[k])
    assert json.loads(str(t2["heldout_json"])) == json.loads(str(t1["heldout_json"]))
    prov = json.loads(str(t2["provenance_json"]))
    assert prov["cache"] == {"dir": str(tmp_path / "runs"), "runs_reused": 5, "runs_made": 0}
    assert all(c["cached"] for c in prov["cases"])
    monkeypatch.undo()

    # a file cut short (a full disk, a copy stopped part way) is reported, and that run flown again
    files[0].write_bytes(files[0].read_bytes()[:200])
    third = RunCache(tmp_path / "runs", warn=warned.append)
    t3 = derive.derive(TINY, progress=lambda m: None, cache=third)
    assert third.hits == 4 and third.misses == 1
    assert len(warned) == 1 and "cannot be used" in warned[0] and files[0].name in warned[0]
    for k in TABLES:
        np.testing.assert_allclose(t3[k], t1[k], rtol=1e-6, atol=1e-9)


def test_runs_of_other_settings_or_other_code_are_not_reused(tmp_path, monkeypatch):
    cache = RunCache(tmp_path)
    a = {"dx_m": 0.04, "h_m": 0.19}
    cache.put(a, {"series": np.arange(3.0)})
    assert cache.get(a)["series"].tolist() == [0.0, 1.0, 2.0]
    assert cache.get(dict(a, h_m=0.38)) is None
    monkeypatch.setattr(runcache, "code_fingerprint", lambda: "other code")
    assert RunCache(tmp_path).get(a) is None


def test_the_code_fingerprint_ignores_docstrings_and_comments_only():
    code = runcache._code_of
    base = 'def f(x):\n    """Twice x."""\n    return 2 * x\n'
    assert code(base) == code('def f(x):\n    """Two times x, documented anew."""\n    return 2 * x  # doubled\n')
    assert code(base) == code("def f(x):\n    return 2 * x\n")
    assert code(base) != code('def f(x):\n    """Twice x."""\n    return 3 * x\n')


def test_derive_cli_takes_a_cache_directory(tmp_path, capsys):
    with pytest.raises(SystemExit):
        derive.main(["--out", str(tmp_path / "m.npz"), "--cache"])
    assert "--cache" in capsys.readouterr().err
