"""reservoirpy's echo-state network, the field's reference, as a predictor (optional extra).

Same size as the deep PRC (200 units) and the same input scaling to [-1, 1]
as :class:`reservoir.esn.ESNPredictor`; reservoirpy's own Reservoir node for
the states and our :class:`reservoir.Ridge` for the readout (so that the
comparison is of the reservoirs). ``pip install 'prc-companion[reservoirpy]'``.
"""
from __future__ import annotations

import numpy as np

from flightcore.extras import install_hint, require

from ..predictor import NotFittedError, Predictor, PredictorCost, check_series
from ..ridge import Ridge, fit_after_washout

__all__ = ["ReservoirpyESNPredictor", "require_reservoirpy", "make_reservoirpy_reservoir"]

#: the one line a missing reservoirpy is refused with (the ``reservoirpy`` extra)
RPY_HINT = install_hint("reservoirpy")


def require_reservoirpy():
    """reservoirpy (with its nodes), or :class:`flightcore.extras.MissingExtraError`
    (an ImportError) naming the ``reservoirpy`` extra."""
    reservoirpy = require("reservoirpy")
    require("reservoirpy.nodes")
    return reservoirpy


def make_reservoirpy_reservoir(units=200, n_inputs=3, sr=0.9, lr=1.0, input_scaling=0.2, seed=0):
    require_reservoirpy()
    from reservoirpy.nodes import Reservoir

    res = Reservoir(units=units, sr=sr, lr=lr, input_scaling=input_scaling, seed=seed)
    res.initialize(np.zeros((1, n_inputs)))
    return res


class ReservoirpyESNPredictor(Predictor):
    """reservoirpy Reservoir (200 units) + ridge readout; name "reservoirpy-esn"."""

    name = "reservoirpy-esn"

    def __init__(self, units: int = 200, sr: float = 0.9, lr: float = 1.0, input_scaling: float = 0.2,
                 alpha: float | str = 1e-4, washout: int = 20, seed: int = 0) -> None:
        self.kw = dict(units=units, sr=sr, lr=lr, input_scaling=input_scaling, seed=seed)
        self.res = make_reservoirpy_reservoir(**self.kw)
        self._init_state = {k: np.copy(v) for k, v in self.res.state.items()}
        self.alpha = alpha
        self.washout = washout
        self.readout: Ridge | None = None
        self.lo = np.full(3, -1.0)
        self.inv_half = np.ones(3)

    def _scale(self, U):
        return (np.asarray(U, dtype=np.float64) - self.lo) * self.inv_half - 1.0

    def fit(self, U, y) -> "ReservoirpyESNPredictor":
        U = check_series(U)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        lo, hi = U.min(axis=0), U.max(axis=0)
        span = np.where(hi - lo > 1e-12, hi - lo, 2.0)
        self.lo = np.where(hi - lo > 1e-12, lo - 0.05 * span, lo - 1.0)
        self.inv_half = 2.0 / (1.1 * span)
        self.reset()
        R = self.res.run(self._scale(U))
        self.readout = fit_after_washout(Ridge(alpha=self.alpha), R, y, self.washout)
        return self

    def predict_one(self, u) -> float:
        if self.readout is None:
            raise NotFittedError("reservoirpy ESN predictor has not been fitted")
        u = np.asarray(u, dtype=np.float64)
        if u.shape != (3,) or not np.all(np.isfinite(u)):
            raise ValueError(f"expected one finite sample of shape (3,), got {u!r}")
        return self.readout.predict_one(self.res.step(self._scale(u)))

    def reset(self) -> None:
        self.res.state = {k: np.copy(v) for k, v in self._init_state.items()}

    def cost(self) -> PredictorCost:
        units = self.kw["units"]
        return PredictorCost(macs_per_step=int(0.1 * units * units + 3 * units + units),
                             n_trainable=units + 1, history_len=1)
