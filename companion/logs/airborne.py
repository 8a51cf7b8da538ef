"""Only the airborne part of a log: rows dropped by named rules, counted.

A reader builds, per row of its grid, one mask per rule that it can apply
from what the log carries (disarmed, the land detector's flag, too close to
the ground, a stale estimate) and :func:`apply_rules` keeps the rows no rule
drops, counting each dropped row once, under the first rule that drops it.
The ground's reaction force is what the near-ground rule keeps out: the
autopilots clear their ``landed`` flag as the motors spin up on the ground
and set it again seconds after touchdown, and a vehicle sitting on its legs
with the motors at idle has a residual of nearly its weight.

:func:`ground_level` is the altitude (or distance to ground) the vehicle
stood at: the median over the rows its log says it was landed, else (no such
row) the 5th percentile of the whole log, the same rule for every log kind.
"""
from __future__ import annotations

import math

import numpy as np

from .base import LogReport, NeverAirborne

__all__ = ["apply_rules", "ground_level", "refuse_never_airborne", "DISARMED", "LANDED", "MAYBE_LANDED",
           "GROUND_CONTACT", "NEAR_GROUND", "NO_HEIGHT", "STALE", "ESTIMATE_INVALID", "ESTIMATE_STALE",
           "VERT_VEL", "VERT_POS", "number", "flag_word", "status_rules"]

# the rule names, as the report prints them
DISARMED = "disarmed"
LANDED = "landed (the autopilot's land detector)"
MAYBE_LANDED = "maybe landed (the land detector's transient)"
GROUND_CONTACT = "ground contact (the land detector's transient)"
NEAR_GROUND = "near the ground (take-off and landing: within min_height_m of where it stood)"
NO_HEIGHT = "no valid height above the ground"
STALE = "stale or invalid estimate (the estimator's own flags)"
# ArduPilot's DataFlash EKF status and the MAVLink status messages (:func:`status_rules`)
ESTIMATE_INVALID = "estimate not valid: EKF solution status lacks vertical velocity/position"
ESTIMATE_STALE = "estimate stale: no EKF solution status within three of its own steps (at least 50 ms)"

# The two bits of an EKF status word that the vertical model needs. ArduPilot's
# nav_filter_status (libraries/AP_NavEKF/AP_Nav_Common.h: bit 2 vert_vel, bit 5
# vert_pos), which XKF4.SS / NKF4.SS log and EKF_STATUS_REPORT.flags sends, and
# MAVLink's EKF_STATUS_FLAGS (EKF_VELOCITY_VERT 4, EKF_POS_VERT_ABS 32) and
# ESTIMATOR_STATUS_FLAGS (ESTIMATOR_VELOCITY_VERT 4, ESTIMATOR_POS_VERT_ABS 32)
# put them at the same places.
VERT_VEL = 1 << 2
VERT_POS = 1 << 5


def apply_rules(n: int, rules, report: LogReport | None = None, keep: np.ndarray | None = None) -> np.ndarray:
    """The rows no rule drops. ``rules``: (name, drop mask or None) in order;
    a None mask is a rule the log has no data for. The counts go to
    ``report.dropped`` (each row once, under its first rule). ``keep``: the
    rows still in (those an earlier call kept), all when None."""
    keep = np.ones(n, dtype=bool) if keep is None else np.array(keep, dtype=bool)
    for name, drop in rules:
        if drop is None:
            continue
        d = keep & np.asarray(drop, dtype=bool)
        k = int(np.count_nonzero(d))
        if k and report is not None:
            report.dropped[name] = report.dropped.get(name, 0) + k
        keep &= ~d
    return keep


def ground_level(height: np.ndarray, landed: np.ndarray | None) -> float:
    """The median height over the landed rows, else the 5th percentile."""
    if landed is not None:
        g = height[landed & np.isfinite(height)]
        if len(g):
            return float(np.median(g))
    ok = np.isfinite(height)
    return float(np.percentile(height[ok], 5)) if ok.any() else math.nan


def refuse_never_airborne(report: LogReport, what: str, n: int, rate_hz: float) -> None:
    """Raise :class:`NeverAirborne` naming the rules that dropped every row
    and the sources the log was read from."""
    why = "; ".join(f"{k}: {v}" for k, v in report.dropped.items()) or "no rule kept a row"
    found = ", ".join(f"{k} from {v}" for k, v in report.sources.items())
    report.samples = n
    report.rate_hz = float(rate_hz)
    report.refused = "never airborne"
    raise NeverAirborne(f"{what}: never airborne: none of its {n} samples ({n / rate_hz:.1f} s) is in the air "
                        f"({why}); read: {found}", report)


def number(value) -> float:
    """A field's value as a float, NaN where it is none (text, None, a NaN)."""
    try:
        v = float(value)
    except (TypeError, ValueError, OverflowError):
        return math.nan
    return v if math.isfinite(v) else math.nan


def flag_word(value) -> float:
    """A status word (or a core index) as a float: NaN where it is no whole
    number in [0, 2**32) (a corrupt field, a NaN, text)."""
    v = number(value)
    return v if 0 <= v < 2.0 ** 32 and v == math.floor(v) else math.nan


def status_rules(grid: np.ndarray, t_s, words, min_bound_s: float = 0.05):
    """The estimate rules' drop masks per grid row from an EKF status:
    (``ESTIMATE_STALE`` mask, ``ESTIMATE_INVALID`` mask, the staleness bound s).

    ``t_s``, ``words``: the status messages' times and flag words (NaN where
    unreadable: such a status counts as lacking the bits). Each row takes the
    latest status at or before it; it is stale where there is none yet, or
    where that one is older than three of the status's own median steps, at
    least ``min_bound_s`` (the freshness every interpolated signal of a log
    gets, :func:`.signals.gap_s`: a status that stopped while the rows go on
    says nothing about them). Invalid where the status held lacks
    ``VERT_VEL`` or ``VERT_POS``. A single message: held to the end (no
    step to bound it by; the bound is inf)."""
    t = np.asarray(t_s, dtype=np.float64)
    w = np.asarray(words, dtype=np.float64)
    ok = np.isfinite(t)
    t, w = t[ok], w[ok]
    order = np.argsort(t, kind="stable")
    t, w = t[order], w[order]
    if len(t) > 1:  # of equal times the last one written
        last = np.ones(len(t), dtype=bool)
        last[:-1] = np.diff(t) > 0
        t, w = t[last], w[last]
    n = len(grid)
    if not len(t):
        return np.ones(n, dtype=bool), np.zeros(n, dtype=bool), math.nan
    bound = max(min_bound_s, 3.0 * float(np.median(np.diff(t)))) if len(t) > 1 else math.inf
    j = np.searchsorted(t, grid, side="right") - 1
    have = j >= 0
    jj = np.clip(j, 0, None)
    stale = ~have | (grid - t[jj] > bound)
    good = np.isfinite(w)
    bits = np.where(good, w, 0.0).astype(np.int64)
    valid = good & ((bits & VERT_VEL) != 0) & ((bits & VERT_POS) != 0)
    invalid = have & ~valid[jj]
    return stale, invalid, bound
