"""When each control tick ran, and how long it took, beside the refits.

Shared by the soak and the SITL benchmark. :class:`TickClock` is an
``on_tick`` callback that writes the wall clock of every tick into one array
made (and touched) before the flight; tick ``k``'s latency is the flight's
``tick_latency_s`` entry ``k`` (telemetry parsed to setpoint sent: the
flight appends it right after ``on_tick``). :func:`latency_split` splits the
latencies into the ticks that ran while a refit was being solved in the
background (a :class:`~companion.refit.RefitEvent`'s ``wall_start`` to
``wall_end``) and the others.
"""
from __future__ import annotations

import time

import numpy as np


class TickClock:
    """``on_tick`` that records the tick's wall clock (``time.monotonic``)."""

    def __init__(self, max_ticks: int, then=None):
        self.walls = np.full(int(max_ticks), np.nan)
        self.n = 0
        self.then = then  # another on_tick to call after

    def __call__(self, flight, sample, pred, a_ff) -> None:
        if self.n < len(self.walls):
            self.walls[self.n] = time.monotonic()
        self.n += 1
        if self.then is not None:
            self.then(flight, sample, pred, a_ff)

    def ticks_wall(self) -> np.ndarray:
        return self.walls[:min(self.n, len(self.walls))]


def _stats(x: np.ndarray) -> dict:
    if not len(x):
        return {"n": 0, "median": None, "p99": None, "max": None}
    return {"n": int(len(x)), "median": float(np.median(x)), "p99": float(np.percentile(x, 99)),
            "max": float(x.max())}


def latency_split(latency_s, ticks_wall: np.ndarray, events) -> dict:
    """Latency (µs) of all ticks, of those during a refit's solve, and of the others."""
    lat = np.asarray(latency_s, dtype=float) * 1e6
    tw = ticks_wall[-len(lat):] if len(lat) else ticks_wall[:0]
    n = min(len(lat), len(tw))
    lat, tw = lat[-n:], tw[-n:]
    busy = np.zeros(n, bool)
    for ev in events:
        busy |= (tw >= ev.wall_start) & (tw <= ev.wall_end)
    return {"all": _stats(lat), "during_refit": _stats(lat[busy]), "without_refit": _stats(lat[~busy])}
