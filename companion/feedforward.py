"""From a predicted residual to the acceleration feedforward PX4 adds.

``a_ff = -delta_f_hat / m`` (ENU up), clamped to a fraction of the hover
thrust and rate-limited, NaN treated as "no prediction" (zero), and ramped
to zero when the telemetry goes stale, so a bad prediction or a dead link
can never command more than the clamp, nor a step.
"""
from __future__ import annotations

import math

from flightcore.constants import G_M_S2

#: default clamp of the feedforward force, as a fraction of the vehicle's weight
MAX_FRACTION_OF_WEIGHT = 0.3
#: default rate limit (jerk) of the feedforward acceleration (m/s^3)
RATE_LIMIT_M_S3 = 100.0
#: telemetry older than this (s) is stale, and the feedforward then ramps from
#: the clamp to zero over as long: gone 90 ms after the last telemetry (and at
#: most one 10 ms control period later), within the 100 ms the hostile-input
#: goal sets (issue 33); 4 missed 100 Hz ticks before the ramp starts
STALE_RAMP_S = 0.045
#: time constant of the skill gate's gain (s): chosen on validation flights,
#: 0.05-0.2 s within about a point of each other, 0.5 s and longer worse
#: (SkillGate); the longer end, for a real accelerometer's noise
GAIN_TAU_S = 0.2
#: predictions the skill gate scores before it may first open (s): chosen on
#: validation flights with the fade-out below (SkillGate; CHANGELOG 2026-12-24, night)
GATE_WARM_UP_S = 5.0
#: once the skill gate shuts, the feedforward fades out with this time constant
#: (s; 0: at the rate limit): chosen with the warm-up on validation flights
GATE_FADE_OUT_S = 1.0
#: time constant (s) of the low-pass the skill gate scores through (SkillGate;
#: 0: none): chosen on validation flights, 0.1 and 0.2 s tied and 0.5 s worse
#: (CHANGELOG 2026-12-25, day)
GATE_LOWPASS_TAU_S = 0.1
#: time constant (s) of the prediction's slow mean that the flight takes out
#: of what it flies (:attr:`SkillGate.pred_mean_N`; 0: fly the whole
#: prediction): chosen on validation flights (CHANGELOG 2026-12-24, evening)
HIGHPASS_TAU_S = 60.0


