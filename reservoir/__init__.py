"""Emulated deep photonic reservoir computer, its ridge readout and baselines.

The shared parts live in :mod:`reservoir.dataset` (the dataset format) and
:mod:`reservoir.predictor` (the predictor interface).
"""
from .dataset import Dataset, DatasetError, DatasetWriter, training_pairs
from .predictor import NotFittedError, Predictor, PredictorCost

__all__ = [
    "Dataset",
    "DatasetError",
    "DatasetWriter",
    "training_pairs",
    "NotFittedError",
    "Predictor",
    "PredictorCost",
]
