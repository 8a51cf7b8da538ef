"""A fixed-size ring of floats: a long-running measurement that does not grow.

The flight keeps every tick's latency (telemetry parsed to setpoint sent) for
an hour at 100 Hz. As a deque of Python floats that grew the daemon's memory
by about 11.5 MB in its first hour; here it is one float64 array, written in
full when it is made (so its pages are resident from the start, not counted
as growth later), overwritten oldest first once full.
"""
from __future__ import annotations

import numpy as np


class FloatRing:
    """The last ``capacity`` floats appended, oldest first from :meth:`values`."""

    def __init__(self, capacity: int):
        if capacity < 1:
            raise ValueError(f"ring capacity must be >= 1, got {capacity}")
        self._buf = np.full(int(capacity), np.nan)
        self._n = 0  # appended in all

    def append(self, x: float) -> None:
        self._buf[self._n % len(self._buf)] = x
        self._n += 1

    def __len__(self) -> int:
        return min(self._n, len(self._buf))

    @property
    def capacity(self) -> int:
        return len(self._buf)

    def values(self) -> np.ndarray:
        """A copy, oldest first."""
        cap = len(self._buf)
        if self._n <= cap:
            return self._buf[:self._n].copy()
        i = self._n % cap
        return np.concatenate([self._buf[i:], self._buf[:i]])

    def __array__(self, dtype=None, copy=None):
        v = self.values()
        return v if dtype is None else v.astype(dtype)
