"""``make_predictor(name, **kw)``: every predictor by its short name, listed once.

| name | what | needs |
|---|---|---|
| ``prc`` | :class:`PRCPredictor`, DeepPRC map mode + ridge | — |
| ``prc-laser`` | :class:`PRCPredictor`, DeepPRC laser mode + ridge | — |
| ``esn`` | :class:`ESNPredictor`, 200-unit echo-state network | — |
| ``mlp`` | :class:`MLPPredictor`, memoryless 64-32-32-32 | extra ``torch`` |
| ``tcn`` | :class:`TCNPredictor`, history 10, 4 conv x 16 + 64-32-32 | extra ``torch`` |
| ``ground-effect`` | :class:`GroundEffectPredictor`, Sanchez-Cuevas | — |
| ``reservoirpy-esn`` | reservoirpy's ESN, 200 units | extra ``reservoirpy`` |

:data:`REGISTRY` is that table; every list of predictor names in the
project (the companion's ``--predictor`` choices and ``[predictor] name``,
the benchmarks) is read from it. A missing optional dependency raises
ImportError naming the extra to install.
"""
from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, field

from .predictor import Predictor

__all__ = ["make_predictor", "load_predictor", "PREDICTOR_NAMES", "MODEL_FILE_PREDICTORS", "REGISTRY",
           "PredictorSpec", "available_predictors"]


@dataclass(frozen=True)
class PredictorSpec:
    """One predictor of the registry: where its class is, the keywords its
    name implies, the optional package it needs, and whether model files
    (``.npz``, :func:`load_predictor`) load as it."""

    name: str
    module: str  # relative to this package
    cls: str
    defaults: dict = field(default_factory=dict)  # keywords the name sets (the caller's win)
    needs: str | None = None  # importable module of an extra (None: the core install)
    model_files: bool = False

    def available(self) -> bool:
        """Whether what it needs is importable here."""
        return self.needs is None or importlib.util.find_spec(self.needs) is not None


REGISTRY: dict[str, PredictorSpec] = {s.name: s for s in (
    PredictorSpec("prc", ".prc_predictor", "PRCPredictor", {"mode": "map"}, model_files=True),
    PredictorSpec("prc-laser", ".prc_predictor", "PRCPredictor", {"mode": "laser"}, model_files=True),
    PredictorSpec("esn", ".esn", "ESNPredictor"),
    PredictorSpec("mlp", ".baselines.torch_nets", "MLPPredictor", needs="torch"),
    PredictorSpec("tcn", ".baselines.torch_nets", "TCNPredictor", needs="torch"),
    PredictorSpec("ground-effect", ".baselines.ground_effect", "GroundEffectPredictor"),
    PredictorSpec("reservoirpy-esn", ".baselines.reservoirpy_esn", "ReservoirpyESNPredictor", needs="reservoirpy"),
)}

#: every predictor's name, in the table's order
PREDICTOR_NAMES = tuple(REGISTRY)
#: the predictors a saved model file (.npz) loads as
MODEL_FILE_PREDICTORS = tuple(n for n, s in REGISTRY.items() if s.model_files)


def make_predictor(name: str, **kw) -> Predictor:
    """Build the predictor called ``name`` with keywords ``kw``."""
    spec = REGISTRY.get(name)
    if spec is None:
        raise ValueError(f"unknown predictor {name!r}; known: {', '.join(PREDICTOR_NAMES)}")
    cls = getattr(importlib.import_module(spec.module, __package__), spec.cls)
    return cls(**{**spec.defaults, **kw})


def available_predictors() -> list[str]:
    """Names whose dependencies are importable here."""
    return [n for n, s in REGISTRY.items() if s.available()]


def load_predictor(path) -> Predictor:
    """A predictor saved to ``path`` (.npz). Only the PRC predictors
    (:data:`MODEL_FILE_PREDICTORS`) save today.

    Raises :class:`reservoir.ReadoutFileError` for a file that is not one.
    """
    from .prc_predictor import PRCPredictor

    return PRCPredictor.load(path)