class Feedforward:
    def __init__(
        self,
        mass_kg: float,
        max_fraction_of_weight: float = MAX_FRACTION_OF_WEIGHT,
        rate_limit_m_s3: float = RATE_LIMIT_M_S3,
        stale_ramp_s: float = STALE_RAMP_S,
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

    def fade(self, dt_s: float, tau_s: float) -> float:
        """Towards zero exponentially, time constant ``tau_s`` (the skill gate
        shutting: PX4's integrator, settled against the feedforward, follows
        it down instead of taking a step); ``tau_s = 0``: at the rate limit.
        It only shrinks what flies (within the clamp already): a wrong
        feedforward is at e^-1 of itself after ``tau_s``."""
        if tau_s <= 0:
            return self.update(0.0, dt_s, enabled=False)
        self.acc_up_m_s2 -= self.acc_up_m_s2 * min(max(dt_s, 0.0) / tau_s, 1.0)
        return self.acc_up_m_s2

    def decay(self, dt_s: float) -> float:
        """Ramp linearly to zero: from the clamp to zero in ``stale_ramp_s``
        (stale telemetry), so any feedforward is gone within that time."""
        step = self.max_acc_m_s2 * max(dt_s, 0.0) / self.stale_ramp_s
        a = self.acc_up_m_s2
        self.acc_up_m_s2 = 0.0 if abs(a) <= step * (1 + 1e-9) else a - math.copysign(step, a)
        return self.acc_up_m_s2


class SkillGate:
    """Feed forward only while the prediction beats the target's own mean.

    Each tick, once the residual a prediction was made for is known (two
    ticks later), the gate folds the squared prediction error and the
    target's squared deviation from its mean on this flight (both about
    their running means, exponential averages over ``mean_tau_s``) into
    exponential averages over ``tau_s``. While the error's average exceeds the
    deviation's, the prediction is doing worse on the flight it is in than
    predicting nothing new would, and :attr:`open` is False: the flight
    sends no feedforward (the prediction is still scored, so the gate opens
    again when the readout, refitted or not, recovers). It opens only once
    it has scored ``warm_up_s`` of predictions (:data:`GATE_WARM_UP_S`): a
    readout earns the feedforward on the flight it is in. (Open from the
    start, it
    let a cold start's first readout, validated on 0.6 s, fly 10 s of
    feedforward that made the altitude error worse than none: -18.7 % over
    that flight, seed 2.)

    Replayed on two recorded confined-scene flights (multisine and random,
    60 s), a readout with a held-out NRMSE of 0.23 against the true residual
    had the gate open on every tick after the warm-up; one predicting the
    mirror image of the residual, on none.

    While open, the prediction flown is scaled by :attr:`gain`, the least
    squares gain of the recent targets on their predictions (through zero,
    exponential averages over ``gain_tau_s``), clipped to [0, 1]: where the
    readout has been over-predicting for the last few tenths of a second
    (a flow it extrapolates into) less of it goes out, never more than it
    predicts. ``gain_tau_s = 0``: the gain is 1. On validation flights
    (confined multisine, seeds 10-13, 60 s), a cold start's altitude RMSE
    fell by -8.7 / 64.9 / 51.1 / 48.7 % with the gain at 0.2 s against
    -16.0 / 55.4 / 41.7 / 46.2 % without; a trained readout's by 66.8 /
    67.1 / 67.2 % against 64.2 / 63.4 / 62.6 % (seeds 10-12); the ground
    and duct scenes gained 11-25 and 6-25 points. A constant 0.8 instead
    lost 9-16 points trained: the gain helps because it follows the
    flight, not by shrinking (CHANGELOG, 2026-12-24, late).

    The warm-up was 10 s. With the gain guarding the feedforward 5 s is
    enough, once the flight fades the feedforward out when the gate shuts
    (:meth:`Feedforward.fade`, :data:`GATE_FADE_OUT_S`) instead of stepping
    it to zero against PX4's settled integrator: on validation flights
    (seeds 10-13 cold, 10-12 trained, 60 s) a confined cold start's seed 10
    went from -8.7 % to 60.8 %, and no flight lost more than 0.4 points. 5 s
    without the fade-out lost 21 points on one duct flight (the gate shut at
    6.9 s, and the step cost more than the readout had won). A hysteresis
    (open above a skill of 0.1-0.3) and a fade-in (0.5-2 s) both lost
    (CHANGELOG, 2026-12-24, night).

    The error is scored about its own running mean: a constant bias is what
    PX4's integrators absorb, and what the feedforward can add or spoil is
    the variation (a readout that predicts noise where the residual is the
    sensors' noise still shuts the gate: its variance is the error). The
    gate also keeps :attr:`pred_mean_N`, the prediction's slow mean (from zero,
    an exponential average over ``highpass_tau_s``), which the flight takes
    out of what it flies: the first minute flies the mean, as when the
    vehicle climbs into a flow that PX4 has not yet absorbed, and after that
    the feedforward carries what changes. On validation flights (24: cold,
    trained and refit-only, seeds 10-13) the two together raised 20 and
    lowered 3 (mean +2.1 points; the worst, -9.1, a refit-only flight);
    removing the mean from the first tick (its plain average) lost 14
    points on one flight where the start needed it; centring alone was
    within noise (7 up, 6 down) (CHANGELOG, 2026-12-24, evening).

    Both are scored after a first-order low-pass (``lowpass_tau_s``,
    :data:`GATE_LOWPASS_TAU_S`, 0.1 s). While the vehicle hovers at the
    trajectory's start the flow barely changes and the two are within 1 %
    of each other (the accelerometer's white noise, in both alike, makes
    most of each), so which is larger was the call of the readout's own
    jitter, which moves no vehicle: on a validation flight the gate stayed
    shut for the first 8.2 s of the trajectory and the flight cut its
    error by 73.2 % where the two other seeds cut it by 84.5-84.8 %. What
    moves the vehicle is the slow part. With the low-pass that flight cut
    84.3 %; on 24 validation flights (trained, cold, scene changes) the
    mean went 64.0 -> 64.6 %, the cold starts and a duct scene change lost
    up to 2.3 points. Held out, the default's worst flights rose by 2-10
    points and its medians held, while the frozen and refit-only readouts,
    which the broadband gate protected more, lost about a point on average
    (CHANGELOG, 2026-12-25, day).
    """

    def __init__(self, tau_s: float = 10.0, mean_tau_s: float = 60.0, warm_up_s: float = GATE_WARM_UP_S,
                 dt_s: float = 0.01, gain_tau_s: float = GAIN_TAU_S, highpass_tau_s: float = HIGHPASS_TAU_S,
                 lowpass_tau_s: float = GATE_LOWPASS_TAU_S):
        if not (tau_s > 0 and mean_tau_s > 0 and warm_up_s >= 0 and dt_s > 0 and gain_tau_s >= 0
                and highpass_tau_s >= 0 and lowpass_tau_s >= 0):
            raise ValueError(f"skill gate: tau_s, mean_tau_s and dt_s must be > 0, warm_up_s, gain_tau_s, "
                             f"highpass_tau_s and lowpass_tau_s >= 0; got {tau_s}, {mean_tau_s}, {warm_up_s}, {dt_s}, "
                             f"{gain_tau_s}, {highpass_tau_s}, {lowpass_tau_s}")
        self.k = dt_s / tau_s
        self.k_mean = dt_s / mean_tau_s
        self.k_gain = dt_s / gain_tau_s if gain_tau_s > 0 else 0.0
        self.k_highpass = min(dt_s / highpass_tau_s, 1.0) if highpass_tau_s > 0 else 0.0
        # the error and the deviation are scored after this low-pass (1: unfiltered)
        self.k_lowpass = -math.expm1(-dt_s / lowpass_tau_s) if lowpass_tau_s > 0 else 1.0
        self.n_warm = int(round(warm_up_s / dt_s))
        self.reset()

    def reset(self) -> None:
        self.n = 0
        self.mean_N = math.nan
        self.err2 = 0.0  # mean squared prediction error (N^2)
        self.dev2 = 0.0  # mean squared deviation of the target from its running mean (N^2)
        self.open = False
        self.closed_ticks = 0  # scored ticks on which the gate was shut
        self.tp = 0.0  # mean of target x prediction (N^2), over gain_tau_s
        self.pp = 0.0  # mean squared prediction (N^2), over gain_tau_s
        self.gain = 1.0 if self.k_gain == 0.0 else 0.0
        self.err_mean_N = 0.0  # running mean of the prediction error (N), over mean_tau_s
        self.err_lp_N = 0.0  # the error about its mean, low-passed over lowpass_tau_s (N)
        self.dev_lp_N = 0.0  # the target about its mean, low-passed the same way (N)
        self.pred_mean_N = 0.0  # the prediction's slow mean (N), from zero, over highpass_tau_s

    def update(self, target_N: float, prediction_N: float) -> bool:
        """Score ``prediction_N`` against ``target_N``, the residual it
        predicted; returns :attr:`open`. Unknown values change nothing."""
        if not (math.isfinite(target_N) and math.isfinite(prediction_N)):
            return self.open
        self.n += 1
        if self.n == 1:
            self.mean_N = target_N
        k = max(self.k, 1.0 / self.n)  # plain means until the time constants' samples are in
        k_mean = max(self.k_mean, 1.0 / self.n)
        self.mean_N += k_mean * (target_N - self.mean_N)
        err_N = target_N - prediction_N
        self.err_mean_N += k_mean * (err_N - self.err_mean_N)
        e, d = err_N - self.err_mean_N, target_N - self.mean_N
        kl = self.k_lowpass
        if kl < 1.0:  # (unfiltered: e and d themselves, not e' + (e - e'), which may round differently)
            e = self.err_lp_N = self.err_lp_N + kl * (e - self.err_lp_N)
            d = self.dev_lp_N = self.dev_lp_N + kl * (d - self.dev_lp_N)
        self.err2 += k * (e ** 2 - self.err2)
        self.pred_mean_N += self.k_highpass * (prediction_N - self.pred_mean_N)
        self.dev2 += k * (d ** 2 - self.dev2)
        if self.k_gain:
            kg = max(self.k_gain, 1.0 / self.n)
            self.tp += kg * (target_N * prediction_N - self.tp)
            self.pp += kg * (prediction_N * prediction_N - self.pp)
            self.gain = min(max(self.tp / self.pp, 0.0), 1.0) if self.pp > 0.0 else 0.0
        self.open = self.n >= self.n_warm and self.err2 < self.dev2
        if not self.open:
            self.closed_ticks += 1
        return self.open

    @property
    def skill(self) -> float:
        """1 - error / deviation (mean squares): > 0 beats the mean, NaN before any sample."""
        return 1.0 - self.err2 / self.dev2 if self.n and self.dev2 > 0 else math.nan
