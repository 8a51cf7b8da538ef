"""Load a fitted model file and check it is fit to fly, with one-line errors.

``companion run --model``, ``companion daemon`` (``[predictor] model_path``)
and ``companion retrain`` (on the model it wrote) go through here::

    from companion.modelcheck import ModelError, load_model, validate_model
    pred = load_model("prc", "model.npz", mass_kg=3.3)   # ModelError: "cannot load model model.npz: why"

A file is refused when it cannot be read as the predictor's format (a
truncated file, random bytes, a zip that is not an .npz, missing keys, a
pickle inside: NumPy is never allowed to unpickle), when its readout (or its
guard readout) has a weight that is not finite, or when, driven through its
own reservoir with inputs inside the input scaling it was fitted with (its
stored statistics of the training inputs: the middle of the range, then
slow sweeps across the middle half of it), a readout predicts a residual
larger than the vehicle's weight (``mass_kg * g``), which no flow it could
have been fitted on produces.
"""
from __future__ import annotations

import math

import numpy as np

from flightcore.constants import G_M_S2
from flightcore.vehicle import P600_MASS_KG

__all__ = ["ModelError", "load_model", "validate_model", "G_M_S2"]

CHECK_STEPS = 400  # reservoir steps driven for the range check (a few ms)


class ModelError(ValueError):
    """A model file that cannot be flown; the message is one line naming the file and why."""


def _why(exc: BaseException, path: str) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    for prefix in (f"{path}: ", f"{path} "):
        if text.startswith(prefix):
            text = text[len(prefix):]
    return text


def load_model(name: str, path, mass_kg: float = P600_MASS_KG):
    """The predictor ``name`` loaded from ``path`` and validated; ModelError otherwise.

    Model files are PRC predictors (``prc``, ``prc-laser``: what ``companion
    retrain`` and the in-flight refit write)."""
    from reservoir import registry

    path = str(path)
    if name not in registry.MODEL_FILE_PREDICTORS:
        raise ModelError(f"cannot load model {path}: model files are for --predictor "
                         f"{' or '.join(registry.MODEL_FILE_PREDICTORS)}, not {name!r}")
    try:
        pred = registry.load_predictor(path)
    except Exception as exc:  # whatever a hostile file makes NumPy or zipfile raise
        raise ModelError(f"cannot load model {path}: {_why(exc, path)}") from None
    validate_model(pred, mass_kg, path)
    return pred


def target_lag_mismatch(pred, motor_tau_s: float, tol_s: float = 5e-4) -> str | None:
    """What is wrong, in one sentence, when ``pred``'s readout was fitted
    (``companion retrain --motor-tau``, which records it) to a residual
    target with another motor lag than the companion computes in flight
    (``[vehicle] motor_tau_s``): the in-flight refits would then fit the
    flight's target on top of a readout fitted to another. None when they
    agree or the model does not say."""
    readout = getattr(pred, "readout", None)
    meta = getattr(readout, "meta", None) or {}
    tau = meta.get("target_motor_tau_s")
    if not isinstance(tau, (int, float)) or not math.isfinite(tau) or abs(tau - motor_tau_s) <= tol_s:
        return None
    return (f"the model was fitted to the residual with a motor lag of {tau * 1e3:.1f} ms, the companion computes "
            f"it with {motor_tau_s * 1e3:.1f} ms ([vehicle] motor_tau_s): set motor_tau_s = {tau:.4f} or retrain "
            f"with --motor-tau {motor_tau_s:.4f}")


def _check_inputs(pred) -> np.ndarray:
    """Inputs (CHECK_STEPS, n_inputs) inside the model's input scaling: the
    middle of the range, then slow sines over the middle half of it."""
    sc = pred.reservoir.input_scaling
    lo, hi = np.asarray(sc["lo"], dtype=float), np.asarray(sc["hi"], dtype=float)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    k = np.arange(CHECK_STEPS)[:, None]
    n_in = len(lo)
    phase = np.arange(n_in)[None, :] * 2.1
    sweep = np.where(k < CHECK_STEPS // 2, 0.0, 0.5 * np.sin(2 * np.pi * k / 150.0 + phase))
    return mid + half * sweep


def validate_model(pred, mass_kg: float = P600_MASS_KG, source: str = "model") -> None:
    """Raise ModelError unless ``pred``'s readouts are finite and predict less
    than the vehicle's weight on inputs inside their own input scaling."""
    from reservoir.predictor import OnlineLearner

    if not isinstance(pred, OnlineLearner):
        return  # no readout to check
    readouts = [("readout", pred.readout), ("guard readout", pred.guard)]
    readouts = [(n, r) for n, r in readouts if r is not None and getattr(r, "coef_", None) is not None]
    for what, r in readouts:
        if not (np.all(np.isfinite(r.coef_)) and np.all(np.isfinite(r.intercept_))):
            raise ModelError(f"cannot load model {source}: its {what}'s weights are not all finite")
    if not readouts:
        return
    weight = mass_kg * G_M_S2
    try:
        with np.errstate(all="ignore"):
            R = pred.collect_features(_check_inputs(pred))
            washout = int(getattr(pred, "washout", 20))
            R = R[washout:]
            worst = []
            for what, r in readouts:
                y = np.asarray(r.predict(R), dtype=float).reshape(-1)
                worst.append((what, float(np.max(np.abs(y))) if np.all(np.isfinite(y)) else math.inf))
    except Exception as exc:
        raise ModelError(f"cannot load model {source}: its reservoir cannot be driven ({_why(exc, source)})") from None
    finally:
        try:
            pred.reset()
        except Exception:
            pass
    for what, peak in worst:
        if not peak <= weight:
            raise ModelError(
                f"cannot load model {source}: its {what} predicts residuals up to {peak:.3g} N on inputs inside "
                f"its own training range, more than the vehicle's weight ({weight:.1f} N for {mass_kg:g} kg)")
