"""``make_predictor(name, **kw)``: every predictor by its short name.

| name | what | needs |
|---|---|---|
| ``prc`` | :class:`PRCPredictor`, DeepPRC map mode + ridge | — |
| ``prc-laser`` | :class:`PRCPredictor`, DeepPRC laser mode + ridge | — |
| ``esn`` | :class:`ESNPredictor`, 200-unit echo-state network | — |
| ``mlp`` | :class:`MLPPredictor`, memoryless 64-32-32-32 | extra ``torch`` |
| ``tcn`` | :class:`TCNPredictor`, history 10, 4 conv x 16 + 64-32-32 | extra ``torch`` |
| ``ground-effect`` | :class:`GroundEffectPredictor`, Sanchez-Cuevas | — |
| ``reservoirpy-esn`` | reservoirpy's ESN, 200 units | extra ``reservoirpy`` |

A missing optional dependency raises ImportError naming the extra to install.
"""
from __future__ import annotations

from .predictor import Predictor

__all__ = ["make_predictor", "load_predictor", "PREDICTOR_NAMES", "available_predictors"]

PREDICTOR_NAMES = ("prc", "prc-laser", "esn", "mlp", "tcn", "ground-effect", "reservoirpy-esn")


def make_predictor(name: str, **kw) -> Predictor:
    """Build the predictor called ``name`` with keywords ``kw``."""
    if name == "prc":
        from .prc_predictor import PRCPredictor

        kw.setdefault("mode", "map")
        return PRCPredictor(**kw)
    if name == "prc-laser":
        from .prc_predictor import PRCPredictor

        kw.setdefault("mode", "laser")
        return PRCPredictor(**kw)
    if name == "esn":
        from .esn import ESNPredictor

        return ESNPredictor(**kw)
    if name in ("mlp", "tcn"):
        from .baselines.torch_nets import MLPPredictor, TCNPredictor

        return (MLPPredictor if name == "mlp" else TCNPredictor)(**kw)
    if name == "ground-effect":
        from .baselines.ground_effect import GroundEffectPredictor

        return GroundEffectPredictor(**kw)
    if name == "reservoirpy-esn":
        from .baselines.reservoirpy_esn import ReservoirpyESNPredictor

        return ReservoirpyESNPredictor(**kw)
    raise ValueError(f"unknown predictor {name!r}; known: {', '.join(PREDICTOR_NAMES)}")


def available_predictors() -> list[str]:
    """Names whose dependencies are importable here."""
    import importlib.util

    out = []
    for n in PREDICTOR_NAMES:
        if n in ("mlp", "tcn") and importlib.util.find_spec("torch") is None:
            continue
        if n == "reservoirpy-esn" and importlib.util.find_spec("reservoirpy") is None:
            continue
        out.append(n)
    return out


def load_predictor(path) -> Predictor:
    """A predictor saved to ``path`` (.npz). Only the PRC predictors save today.

    Raises :class:`reservoir.ReadoutFileError` for a file that is not one.
    """
    from .prc_predictor import PRCPredictor

    return PRCPredictor.load(path)
