"""A directory of finished LBM runs, so that a long derivation resumes.

A derivation on settled flow, or on a finer lattice, is hours of LBM runs.
:class:`RunCache` keeps each finished run as one ``.npz`` (its arrays, plus
the settings that made it, as JSON) named by a hash of those settings and of
the LBM code (:func:`code_fingerprint`). A rerun with the same settings and
the same code reads the runs it finds instead of flying them again; a run
made by other code or with other settings is never reused, because its name
differs. Files are written whole or not at all (a temporary file, then
``os.replace``), so a derivation killed mid-run leaves no half file; one that
cannot be read (truncated by hand, a full disk) is reported and run again.
"""
from __future__ import annotations

import ast
import hashlib
import json
import os
from importlib import metadata
from pathlib import Path
from typing import Callable

import numpy as np

_PKG = Path(__file__).resolve().parent.parent  # the flowsim package
#: the sources whose behaviour a hover run depends on
_SOURCES = ("lbm/*.py", "scenes.py", "vehicle/params.py", "aero/base.py")
#: the code generators and array libraries that turn those sources into kernels
_LIBRARIES = ("lbmpy", "pystencils", "numba", "numpy")


def _code_of(source: str) -> str:
    """The syntax tree of a module without its docstrings: what it does, not
    how it is described (comments are not in the tree either)."""
    tree = ast.parse(source)
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = node.body
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant) \
                    and isinstance(body[0].value.value, str):
                node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree)


def code_fingerprint() -> str:
    """sha256 over the LBM's code (its sources' syntax trees, docstrings
    left out) and the versions of the libraries that generate and run its
    kernels: a change to either makes a new cache key; a changed docstring
    or comment does not."""
    h = hashlib.sha256()
    for pattern in _SOURCES:
        for path in sorted(_PKG.glob(pattern)):
            h.update(path.relative_to(_PKG).as_posix().encode())
            h.update(_code_of(path.read_text(encoding="utf-8")).encode())
    for lib in _LIBRARIES:
        try:
            version = metadata.version(lib)
        except metadata.PackageNotFoundError:
            version = "absent"
        h.update(f"{lib}={version}".encode())
    return h.hexdigest()


class RunCache:
    """Finished runs under ``directory``, keyed by their settings (a JSON-able
    dict) and :func:`code_fingerprint`.

    ``warn`` receives a line for every file that is there but cannot be used.
    ``hits`` and ``misses`` count lookups, for the provenance."""

    def __init__(self, directory: str | Path, warn: Callable[[str], None] = print):
        self.dir = Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.warn = warn
        self.fingerprint = code_fingerprint()
        self.hits = 0
        self.misses = 0

    def _key(self, settings: dict) -> str:
        return json.dumps({"settings": settings, "code": self.fingerprint}, sort_keys=True)

    def path(self, settings: dict) -> Path:
        return self.dir / (hashlib.sha256(self._key(settings).encode()).hexdigest()[:24] + ".npz")

    def get(self, settings: dict) -> dict[str, np.ndarray] | None:
        """The arrays stored for ``settings``, or None (not there, or unreadable)."""
        p = self.path(settings)
        if not p.exists():
            self.misses += 1
            return None
        try:
            with np.load(p, allow_pickle=False) as f:
                if str(f["_key"]) != self._key(settings):
                    raise ValueError("its settings are not the ones asked for")
                out = {k: f[k] for k in f.files if k != "_key"}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is run again
            self.warn(f"cached run {p} cannot be used ({type(exc).__name__}: {exc}); running it again")
            self.misses += 1
            return None
        self.hits += 1
        return out

    def put(self, settings: dict, arrays: dict[str, np.ndarray]) -> Path:
        """Store ``arrays`` for ``settings``, whole or not at all."""
        p = self.path(settings)
        tmp = p.with_name(p.name + f".{os.getpid()}.tmp.npz")
        np.savez(tmp, _key=np.array(self._key(settings)), **arrays)
        os.replace(tmp, p)
        return p
