"""What the companion identifies about its vehicle from the flight's own telemetry.

The motors' time constant. The residual target subtracts the thrust the
motors deliver (:func:`flightcore.dataset.motor_lag_step`); the paper
subtracts the command, which is ``motor_tau_s = 0``. A companion on a real
P600 does not know its motors' lag, so it identifies it: the accelerometer
measures ``m (a_z + g) = T_delivered + residual``, the residual (the flow)
changes slowly against the controller's thrust commands, so the lag is the
one whose delivered thrust leaves the least fast-varying part in
``m (a_z + g) - T_delivered``: the variance of that difference, less its
0.25 s running mean, minimised over a grid of time constants. It needs a
flight whose thrust moves (the random trajectory; a slow multisine leaves
every lag alike), and says so when the grid's minimum is not clear.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from flightcore.residual import motor_lag_step
from flightcore.constants import G_M_S2
from flightcore.vehicle import P600_MASS_KG

from .estimator import ResidualEstimator, Sample

#: time constants tried (s): 0 (the command, the paper's target) to 100 ms
TAU_GRID_S = tuple(np.round(np.arange(0.0, 0.1001, 0.0025), 4))


@dataclass(frozen=True)
class MotorLagFit:
    tau_s: float  # the identified time constant; 0 (the paper's target) when not identifiable
    identified: bool  # False: the flight did not excite the lag (the grid's minimum is not clear)
    contrast: float  # fast-varying variance at the best tau over that at tau = 0 (< 1: the lag explains some)
    samples: int
    grid_s: tuple[float, ...]
    variance_N2: tuple[float, ...]  # per grid point

    def as_dict(self) -> dict:
        return {"motor_tau_s": self.tau_s, "identified": self.identified, "contrast": self.contrast,
                "samples": self.samples}


def _lagged(thrust_cmd_N: np.ndarray, tau_s: float, dt_s: float) -> np.ndarray:
    out = np.empty(len(thrust_cmd_N))
    now = float(thrust_cmd_N[0])
    for i, c in enumerate(thrust_cmd_N):
        out[i], now = motor_lag_step(float(c), now, tau_s, dt_s)
    return out


def identify_motor_tau(thrust_up_N, az_up_m_s2, mass_kg: float, dt_s: float = 0.01, grid_s=TAU_GRID_S,
                       max_contrast: float = 0.7, min_samples: int = 1000) -> MotorLagFit:
    """The motors' first-order time constant from one flight's commanded
    world-z thrust (N) and accelerometer's world-z acceleration (m/s², gravity
    removed), rows at ``dt_s``; the longest run of finite rows is used.
    Identified when at least ``min_samples`` rows are there and the best
    lag's fast-varying variance is under ``max_contrast`` times the
    command's (tau = 0); otherwise ``tau_s = 0``, the paper's target."""
    f = np.asarray(thrust_up_N, dtype=float)
    a = np.asarray(az_up_m_s2, dtype=float)
    ok = np.isfinite(f) & np.isfinite(a)
    # the longest run of finite rows (the lag filter must not run across a hole)
    best, start = (0, 0), None
    for i, good in enumerate(np.append(ok, False)):
        if good and start is None:
            start = i
        elif not good and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    f, a = f[best[0]:best[1]], a[best[0]:best[1]]
    n = len(f)
    grid = tuple(float(t) for t in grid_s)
    if n < max(min_samples, 60):
        return MotorLagFit(0.0, False, math.nan, n, grid, tuple(math.nan for _ in grid))
    measured = mass_kg * (a + G_M_S2)
    box = np.ones(25) / 25.0
    var = []
    for tau in grid:
        d = measured - _lagged(f, tau, dt_s)
        hp = d - np.convolve(d, box, mode="same")
        var.append(float(np.var(hp[25:-25])))
    k = int(np.argmin(var))
    contrast = var[k] / var[0] if var[0] > 0 else math.nan
    identified = bool(contrast < max_contrast)
    return MotorLagFit(grid[k] if identified else 0.0, identified, contrast, n, grid, tuple(var))


#: the dataset columns a :class:`~companion.estimator.Sample` is made of, in its order
SAMPLE_COLUMNS = ("t_s", "z_up_m", "vz_up_m_s", "az_up_m_s2", "thrust_norm", "thrust_up_N", "thrust_fb_up_N")


def residual_with_lag(columns, motor_tau_s: float, mass_kg: float, method: str = "velocity") -> np.ndarray:
    """A recorded flight's residual target (row k: over [t_k, t_k+1]) again,
    with the companion's own estimator at another motor time constant:
    what the flight would have computed with it. Rows whose target is
    unknown stay NaN. Only meaningful for a flight without feedforward."""
    # the hover thrust only scales a normalised thrust; the rows carry thrust_up_N itself
    est = ResidualEstimator(mass_kg, 0.5, method, motor_tau_s=motor_tau_s)
    cols = [np.asarray(columns[c], dtype=float) for c in SAMPLE_COLUMNS]
    out = np.full(len(cols[0]), np.nan)
    for k in range(len(out)):
        v = est.update(Sample(*(float(c[k]) for c in cols)))
        if k:
            out[k - 1] = v
    return out


def identify_from_dataset(ds) -> MotorLagFit:
    """:func:`identify_motor_tau` on a recorded flight's trajectory rows
    (``tracking == 1``; all rows when the dataset has no such column)."""
    rows = np.asarray(ds["tracking"]) == 1 if "tracking" in ds.columns else slice(None)
    return identify_motor_tau(np.asarray(ds["thrust_up_N"])[rows], np.asarray(ds["az_up_m_s2"])[rows],
                              float(ds.meta.get("mass_kg", P600_MASS_KG)))
