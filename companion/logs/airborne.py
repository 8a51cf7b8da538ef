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
           "GROUND_CONTACT", "NEAR_GROUND", "NO_HEIGHT", "STALE"]

# the rule names, as the report prints them
DISARMED = "disarmed"
LANDED = "landed (the autopilot's land detector)"
MAYBE_LANDED = "maybe landed (the land detector's transient)"
GROUND_CONTACT = "ground contact (the land detector's transient)"
NEAR_GROUND = "near the ground (take-off and landing: within min_height_m of where it stood)"
NO_HEIGHT = "no valid height above the ground"
STALE = "stale or invalid estimate (the estimator's own flags)"


def apply_rules(n: int, rules, report: LogReport | None = None) -> np.ndarray:
    """The rows no rule drops. ``rules``: (name, drop mask or None) in order;
    a None mask is a rule the log has no data for. The counts go to
    ``report.dropped`` (each row once, under its first rule)."""
    keep = np.ones(n, dtype=bool)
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
