"""An echo-state network of the deep PRC's size (200 units), in NumPy + Numba.

``x(n) = (1 - leak) x(n-1) + leak tanh(W x(n-1) + W_in u_s(n) + b)`` with a
sparse random recurrent matrix W (spectral radius ``sr``), dense input
weights and inputs scaled per channel to [-1, 1] (fitted ranges, as the
PRC). Inputs ``u = [vz_up_m_s, thrust_up_N, z_up_m]`` (world ENU, SI).
"""
from __future__ import annotations

import numpy as np

from . import _kernels as K
from .predictor import NotFittedError, Predictor, PredictorCost, check_series
from .ridge import Ridge, fit_after_washout

__all__ = ["EchoStateNetwork", "ESNPredictor"]


class EchoStateNetwork:
    """Leaky-tanh reservoir with a CSR recurrent matrix stepped by a Numba kernel.

    Defaults (spectral radius 0.9, leak 1, input scaling 0.2, 10 % connectivity)
    were picked on NARMA10 from a small grid (sr 0.9/1.1, leak 0.3/1, input
    scaling 0.2/1); the same values are used for reservoirpy's ESN.
    """

    def __init__(self, units: int = 200, n_inputs: int = 3, sr: float = 0.9, leak: float = 1.0,
                 input_scaling: float = 0.2, connectivity: float = 0.1, bias_scaling: float = 0.1,
                 seed: int | np.random.Generator | None = 0) -> None:
        if units < 1 or n_inputs < 1:
            raise ValueError("units and n_inputs must be positive")
        if not (0 < leak <= 1) or not (0 < connectivity <= 1):
            raise ValueError("leak and connectivity must be in (0, 1]")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        self.units = int(units)
        self.n_inputs = int(n_inputs)
        self.leak = float(leak)
        self.params = dict(units=units, n_inputs=n_inputs, sr=sr, leak=leak, input_scaling=input_scaling,
                           connectivity=connectivity, bias_scaling=bias_scaling)
        W = rng.normal(size=(units, units)) * (rng.random((units, units)) < connectivity)
        rho = np.max(np.abs(np.linalg.eigvals(W))) if units > 1 else abs(W[0, 0])
        if rho > 0:
            W *= sr / rho
        self.W = W
        self.indptr = np.zeros(units + 1, dtype=np.int64)
        nz = [np.nonzero(W[i])[0] for i in range(units)]
        self.indptr[1:] = np.cumsum([len(z) for z in nz])
        self.indices = np.concatenate(nz).astype(np.int64) if self.indptr[-1] else np.zeros(0, np.int64)
        self.data = np.concatenate([W[i, z] for i, z in enumerate(nz)]) if self.indptr[-1] else np.zeros(0)
        self.win = np.ascontiguousarray(rng.uniform(-input_scaling, input_scaling, size=(units, n_inputs)))
        self.bias = rng.uniform(-bias_scaling, bias_scaling, size=units)
        self._lo = np.full(n_inputs, -1.0)
        self._inv_half = np.ones(n_inputs)
        self.scaling_fitted = False
        self._x = np.zeros(units)
        self._pre = np.empty(units)

    @property
    def n_features(self) -> int:
        return self.units

    def fit_scaling(self, U, margin: float = 0.05) -> "EchoStateNetwork":
        U = check_series(U, self.n_inputs)
        lo, hi = U.min(axis=0), U.max(axis=0)
        span = np.where(hi - lo > 1e-12, hi - lo, 2.0)
        lo = np.where(hi - lo > 1e-12, lo - margin * span, lo - 1.0)
        self._lo = lo
        self._inv_half = 2.0 / ((1 + 2 * margin) * span)
        self.scaling_fitted = True
        return self

    def reset(self) -> None:
        self._x[:] = 0.0

    def step(self, u) -> np.ndarray:
        if type(u) is not np.ndarray or u.dtype != np.float64:
            u = np.asarray(u, dtype=np.float64)
        if u.shape != (self.n_inputs,):
            raise ValueError(f"expected one sample of shape ({self.n_inputs},), got {u.shape}")
        out = np.empty(self.units)
        if K.esn_step(u, self._lo, self._inv_half, self.win, self.bias, self.indptr, self.indices,
                      self.data, self.leak, self._x, self._pre, out):
            raise ValueError(f"input sample contains NaN or inf: {u.tolist()}")
        return out

    def run(self, U) -> np.ndarray:
        U = np.ascontiguousarray(check_series(U, self.n_inputs))
        out = np.empty((len(U), self.units))
        K.esn_run(U, self._lo, self._inv_half, self.win, self.bias, self.indptr, self.indices,
                  self.data, self.leak, self._x, self._pre, out)
        return out

    def get_state(self) -> dict:
        return {"x": self._x.copy()}

    def set_state(self, state: dict) -> None:
        x = np.asarray(state["x"], dtype=np.float64)
        if x.shape != self._x.shape:
            raise ValueError(f"state has shape {x.shape}, expected {self._x.shape}")
        self._x[:] = x


class ESNPredictor(Predictor):
    """Echo-state network (200 units by default) + ridge readout; name "esn"."""

    name = "esn"

    def __init__(self, units: int = 200, alpha: float | str = 1e-4, washout: int = 20, **esn_kw) -> None:
        self.esn = EchoStateNetwork(units=units, **esn_kw)
        self.alpha = alpha
        self.washout = int(washout)
        self.readout: Ridge | None = None

    def fit(self, U, y) -> "ESNPredictor":
        U = check_series(U, self.esn.n_inputs)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if not self.esn.scaling_fitted:
            self.esn.fit_scaling(U)
        self.esn.reset()
        R = self.esn.run(U)
        self.readout = fit_after_washout(Ridge(alpha=self.alpha), R, y, self.washout)
        return self

    def predict_one(self, u) -> float:
        if self.readout is None:
            raise NotFittedError("ESN predictor has not been fitted")
        return self.readout.predict_one(self.esn.step(u))

    def reset(self) -> None:
        self.esn.reset()

    def cost(self) -> PredictorCost:
        e = self.esn
        macs = len(e.data) + e.units * e.n_inputs + e.units
        return PredictorCost(macs_per_step=int(macs), n_trainable=e.units + 1, history_len=1)
