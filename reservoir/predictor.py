"""The one interface every residual predictor shares.

The companion's predictor slot and the prediction benchmark both take any
:class:`Predictor`: the deep PRC, the echo-state network, the MLP, the TCN and
the classical ground-effect model alike. A predictor is fed one sample per
control tick, ``u = [vz_up_m_s, thrust_up_N, z_up_m]`` (the paper's
``xi_t``), and returns its estimate of the residual force (N, world ENU z)
over the interval a setpoint sent now acts on (``residual_N[k + 1]``, see
:mod:`flightcore.dataset`). A predictor that needs history keeps it itself.
"""
from __future__ import annotations

import abc
from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

import numpy as np

from flightcore.dataset import Dataset, training_pairs

if TYPE_CHECKING:  # (the readout's type; importing it here would load the kernels)
    from .ridge import Ridge


@dataclass(frozen=True)
class PredictorCost:
    """What one prediction costs and what the model holds."""

    macs_per_step: int  # multiply-accumulates per online step
    n_trainable: int  # parameters fitted by training
    history_len: int  # input samples the model is fed per step (1: current only)

    def as_dict(self) -> dict:
        return asdict(self)


class NotFittedError(RuntimeError):
    """predict_one() was called on a predictor that has not been fitted."""


def check_sample(u, n_inputs: int = 3) -> np.ndarray:
    """Validate one input sample: shape ``(n_inputs,)``, all finite."""
    a = np.asarray(u, dtype=np.float64)
    if a.shape != (n_inputs,):
        raise ValueError(f"expected one sample of shape ({n_inputs},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"input sample contains NaN or inf: {a.tolist()}")
    return a


def check_series(U, n_inputs: int = 3) -> np.ndarray:
    """Validate a sequence of samples: shape ``(T, n_inputs)``, all finite."""
    a = np.asarray(U, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != n_inputs:
        raise ValueError(f"expected a series of shape (T, {n_inputs}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        bad = np.argwhere(~np.isfinite(a))[0]
        raise ValueError(f"input series contains NaN or inf (first at row {bad[0]})")
    return a


class Predictor(abc.ABC):
    """Fit on a dataset, predict one step online, reset, report its cost."""

    #: short name used on the command line and in reports (``prc``, ``mlp``...)
    name: str = "predictor"
    #: whether a flight's skill gate (:class:`companion.feedforward.SkillGate`)
    #: may withhold this predictor's feedforward while it does worse than the
    #: target's mean: True for a learner; False for a predictor with nothing
    #: to gate (the zero predictor) or one that is the truth itself (the
    #: simulator's oracle)
    gate_feedforward: bool = True

    @abc.abstractmethod
    def fit(self, U: np.ndarray, y: np.ndarray) -> "Predictor":
        """Train on a time-ordered series.

        ``U`` has shape (T, 3), every tick in order (stateful models are
        driven through all of it); ``y`` has shape (T,), the target for each
        row, NaN where there is none (those rows are driven but not fitted).
        Returns ``self``.
        """

    @abc.abstractmethod
    def predict_one(self, u: np.ndarray) -> float:
        """Advance by one tick with sample ``u`` (shape (3,)) and predict."""

    @abc.abstractmethod
    def reset(self) -> None:
        """Forget the online state (history, reservoir state); keep the fit."""

    @abc.abstractmethod
    def cost(self) -> PredictorCost:
        """Cost of one online step and size of the trained part."""

    def fit_dataset(self, ds: Dataset, horizon: int = 1) -> "Predictor":
        U, y, valid = training_pairs(ds, horizon)
        keep = np.all(np.isfinite(U), axis=1)
        y = np.where(valid, y, np.nan)
        return self.fit(U[keep], y[keep])

    def predict_series(self, U: np.ndarray) -> np.ndarray:
        """Reset, then predict every row of ``U`` in order, as online."""
        U = check_series(U)
        self.reset()
        return np.array([self.predict_one(u) for u in U])


class OnlineLearner(Predictor):
    """A predictor whose readout learns in flight: what the in-flight refit
    (:class:`companion.refit.RefitManager`) and the daemon's readout reload
    use, and nothing more. :class:`reservoir.PRCPredictor` is one.

    Per tick, :meth:`features_one` advances the fixed part (the reservoir) and
    returns its features, :meth:`predict_features` applies the readout to
    them. Beside the flight, a statistics accumulator from :meth:`new_readout`
    (a :class:`reservoir.Ridge` stamped with this predictor's identity) is fed
    ``(features, target)`` rows and solved; :meth:`set_readout` swaps the
    solved readout in, checked, in one assignment (a prediction in another
    thread sees the old readout or the new one, never a mix). The optional
    *guard readout* (:attr:`guard_N` > 0: :meth:`set_guard`, solved at the
    heavy penalty :attr:`guard_alpha`) stands in where the readout departs
    from it by more than ``guard_N`` newtons.
    """

    #: the guard readout's threshold (N); 0: no guard
    guard_N: float = 0.0
    #: the guard readout's ridge penalty
    guard_alpha: float = 0.1
    #: ticks the guard readout stood in for the readout
    guard_hits: int = 0

    def guarded(self, p: float, r: np.ndarray) -> float:
        """``p``, a prediction made from features ``r``, or the guard
        readout's prediction where the two differ by more than
        :attr:`guard_N` (a NaN ``p`` too); counted in :attr:`guard_hits`."""
        g = self.guard
        if g is not None and self.guard_N > 0:
            pg = g.predict_one(r)
            if not abs(p - pg) <= self.guard_N:
                self.guard_hits += 1
                return pg
        return p

    @property
    @abc.abstractmethod
    def readout(self) -> "Ridge | None":
        """The readout flying (a fitted Ridge), or None before any fit."""

    @property
    @abc.abstractmethod
    def guard(self) -> "Ridge | None":
        """The guard readout, or None."""

    @abc.abstractmethod
    def features_one(self, u) -> np.ndarray:
        """Advance by one tick with sample ``u`` (shape (3,)); its features, a new array."""

    @abc.abstractmethod
    def predict_features(self, r: np.ndarray) -> float:
        """The readout (or the guard, see the class docstring) applied to features ``r`` (N)."""

    @abc.abstractmethod
    def collect_features(self, U) -> np.ndarray:
        """Reset, then the features of every row of ``U`` (T, 3), in order: (T, n_features)."""

    @abc.abstractmethod
    def new_readout(self, alpha: float | str | None = None) -> "Ridge":
        """An empty accumulator whose metadata names this predictor (None: its own penalty)."""

    @abc.abstractmethod
    def set_readout(self, ridge: "Ridge") -> None:
        """Swap in a solved readout, checked to fit this predictor (ValueError otherwise)."""

    @abc.abstractmethod
    def set_guard(self, ridge: "Ridge | None") -> None:
        """Swap in a guard readout (checked like :meth:`set_readout`), or None."""

    @abc.abstractmethod
    def clear_readout(self) -> None:
        """Back to unfitted: no readout, no guard."""
