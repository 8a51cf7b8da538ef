"""Benchmark tasks for reservoirs: NARMA10 and delayed recall."""
from __future__ import annotations

import numpy as np

__all__ = ["narma10", "nrmse"]


def narma10(T: int, seed: int | np.random.Generator | None = 0, washout: int = 100):
    """NARMA10 series: input u ~ U[0, 0.5], returns (u, y), both shape (T,).

    ``y(t+1) = 0.3 y(t) + 0.05 y(t) sum_{i=0}^{9} y(t-i) + 1.5 u(t-9) u(t) + 0.1``;
    the convention here pairs input ``u[t]`` with target ``y[t]`` = y(t+1), so
    a reservoir fed u[t] predicts y[t]. ``washout`` samples are generated and
    dropped first. Regenerates on the (rare) divergent draw.
    """
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    for _ in range(10):
        n = T + washout + 10
        u = rng.uniform(0.0, 0.5, n)
        y = np.zeros(n + 1)
        for t in range(9, n):
            y[t + 1] = 0.3 * y[t] + 0.05 * y[t] * y[t - 9 : t + 1].sum() + 1.5 * u[t - 9] * u[t] + 0.1
        if np.all(np.isfinite(y)) and np.abs(y).max() < 10:
            s = slice(washout + 10, washout + 10 + T)
            return u[s].copy(), y[1:][s].copy()
    raise RuntimeError("NARMA10 diverged repeatedly")


def nrmse(y_true, y_pred) -> float:
    """RMS error divided by the standard deviation of ``y_true``."""
    y_true = np.asarray(y_true, dtype=np.float64)
    y_pred = np.asarray(y_pred, dtype=np.float64)
    return float(np.sqrt(np.mean((y_true - y_pred) ** 2)) / np.std(y_true))
