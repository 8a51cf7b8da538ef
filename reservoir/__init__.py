"""reservoir: the learners, and only the learners.

The emulated deep photonic reservoir computer, its ridge readout, and the
baselines it is measured against, behind one predictor interface
(:mod:`reservoir.predictor`). It reads datasets through :mod:`flightcore`
and knows nothing of the simulator or the companion. The deep PRC is
:class:`DeepPRC` (:mod:`reservoir.prc`, kernels in :mod:`reservoir._kernels`),
its readout :class:`Ridge`, the two together :class:`PRCPredictor`; the
baselines are in :mod:`reservoir.esn` and :mod:`reservoir.baselines`;
:func:`make_predictor` builds any of them by name.
"""
from .predictor import NotFittedError, Predictor, PredictorCost
from .prc import DeepPRC, LaserParams, ReservoirStateError, db_to_field_ratio, db_to_power_ratio
from .ridge import ReadoutFileError, ReadoutMismatchError, Ridge
from .prc_predictor import PRCPredictor
from .esn import EchoStateNetwork, ESNPredictor
from .registry import PREDICTOR_NAMES, available_predictors, load_predictor, make_predictor

__all__ = [
    "NotFittedError",
    "Predictor",
    "PredictorCost",
    "DeepPRC",
    "LaserParams",
    "ReservoirStateError",
    "db_to_field_ratio",
    "db_to_power_ratio",
    "Ridge",
    "ReadoutFileError",
    "ReadoutMismatchError",
    "PRCPredictor",
    "EchoStateNetwork",
    "ESNPredictor",
    "make_predictor",
    "load_predictor",
    "PREDICTOR_NAMES",
    "available_predictors",
]
