"""Optional dependencies: imported on use, and refused in one line that names
the extra to install.

The board's install is numpy, scipy, numba and pymavlink (and tomli on
Python 3.10). Everything else is an extra of the ``prc-companion``
distribution; :func:`require` imports one of its modules or raises
:class:`MissingExtraError` saying which ``pip install`` brings it.
"""
from __future__ import annotations

import importlib
from types import ModuleType

__all__ = ["EXTRAS", "MissingExtraError", "require"]

#: importable module -> (extra of prc-companion that brings it, what it is for)
EXTRAS: dict[str, tuple[str, str]] = {
    "lbmpy": ("lbm", "the live lattice-Boltzmann solver and `python -m flowsim.lbm.derive`"),
    "pystencils": ("lbm", "the live lattice-Boltzmann solver and `python -m flowsim.lbm.derive`"),
    "sympy": ("lbm", "the live lattice-Boltzmann solver and `python -m flowsim.lbm.derive`"),
    "mavsdk": ("mavsdk", "MAVSDK-Python clients against flowsim"),
    "pyulog": ("ulog", "reading PX4 .ulg logs"),
    "matplotlib": ("plots", "plotting"),
    "torch": ("torch", "the MLP and TCN baselines (install PyTorch's CPU build first: pip install torch)"),
    "reservoirpy": ("reservoirpy", "reservoirpy's echo-state network, side by side in the benchmarks"),
    "dask": ("cluster", "trials and sweeps on a Dask cluster"),
    "distributed": ("cluster", "trials and sweeps on a Dask cluster"),
    "tqdm": ("cluster", "progress bars of the sweeps"),
}


class MissingExtraError(ImportError):
    """An optional dependency is not installed; the message names the extra."""


def install_hint(module: str) -> str:
    extra, why = EXTRAS[module.split(".")[0]]
    return f"{why} needs {module.split('.')[0]}: pip install 'prc-companion[{extra}]'"


def require(module: str) -> ModuleType:
    """``importlib.import_module(module)``, or :class:`MissingExtraError` with
    the ``pip install`` line of the extra that brings it."""
    try:
        return importlib.import_module(module)
    except ImportError as exc:
        top = module.split(".")[0]
        if top not in EXTRAS or (exc.name or "").split(".")[0] != top:
            raise  # not the optional package itself: a real error inside it
        raise MissingExtraError(f"{install_hint(module)} ({exc})") from exc
