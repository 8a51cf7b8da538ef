"""What a flight did: tracking error and residual statistics."""
from __future__ import annotations

import math

import numpy as np


def _finite(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


def tracking_metrics(cols: dict[str, np.ndarray]) -> dict:
    """Altitude tracking over the trajectory phase (``tracking == 1``)."""
    m = cols["tracking"] == 1
    if not np.any(m):
        raise ValueError("the flight has no trajectory phase to evaluate")
    e = cols["z_up_m"][m] - cols["z_ref_up_m"][m]
    e = _finite(e)
    out = {
        "samples": int(m.sum()),
        "tracking_start_t_s": float(cols["t_s"][m][0]),  # vehicle time the trajectory began
        "duration_s": float(np.nanmax(cols["t_traj_s"][m])),
        "rmse_m": float(np.sqrt(np.mean(e**2))),
        "max_abs_error_m": float(np.max(np.abs(e))),
        "mean_error_m": float(np.mean(e)),
    }
    r = _finite(cols["residual_N"][m])
    out["residual_mean_N"] = float(np.mean(r)) if r.size else math.nan
    out["residual_std_N"] = float(np.std(r)) if r.size else math.nan
    out["residual_max_abs_N"] = float(np.max(np.abs(r))) if r.size else math.nan
    if "residual_true_N" in cols:
        rt = _finite(cols["residual_true_N"][m])
        out["residual_true_std_N"] = float(np.std(rt)) if rt.size else math.nan
    ff = _finite(cols["ff_acc_up_m_s2"][m])
    out["ff_rms_m_s2"] = float(np.sqrt(np.mean(ff**2))) if ff.size else 0.0
    # one-step-ahead prediction error: prediction[k] estimates residual[k + 1]
    p = cols["prediction_N"][:-1]
    y = cols["residual_N"][1:]
    mm = m[:-1] & np.isfinite(p) & np.isfinite(y)
    if np.any(mm) and np.any(p[mm] != 0):
        err = p[mm] - y[mm]
        out["prediction_rmse_N"] = float(np.sqrt(np.mean(err**2)))
        sd = float(np.std(y[mm]))
        out["prediction_nrmse"] = out["prediction_rmse_N"] / sd if sd > 0 else math.nan
    if "residual_true_N" in cols and np.any(p != 0):
        # the same against flowsim's true residual (evaluation only): what the flow did, without the
        # target's telemetry noise
        yt = cols["residual_true_N"][1:]
        mt = m[:-1] & np.isfinite(p) & np.isfinite(yt)
        if np.any(mt):
            et = p[mt] - yt[mt]
            out["prediction_rmse_true_N"] = float(np.sqrt(np.mean(et**2)))
            sdt = float(np.std(yt[mt]))
            out["prediction_nrmse_true"] = out["prediction_rmse_true_N"] / sdt if sdt > 0 else math.nan
    return out


#: flowsim's truth columns a flight merges in (vertical, then across the flow)
TRUTH_COLUMNS = ("residual_true_N", "residual_true_x_N", "residual_true_y_N")


def merge_truth_columns(cols: dict[str, np.ndarray], truth, names=TRUTH_COLUMNS) -> None:
    """Fill each of ``names`` that flowsim's log ``truth`` (a mapping with
    ``t_s`` and those columns) has, matched on vehicle time (one index for
    all of them)."""
    present = [n for n in names if n in truth]
    if not present:
        return
    idx = {round(float(t), 3): i for i, t in enumerate(truth["t_s"])}
    rows = np.array([idx.get(round(float(t), 3), -1) for t in cols["t_s"]], dtype=np.int64)
    hit = rows >= 0
    for n in present:
        out = np.full(len(rows), np.nan)
        out[hit] = np.asarray(truth[n])[rows[hit]]
        cols[n] = out


def merge_truth(cols: dict[str, np.ndarray], truth_t_s: np.ndarray, truth_N: np.ndarray,
                column: str = "residual_true_N") -> None:
    """Fill ``column`` (default ``residual_true_N``) from flowsim's log, matched on vehicle time."""
    merge_truth_columns(cols, {"t_s": truth_t_s, column: truth_N}, (column,))
