"""Does the board's install resolve to wheels, and to nothing of an extra?

    python tools/check_board_install.py [--platform P ...] [--python-version 3.10] [--json] [--dest DIR]
    python -m tools.check_board_install ...

Reads the core dependencies from pyproject.toml, keeps those whose
environment marker holds on the target (``tomli; python_version < '3.11'``
is kept for 3.10, dropped for 3.11), and runs ``pip download
--only-binary=:all: --python-version V --platform P`` for them into a
temporary directory (or ``--dest``, kept: wheels to carry to an offline
board). It lists the wheels pip chose and fails, exit 1 and one line on
stderr, if resolution fails or a package of an extra comes in: lbmpy,
pystencils, sympy, mavsdk, torch, matplotlib, or any other requirement of
pyproject's optional-dependencies. ``--json`` prints one JSON object instead.

The default target is a Jetson-class aarch64 board on JetPack 6's system
Python 3.10 seen as ``manylinux2014_aarch64`` (glibc 2.17 wheels: every
floor has them). JetPack 6 is Ubuntu 22.04, glibc 2.35, so pip on the board
also takes newer manylinux wheels; ``--platform`` repeats to say so, as pip
(before 24) does not widen a ``manylinux_2_35`` tag by itself::

    python tools/check_board_install.py --platform manylinux_2_35_aarch64 \\
        --platform manylinux_2_28_aarch64 --platform manylinux2014_aarch64

pip evaluates the markers of the dependencies' own requirements for the
interpreter that runs it, not for ``--python-version``: run this tool with a
Python of the target version (CI runs it with the board venv's 3.10) for an
exact answer; the JSON's ``note`` says when the versions differ. Needs the
package indexes (PyPI); about 10-20 s with a warm pip cache.
"""
from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the core's tomli
    import tomli as tomllib

try:
    from packaging.requirements import Requirement
except ModuleNotFoundError:  # a venv without packaging still has pip's copy
    from pip._vendor.packaging.requirements import Requirement  # type: ignore[no-redef]

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = ROOT / "pyproject.toml"
DEFAULT_PLATFORM = "manylinux2014_aarch64"
DEFAULT_PYTHON = "3.10"
#: never on the board, whatever the extras say (the brief of the board install)
ALWAYS_FORBIDDEN = ("lbmpy", "pystencils", "sympy", "mavsdk", "torch", "matplotlib")


class CheckError(Exception):
    """The check could not be run or did not pass; the message is one line."""


def normalize(name: str) -> str:
    """PEP 503 name: ``Foo_Bar.baz`` -> ``foo-bar-baz``."""
    return re.sub(r"[-_.]+", "-", name).lower()


def read_pyproject(path: Path = PYPROJECT) -> dict:
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise CheckError(f"cannot read {path}: {exc}") from exc


def forbidden_names(project: dict) -> set[str]:
    """ALWAYS_FORBIDDEN, and every package an extra brings (its direct
    requirements) that is not also a core dependency (nor the project itself)."""
    name = normalize(project.get("name", ""))
    core = {normalize(Requirement(r).name) for r in project.get("dependencies", [])}
    extras = set()
    for reqs in project.get("optional-dependencies", {}).values():
        extras |= {normalize(Requirement(r).name) for r in reqs}
    return {normalize(n) for n in ALWAYS_FORBIDDEN} | (extras - core - {name, "pytest"})


def machine_of(platform: str) -> str:
    for arch in ("aarch64", "x86_64", "armv7l", "ppc64le", "s390x", "i686"):
        if platform.endswith(arch):
            return arch
    return platform.rsplit("_", 1)[-1]


def target_environment(python_version: str, platform: str) -> dict[str, str]:
    """The marker variables of CPython ``python_version`` on a Linux ``platform``."""
    parts = python_version.split(".")
    if len(parts) < 2 or not all(p.isdigit() for p in parts):
        raise CheckError(f"--python-version must be MAJOR.MINOR, got {python_version!r}")
    return {
        "python_version": ".".join(parts[:2]),
        "python_full_version": ".".join(parts + ["0"] * (3 - len(parts))),
        "implementation_name": "cpython",
        "platform_python_implementation": "CPython",
        "platform_machine": machine_of(platform),
        "platform_system": "Linux",
        "sys_platform": "linux",
        "os_name": "posix",
    }


def core_requirements(project: dict, env: dict[str, str]) -> list[str]:
    """The core dependencies whose marker holds on the target, markers stripped."""
    out = []
    for text in project.get("dependencies", []):
        req = Requirement(text)
        if req.marker is not None and not req.marker.evaluate(env):
            continue
        extras = f"[{','.join(sorted(req.extras))}]" if req.extras else ""
        out.append(f"{req.name}{extras}{req.specifier}")
    return out


_WHEEL = re.compile(r"^(?P<name>[^-]+)-(?P<version>[^-]+)(-\d[^-]*)?-(?P<py>[^-]+)-(?P<abi>[^-]+)-(?P<plat>[^-]+)\.whl$")


