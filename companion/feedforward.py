"""From a predicted residual to the acceleration feedforward PX4 adds.

``a_ff = -delta_f_hat / m`` (ENU up), clamped to a fraction of the hover
thrust and rate-limited, NaN treated as "no prediction" (zero), and ramped
to zero when the telemetry goes stale, so a bad prediction or a dead link
can never command more than the clamp, nor a step.
"""
from __future__ import annotations

import math

from reservoir.dataset import G_M_S2


class Feedforward:
    def __init__(
        self,
        mass_kg: float,
        max_fraction_of_weight: float = 0.3,
        rate_limit_m_s3: float = 100.0,
        stale_ramp_s: float = 0.1,
    ):
        if not 0 <= max_fraction_of_weight <= 1:
            raise ValueError("the feedforward clamp must be a fraction of the weight in [0, 1]")
        if rate_limit_m_s3 <= 0 or stale_ramp_s <= 0:
            raise ValueError("rate limit and stale ramp must be > 0")
        self.mass_kg = mass_kg
        self.max_acc_m_s2 = max_fraction_of_weight * G_M_S2
        self.rate_limit_m_s3 = rate_limit_m_s3
        self.stale_ramp_s = stale_ramp_s
        self.acc_up_m_s2 = 0.0
        self.clamped = 0
        self.rejected = 0

    def update(self, predicted_residual_N: float, dt_s: float, enabled: bool = True) -> float:
        """The feedforward to send now (m/s^2, ENU up)."""
        if not enabled:
            target = 0.0
        elif not math.isfinite(predicted_residual_N):
            self.rejected += 1
            target = 0.0
        else:
            target = -predicted_residual_N / self.mass_kg
            if abs(target) > self.max_acc_m_s2:
                self.clamped += 1
                target = math.copysign(self.max_acc_m_s2, target)
        step = self.rate_limit_m_s3 * max(dt_s, 0.0)
        self.acc_up_m_s2 += min(max(target - self.acc_up_m_s2, -step), step)
        return self.acc_up_m_s2

    def decay(self, dt_s: float) -> float:
        """Ramp linearly to zero: from the clamp to zero in ``stale_ramp_s``
        (stale telemetry), so any feedforward is gone within that time."""
        step = self.max_acc_m_s2 * max(dt_s, 0.0) / self.stale_ramp_s
        a = self.acc_up_m_s2
        self.acc_up_m_s2 = 0.0 if abs(a) <= step * (1 + 1e-9) else a - math.copysign(step, a)
        return self.acc_up_m_s2
