"""Emulated deep photonic reservoir computer, its ridge readout and baselines.

The shared parts live in :mod:`reservoir.dataset` (the dataset format) and
:mod:`reservoir.predictor` (the predictor interface). The deep PRC is
:class:`DeepPRC` (:mod:`reservoir.prc`, kernels in :mod:`reservoir._kernels`),
its readout :class:`Ridge`, the two together :class:`PRCPredictor`; the
baselines are in :mod:`reservoir.esn` and :mod:`reservoir.baselines`;
:func:`make_predictor` builds any of them by name.
"""
from .dataset import Dataset, DatasetError, DatasetWriter, training_pairs
from .predictor import NotFittedError, Predictor, PredictorCost
from .prc import DeepPRC, LaserParams, ReservoirStateError, db_to_field_ratio, db_to_power_ratio
from .ridge import ReadoutFileError, ReadoutMismatchError, Ridge
from .prc_predictor import PRCPredictor
from .esn import EchoStateNetwork, ESNPredictor
from .registry import PREDICTOR_NAMES, available_predictors, load_predictor, make_predictor

__all__ = [
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "training_pairs",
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
