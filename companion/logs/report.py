"""The per-log lines ``companion retrain --report`` prints, from a log's
report object (:meth:`~.base.LogReport.to_json`, as ``--json`` gives it)."""
from __future__ import annotations

import math

__all__ = ["format_log_report"]


def _num(x, fmt: str) -> str:
    return "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def format_log_report(r: dict) -> list[str]:
    """Lines for one log: kind and version, duration, airborne time, rate,
    the sources per signal, the rows dropped and why, the residual's mean and
    spread (m/s²), the validation error of the fitted readout."""
    lines = [f"{r['path']}:"]
    lines.append(f"  kind: {r['kind']}, {r.get('autopilot', 'unknown')}, version {r.get('version', 'unknown')}")
    rate = r.get("rate_hz")
    lines.append(f"  duration {_num(r.get('duration_s'), '.1f')} s, airborne {_num(r.get('airborne_s'), '.1f')} s "
                 f"({r.get('rows', 0)} of {r.get('samples', 0)} samples at {_num(rate, '.0f')} Hz)")
    for sig, src in (r.get("sources") or {}).items():
        tried = (r.get("tried") or {}).get(sig)
        extra = f" (tried first: {', '.join(tried[:-1])})" if tried and len(tried) > 1 else ""
        if sig == "hover thrust" and r.get("hover_thrust_norm") is not None:
            src = f"{src} = {r['hover_thrust_norm']:.4f}"
        lines.append(f"  {sig}: {src}{extra}")
    for sig, tried in (r.get("tried") or {}).items():
        if sig not in (r.get("sources") or {}):
            lines.append(f"  {sig}: none of {', '.join(tried)}")
    dropped = r.get("dropped") or {}
    if dropped:
        lines.append("  dropped: " + "; ".join(f"{k}: {v}" for k, v in dropped.items()))
    if r.get("refused"):
        lines.append(f"  refused: {r['refused']}")
        return lines + [f"  note: {n}" for n in r.get("notes") or []]
    lines.append(f"  residual: {_num(r.get('residual_mean_m_s2'), '+.3f')} ± {_num(r.get('residual_std_m_s2'), '.3f')}"
                 f" m/s² (mean ± standard deviation; {r.get('residual_method', '')}, mass {_num(r.get('mass_kg'), 'g')} kg)")
    v = r.get("validation")
    if v:
        if v.get("n_validate", 0) >= 2:
            lines.append(f"  validation: NRMSE {_num(v.get('nrmse'), '.3f')}, RMSE {_num(v.get('rmse_N'), '.3f')} N "
                         f"({_num(v.get('rmse_m_s2'), '.3f')} m/s²) on {v['n_validate']} rows")
        else:
            lines.append(f"  validation: none of its rows is in the validation part (the last third of all rows; "
                         f"--split per-log validates every log); "
                         f"fit RMSE {_num(v.get('rmse_train_N'), '.3f')} N on {v.get('n_train', 0)} rows")
    lines += [f"  note: {n}" for n in r.get("notes") or []]
    return lines
