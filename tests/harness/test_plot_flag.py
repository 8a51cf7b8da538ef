"""``prc-sitl demo --plot``: without matplotlib, refused in one line naming the
``plots`` extra before anything flies; with it (or without ``--plot``), no refusal.

No test here flies: each runs ``harness.cli.main`` in a child interpreter
where ``sys.modules['matplotlib'] = None`` stands for a missing matplotlib,
and where a flight, if one were started, stops at once with a marker.
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# argv[1]: "missing" (matplotlib hidden) or "present"; argv[2:]: prc-sitl's arguments.
# run_demo is replaced by one that raises, so that reaching it costs nothing:
# prc-sitl answers 1 ("a flight that did not complete") and the marker names it.
CHILD = r"""
import json, sys
if sys.argv[1] == "missing":
    sys.modules["matplotlib"] = None
import harness.demo

def run_demo(*args, **kwargs):
    raise RuntimeError("REACHED-THE-FLIGHTS")

harness.demo.run_demo = run_demo
from harness.cli import main
rc = main(sys.argv[2:])
print(json.dumps({"rc": rc}))
"""


def _demo(matplotlib: str, *args: str, out: Path):
    r = subprocess.run([sys.executable, "-c", CHILD, matplotlib, "demo", "--out", str(out), *args],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.stdout.strip(), r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])["rc"], r.stderr


def test_plot_without_matplotlib_is_refused_in_one_line_before_flying(tmp_path):
    rc, err = _demo("missing", "--plot", out=tmp_path / "demo-out")
    assert rc == 2, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert lines[0].startswith("prc-sitl demo: --plot: ")
    assert "pip install 'prc-companion[plots]'" in lines[0]
    assert "REACHED-THE-FLIGHTS" not in err
    assert not (tmp_path / "demo-out").exists()


def test_without_plot_a_missing_matplotlib_does_not_stop_the_demo(tmp_path):
    rc, err = _demo("missing", out=tmp_path / "demo-out")
    assert rc == 1 and "REACHED-THE-FLIGHTS" in err, err
    assert "prc-companion[plots]" not in err


def test_plot_with_matplotlib_goes_on_to_fly(tmp_path):
    pytest.importorskip("matplotlib", reason="the plots extra: pip install 'prc-companion[plots]'")
    rc, err = _demo("present", "--plot", out=tmp_path / "demo-out")
    assert rc == 1 and "REACHED-THE-FLIGHTS" in err, err


def test_the_missing_extra_is_a_one_line_import_error_naming_the_extra(monkeypatch):
    from flightcore.extras import MissingExtraError
    from harness.plots import require_pyplot

    monkeypatch.setitem(sys.modules, "matplotlib", None)
    monkeypatch.delitem(sys.modules, "matplotlib.pyplot", raising=False)
    with pytest.raises(MissingExtraError) as exc:
        require_pyplot()
    assert isinstance(exc.value, ImportError)
    assert "\n" not in str(exc.value) and "pip install 'prc-companion[plots]'" in str(exc.value)
