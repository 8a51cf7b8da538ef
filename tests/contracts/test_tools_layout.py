"""tools/ is run from the checkout, never by patching the import path."""
from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
# every module is a tool, except the helpers the tools share (a leading underscore)
TOOLS = sorted(p.stem for p in (ROOT / "tools").glob("*.py") if not p.stem.startswith("_"))
PATCH = re.compile(r"sys\.path\.(insert|append|extend)|sys\.path\s*(\+?=)")


def test_no_script_patches_the_import_path():
    scripts = [p for d in ("tools", "research") if (ROOT / d).is_dir() for p in (ROOT / d).rglob("*.py")]
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in scripts
           for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if PATCH.search(line)]
    assert not bad, "patches sys.path (use python -m tools.<name> from the checkout): " + ", ".join(bad)


@pytest.mark.parametrize("tool", TOOLS)
def test_every_tool_answers_help_as_a_module(tool):
    r = subprocess.run([sys.executable, "-m", f"tools.{tool}", "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "usage:" in r.stdout.lower()
