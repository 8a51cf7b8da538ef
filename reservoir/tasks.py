"""Benchmark tasks for reservoirs: NARMA10, linear memory capacity, Mackey–Glass.

Pure functions of seeded data: each generator returns the input series and
the target(s), the scorers take features and targets. A reservoir fed
``u[t]`` is asked for ``y[t]``.
"""
from __future__ import annotations

import numpy as np

__all__ = ["narma10", "nrmse", "delay_targets", "memory_capacity", "mackey_glass", "r2"]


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


def r2(y_true, y_pred) -> float:
    """Squared correlation of target and prediction (the memory-capacity term)."""
    c = np.corrcoef(np.asarray(y_true, dtype=np.float64), np.asarray(y_pred, dtype=np.float64))[0, 1]
    return float(c * c) if np.isfinite(c) else 0.0


def delay_targets(u, delays) -> np.ndarray:
    """(T, len(delays)) array whose column j is ``u`` delayed by ``delays[j]``
    samples (NaN where the delayed sample precedes the series)."""
    u = np.asarray(u, dtype=np.float64).reshape(-1)
    Y = np.full((len(u), len(delays)), np.nan)
    for j, k in enumerate(delays):
        k = int(k)
        if k < 0:
            raise ValueError(f"delays must be >= 0, got {k}")
        Y[k:, j] = u[: len(u) - k] if k else u
    return Y


def memory_capacity(features, u, delays=range(1, 61), train=slice(100, 2000), test=slice(2000, 3000),
                    ridge=None) -> dict:
    """Linear memory capacity (Jaeger 2002): ``MC = sum_k r^2(u(t-k), yhat_k(t))``.

    ``features`` (T, n) the reservoir's response to the i.i.d. input ``u``
    (T,); one linear readout per delay k, fitted on ``train`` rows and
    scored (squared correlation) on ``test`` rows. ``ridge``: a
    :class:`reservoir.Ridge` to copy the settings of (default ``alpha="gcv"``),
    fitted to every delay at once. Returns ``{"mc": float, "per_delay": [...]}``.
    """
    from .ridge import Ridge

    F = np.asarray(features, dtype=np.float64)
    delays = list(delays)
    Y = delay_targets(u, delays)
    tr = np.arange(len(F))[train]
    te = np.arange(len(F))[test]
    if tr.size < 2 or te.size < 2 or tr[0] < max(delays):
        raise ValueError(f"train rows must start after the largest delay ({max(delays)}) and both parts "
                         "need at least 2 rows")
    per = []
    proto = ridge if ridge is not None else Ridge(alpha="gcv")
    for j in range(len(delays)):
        rd = Ridge(alpha=proto.alpha, fit_intercept=proto.fit_intercept, alphas=proto.alphas)
        rd.fit(F[tr], Y[tr, j])
        per.append(r2(Y[te, j], rd.predict(F[te])))
    return {"mc": float(np.sum(per)), "per_delay": per}


def mackey_glass(T: int, tau: float = 17.0, beta: float = 0.2, gamma: float = 0.1, n: float = 10.0,
                 dt: float = 0.1, sample_every: float = 1.0, x0: float = 1.2, washout: int = 500,
                 seed: int | np.random.Generator | None = 0) -> np.ndarray:
    """Mackey–Glass series ``dx/dt = beta x(t-tau) / (1 + x(t-tau)^n) - gamma x``, (T,).

    RK4 with step ``dt`` (the delayed term held at grid values, tau / dt an
    integer), sampled every ``sample_every`` time units after ``washout``
    samples; the seed jitters the constant initial history (by 1e-3). tau = 17
    is the classic chaotic case.
    """
    m = tau / dt
    if abs(m - round(m)) > 1e-9 or round(m) < 1:
        raise ValueError(f"tau / dt must be a positive integer, got {m}")
    m = int(round(m))
    every = sample_every / dt
    if abs(every - round(every)) > 1e-9 or round(every) < 1:
        raise ValueError(f"sample_every / dt must be a positive integer, got {every}")
    every = int(round(every))
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    steps = (T + washout) * every
    x = np.empty(steps + m + 1)
    x[: m + 1] = x0 + 1e-3 * rng.uniform(-1.0, 1.0, m + 1)

    def f(xt, xd):
        return beta * xd / (1.0 + xd**n) - gamma * xt

    for i in range(m, m + steps):
        xd0, xd1 = x[i - m], x[i - m + 1]
        xdm = 0.5 * (xd0 + xd1)
        xi = x[i]
        k1 = f(xi, xd0)
        k2 = f(xi + 0.5 * dt * k1, xdm)
        k3 = f(xi + 0.5 * dt * k2, xdm)
        k4 = f(xi + dt * k3, xd1)
        x[i + 1] = xi + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    out = x[m + washout * every :: every][:T]
    return out.copy()
