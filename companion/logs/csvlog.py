"""The companion's (or flowsim's) own dataset CSV (:mod:`flightcore.dataset`).

Its columns are already the dataset's (world ENU, SI) and its residual is
the one the companion reconstructed in flight: used as it is. With a
``phase`` column (the companion's), only the rows of the phases the refit
manager trains on are kept (SETTLING and TRACKING: in the air, on or
settling onto the trajectory), as the refit manager does in flight.
"""
from __future__ import annotations

import math
import os

import numpy as np

from flightcore.dataset import TARGET_COLUMN, Dataset, read as read_dataset
from flightcore.vehicle import P600_MASS_KG

from .base import LogReport, finish
from .signals import median_rate_hz

__all__ = ["from_csv", "TRAIN_PHASES"]

# companion dataset rows worth training on: the phases the refit manager uses
TRAIN_PHASES = ("SETTLING", "TRACKING")


def from_csv(path: str | os.PathLike, *, default_mass_kg: float = P600_MASS_KG) -> Dataset:
    """The dataset CSV's in-air training rows; ``default_mass_kg`` where its
    sidecar does not give the mass."""
    ds = read_dataset(path)
    ds.require(("vz_up_m_s", "thrust_up_N", "z_up_m", TARGET_COLUMN))
    n = len(ds)
    meta = dict(ds.meta)
    meta.update(source=str(path), kind="csv")
    meta.setdefault("mass_kg", default_mass_kg)
    report = LogReport(path=str(path), kind="csv",
                       autopilot=str(meta.get("autopilot") or ("companion" if "phase" in ds.columns else "unknown")))
    report.use("all signals", f"the dataset's columns ({TARGET_COLUMN} as recorded)")
    t = ds.columns.get("t_s")
    rate = math.nan
    if t is not None and n > 1:
        ok = np.isfinite(t)
        if ok.sum() > 1:
            report.duration_s = float(np.nanmax(t) - np.nanmin(t))
            rate = median_rate_hz(t[ok])
    keep = np.ones(n, dtype=bool)
    if "phase" in ds.columns:
        from ..flight import PHASE_CODES, Phase

        codes = [PHASE_CODES[Phase[p]] for p in TRAIN_PHASES]
        keep = np.isin(ds.columns["phase"], codes)
        report.use("airborne", f"the companion's phase column ({', '.join(TRAIN_PHASES)})")
        if (~keep).any():
            report.dropped["not in a flown phase (arming, climbing, landing...)"] = int(np.count_nonzero(~keep))
    return finish(report, ds.columns, meta, keep, rate if math.isfinite(rate) else 100.0)
