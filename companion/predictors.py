"""The companion's predictor slot.

Any :class:`reservoir.Predictor` fits (the deep PRC, the ESN, the MLP, the
TCN, the ground-effect model: :mod:`reservoir.registry`), plus ``none``,
which predicts zero (no feedforward; the baseline flight).
:data:`PREDICTOR_NAMES` is the one list of them (the CLI's ``--predictor``,
the configuration's ``[predictor] name``). One that learns in flight is a
:class:`reservoir.predictor.OnlineLearner`. The simulator's oracle lives in
the harness (:mod:`harness.oracle`), never on the board.
"""
from __future__ import annotations

import logging

from flightcore.vehicle import P600_MASS_KG
from reservoir import registry
from reservoir.predictor import OnlineLearner, Predictor, PredictorCost

from .trajectory import V_MAX_M_S

log = logging.getLogger("companion.predictors")


class ZeroPredictor(Predictor):
    """Predicts zero: no feedforward (the baseline flight)."""

    name = "none"
    gate_feedforward = False  # nothing to gate

    def fit(self, U, y):
        return self

    def predict_one(self, u) -> float:
        return 0.0

    def reset(self) -> None:
        pass

    def cost(self) -> PredictorCost:
        return PredictorCost(0, 0, 0)


#: every predictor the companion can fly, by name: "none", then the registry's
PREDICTOR_NAMES: tuple[str, ...] = (ZeroPredictor.name,) + registry.PREDICTOR_NAMES
#: the predictors a fitted model file (.npz) is for
MODEL_FILE_PREDICTORS: tuple[str, ...] = registry.MODEL_FILE_PREDICTORS


def make_predictor(name: str, model_path: str | None = None, mass_kg: float = P600_MASS_KG) -> Predictor:
    """A predictor for the slot by name; reservoir models load from ``model_path``,
    checked fit to fly (:func:`companion.modelcheck.load_model`: a ModelError,
    a ValueError, names the file and why)."""
    if model_path is not None and name != ZeroPredictor.name:
        from .modelcheck import load_model

        return load_model(name, model_path, mass_kg)
    if name == ZeroPredictor.name:
        return ZeroPredictor()
    return registry.make_predictor(name)


def cold_start_scaling(predictor, mass_kg: float, band_m: tuple[float, float], v_max_m_s: float = V_MAX_M_S) -> bool:
    """Give a reservoir predictor that has never been fitted the input
    ranges a user knows before any flight: climb rate within +-``v_max_m_s``
    (the trajectories' limit), thrust from 0 to twice the weight
    (``mass_kg``), altitude across the trajectory's ``band_m`` above home with
    0.3 m either side. Returns False (and changes nothing) for a predictor
    without a reservoir or one whose scaling is already set (a model file,
    or a readout reloaded from the state directory)."""
    if not isinstance(predictor, OnlineLearner):
        return False
    res = getattr(predictor, "reservoir", None)
    if res is None or res.scaling_fitted or predictor.readout is not None:
        return False
    from flightcore.constants import G_M_S2

    lo, hi = band_m
    res.set_scaling([-v_max_m_s, 0.0, lo - 0.3], [v_max_m_s, 2.0 * mass_kg * G_M_S2, hi + 0.3])
    log.info("cold start: no readout; the reservoir's input ranges from the vehicle and the trajectory "
             "(climb rate +-%.1f m/s, thrust 0-%.0f N, altitude %.2f-%.2f m); the first refit fits it in flight",
             v_max_m_s, 2.0 * mass_kg * G_M_S2, lo - 0.3, hi + 0.3)
    return True
