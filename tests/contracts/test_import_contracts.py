"""The packages' arrows point one way, and the board's install stays small.

Two checks, both on the real source:

- **static**: every ``import`` statement in a package's files (top level or
  inside a function, absolute or relative) is parsed, and one that reaches a
  package it must not know fails, naming the file and line;
- **in a clean interpreter**: importing every module of what runs on the
  board (``flightcore``, ``reservoir``, ``companion``) loads none of the
  simulator, the harness, nor a heavy extra (lbmpy, sympy, torch,
  matplotlib, mavsdk, dask).
"""
from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

# fast and extra-free: CI runs these in the board's install too (Python 3.10, core only)
pytestmark = pytest.mark.board

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ("flightcore", "reservoir", "flowsim", "companion", "harness")
# package -> the project's packages it may import (besides itself)
ALLOWED = {
    "flightcore": set(),
    "reservoir": {"flightcore"},
    "flowsim": {"flightcore"},
    "companion": {"flightcore", "reservoir"},
    "harness": {"flightcore", "reservoir", "flowsim", "companion"},
}
HEAVY = ("lbmpy", "pystencils", "sympy", "torch", "matplotlib", "mavsdk", "dask", "flowsim", "harness")


def _imports(path: Path, package: str):
    """(line, absolute top-level name) of every import in ``path``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    parts = path.relative_to(ROOT).with_suffix("").parts
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield node.lineno, a.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                base = parts[:-1] if parts[-1] != "__init__" else parts[:-1]
                up = node.level - 1
                base = base[: len(base) - up] if up else base
                yield node.lineno, (base[0] if base else package)
            elif node.module:
                yield node.lineno, node.module.split(".")[0]


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_a_package_imports_only_what_its_contract_allows(package):
    bad = []
    for path in sorted((ROOT / package).rglob("*.py")):
        for line, name in _imports(path, package):
            if name in PROJECT and name != package and name not in ALLOWED[package]:
                bad.append(f"{path.relative_to(ROOT)}:{line} imports {name}")
    assert not bad, f"{package} may import only {sorted(ALLOWED[package]) or 'nothing of the project'}:\n" + "\n".join(bad)


def test_no_project_package_imports_the_harness_or_the_tools():
    for package in ("flightcore", "reservoir", "flowsim", "companion"):
        for path in (ROOT / package).rglob("*.py"):
            for line, name in _imports(path, package):
                assert name not in ("harness", "tools", "tests"), f"{path.relative_to(ROOT)}:{line} imports {name}"


def _modules(package: str) -> list[str]:
    out = []
    for path in sorted((ROOT / package).rglob("*.py")):
        rel = path.relative_to(ROOT).with_suffix("").parts
        if rel[-1] == "__main__":
            continue
        out.append(".".join(rel[:-1] if rel[-1] == "__init__" else rel))
    return out


def test_what_runs_on_the_board_loads_no_simulator_and_no_extra():
    mods = [m for p in ("flightcore", "reservoir", "companion") for m in _modules(p)]
    # the baselines that need an extra import it lazily, on use; importing them is fine
    code = ("import importlib, json, sys\n"
            f"for m in {mods!r}:\n    importlib.import_module(m)\n"
            "print(json.dumps(sorted(sys.modules)))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 0, r.stderr
    loaded = json.loads(r.stdout)
    leaked = sorted({m.split(".")[0] for m in loaded} & set(HEAVY))
    assert not leaked, f"importing the board's packages loaded {leaked}"


@pytest.mark.parametrize("package", ["flightcore", "reservoir", "flowsim", "companion", "harness"])
def test_every_package_says_what_it_is_for(package):
    import importlib

    doc = importlib.import_module(package).__doc__ or ""
    assert len(doc.split()) >= 12, f"{package}/__init__.py needs a docstring that names the package's job"


def test_every_module_of_every_package_imports():
    """A module moved between packages leaves no import behind that points at
    its old home (the heavy extras are imported lazily, on use)."""
    mods = [m for p in PROJECT for m in _modules(p)]
    code = ("import importlib, sys\nbad = []\n"
            f"for m in {mods!r}:\n"
            "    try:\n        importlib.import_module(m)\n"
            "    except Exception as exc:\n        bad.append(f'{m}: {exc!r}')\n"
            "print('\\n'.join(bad)); sys.exit(1 if bad else 0)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