def list_wheels(dest: Path) -> list[dict]:
    out = []
    for f in sorted(dest.iterdir()):
        m = _WHEEL.match(f.name)
        entry = {"file": f.name, "size_bytes": f.stat().st_size}
        if m:
            entry.update(name=normalize(m["name"]), version=m["version"], tags=f"{m['py']}-{m['abi']}-{m['plat']}")
        else:  # not a wheel (cannot happen with --only-binary=:all:, but say so if it does)
            entry.update(name=normalize(f.name.split("-")[0]), version="?", tags="not a wheel")
        out.append(entry)
    return out


def pip_error(stderr: str) -> str:
    """The line of pip's stderr that says why it failed, as one line."""
    lines = [ln.strip() for ln in stderr.splitlines() if ln.strip() and "is ignored: it is neither" not in ln]
    errors = [ln for ln in lines if ln.startswith("ERROR:")]
    pick = errors[0] if errors else (lines[-1] if lines else "pip gave no message")
    return pick.removeprefix("ERROR:").strip()


def check(platforms: list[str], python_version: str, dest: Path | None = None,
          pyproject: Path = PYPROJECT, timeout_s: float = 600.0) -> dict:
    """Run the download; the result as a dict (``ok``, ``wheels``, ``forbidden``, ``error``, ...)."""
    t0 = time.monotonic()
    project = read_pyproject(pyproject).get("project", {})
    env = target_environment(python_version, platforms[0])
    reqs = core_requirements(project, env)
    forbid = forbidden_names(project)
    result = {
        "ok": False, "python_version": env["python_version"], "platforms": platforms,
        "requirements": reqs, "wheels": [], "forbidden": [], "error": None, "note": None, "seconds": None,
    }
    running = f"{sys.version_info.major}.{sys.version_info.minor}"
    if running != env["python_version"]:
        result["note"] = (f"pip ran on Python {running}: the dependencies' own markers were evaluated for "
                          f"{running}, not {env['python_version']}")
    if not reqs:
        raise CheckError(f"{pyproject} has no [project] dependencies")
    tmp = None
    if dest is None:
        tmp = tempfile.TemporaryDirectory(prefix="board-install-")
        dest = Path(tmp.name)
    dest.mkdir(parents=True, exist_ok=True)
    try:
        cmd = [sys.executable, "-m", "pip", "download", "--disable-pip-version-check", "--progress-bar", "off",
               "--only-binary=:all:", "--python-version", env["python_version"], "--dest", str(dest)]
        for p in platforms:
            cmd += ["--platform", p]
        cmd += reqs
        try:
            r = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s)
        except subprocess.TimeoutExpired:
            raise CheckError(f"pip download did not finish in {timeout_s:.0f} s") from None
        if r.returncode != 0:
            raise CheckError(f"resolution failed for Python {env['python_version']} on {', '.join(platforms)}: "
                             f"{pip_error(r.stderr)}")
        result["wheels"] = list_wheels(dest)
    finally:
        if tmp is not None:
            tmp.cleanup()
    result["forbidden"] = sorted({w["name"] for w in result["wheels"]} & forbid)
    bad_files = [w["file"] for w in result["wheels"] if w["tags"] == "not a wheel"]
    if result["forbidden"]:
        result["error"] = (f"the board's install brings what only an extra should: {', '.join(result['forbidden'])}")
    elif bad_files:
        result["error"] = f"not wheels: {', '.join(bad_files)}"
    result["ok"] = result["error"] is None
    result["seconds"] = round(time.monotonic() - t0, 1)
    return result


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="check_board_install", description=__doc__.splitlines()[0])
    ap.add_argument("--platform", action="append", default=None, metavar="TAG",
                    help=f"wheel platform tag, repeatable (default {DEFAULT_PLATFORM})")
    ap.add_argument("--python-version", default=DEFAULT_PYTHON, metavar="X.Y",
                    help=f"target CPython version (default {DEFAULT_PYTHON})")
    ap.add_argument("--dest", type=Path, default=None, metavar="DIR",
                    help="keep the wheels in DIR (default: a temporary directory, removed)")
    ap.add_argument("--pyproject", type=Path, default=PYPROJECT, help=argparse.SUPPRESS)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    platforms = args.platform or [DEFAULT_PLATFORM]
    try:
        res = check(platforms, args.python_version, args.dest, args.pyproject)
    except CheckError as exc:
        if args.json:
            print(json.dumps({"ok": False, "python_version": args.python_version, "platforms": platforms,
                              "wheels": [], "forbidden": [], "error": str(exc)}))
        print(f"check_board_install: FAIL: {exc}", file=sys.stderr)
        return 1
    if args.json:
        print(json.dumps(res, indent=1))
    if not res["ok"]:
        print(f"check_board_install: FAIL: {res['error']}", file=sys.stderr)
        return 1
    if not args.json:
        for w in res["wheels"]:
            print(f"{w['name']:<14} {w['version']:<10} {w['size_bytes'] / 1e6:7.1f} MB  {w['file']}")
        total = sum(w["size_bytes"] for w in res["wheels"]) / 1e6
        print(f"check_board_install: OK: Python {res['python_version']} on {', '.join(platforms)}: "
              f"{len(res['wheels'])} wheels, {total:.0f} MB, none of an extra ({res['seconds']} s)")
        if res["note"]:
            print(f"check_board_install: note: {res['note']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
