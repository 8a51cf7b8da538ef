"""Resampling a log's signals onto one time base: linear interpolation with
a gap limit, quaternion interpolation, sample-and-hold for flags and
parameters, and attitude quaternions from Euler angles (ArduPilot logs its
attitude as roll, pitch, yaw). Pure functions on arrays; times in seconds.
"""
from __future__ import annotations

import math

import numpy as np

__all__ = ["interp", "interp_quat", "hold", "unique_sorted", "uniform_grid", "gap_s", "median_rate_hz",
           "quat_ned_frd_from_euler"]


def interp(t_grid: np.ndarray, t: np.ndarray, x: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Linear interpolation onto ``t_grid``; NaN outside the samples or where
    the nearest sample is farther than ``max_gap_s``."""
    if len(t) < 2:
        return np.full(len(t_grid), np.nan)
    out = np.interp(t_grid, t, x, left=np.nan, right=np.nan)
    j = np.clip(np.searchsorted(t, t_grid), 1, len(t) - 1)
    near = np.minimum(np.abs(t_grid - t[j - 1]), np.abs(t[j] - t_grid))
    out[near > max_gap_s] = np.nan
    return out


def interp_quat(t_grid: np.ndarray, t: np.ndarray, q: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Quaternions (T, 4) interpolated componentwise in one hemisphere, renormalised."""
    q = np.array(q, dtype=np.float64)
    # one hemisphere, so that componentwise interpolation does not pass through 0
    flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    flips[flips == 0] = 1
    q[1:] *= np.cumprod(flips)[:, None]
    qi = np.column_stack([interp(t_grid, t, q[:, i], max_gap_s) for i in range(4)])
    return qi / np.linalg.norm(qi, axis=1, keepdims=True)


def hold(t_grid: np.ndarray, t: np.ndarray, x: np.ndarray, before=np.nan) -> np.ndarray:
    """The last value at or before each grid time (``before`` earlier)."""
    j = np.searchsorted(t, t_grid, side="right") - 1
    out = np.where(j >= 0, np.asarray(x, dtype=np.float64)[np.clip(j, 0, None)], before)
    return out


def unique_sorted(t: np.ndarray, *cols: np.ndarray):
    """``t`` sorted with its duplicates dropped (the first kept), and ``cols`` alike."""
    t = np.asarray(t)
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.ones(len(t), dtype=bool)
    keep[1:] = np.diff(t) > 0
    return (t[keep],) + tuple(np.asarray(c)[order][keep] for c in cols)


def uniform_grid(t0: float, t1: float, rate_hz: float) -> np.ndarray:
    dt = 1.0 / rate_hz
    return t0 + dt * np.arange(int(math.floor((t1 - t0) / dt)) + 1)


def gap_s(t: np.ndarray) -> float:
    """How far a grid time may be from a sample and still be interpolated:
    three of the signal's own steps, at least 50 ms (50 ms where it has
    no step: one sample, which :func:`interp` leaves NaN anyway)."""
    if len(t) < 2:
        return 0.05
    return max(0.05, 3.0 * float(np.median(np.diff(t))))


def median_rate_hz(t: np.ndarray) -> float:
    if len(t) < 2:
        return math.nan
    d = float(np.median(np.diff(t)))
    return 1.0 / d if d > 0 else math.nan


def quat_ned_frd_from_euler(roll_rad, pitch_rad, yaw_rad) -> np.ndarray:
    """(T, 4) quaternions (w, x, y, z) of body FRD -> world NED from the
    aerospace ZYX Euler angles (yaw, then pitch, then roll), as ArduPilot's
    ATT and MAVLink's ATTITUDE report them."""
    r, p, y = (np.asarray(a, dtype=np.float64) * 0.5 for a in (roll_rad, pitch_rad, yaw_rad))
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    return np.stack([cr * cp * cy + sr * sp * sy,
                     sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy], axis=-1)
