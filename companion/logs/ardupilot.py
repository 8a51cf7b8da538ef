"""ArduPilot's thrust model and the facts about its logs the readers need.

Thrust model (ArduCopter, ``AP_MotorsMulticopter``)
---------------------------------------------------
ArduCopter's attitude controller asks the motors for a collective *thrust*
``get_throttle()`` in 0..1 of the maximum thrust, angle boost included; it
is what DataFlash's ``CTUN.ThO`` logs (``ArduCopter/Log.cpp``,
``Log_Write_Control_Tuning``: ``throttle_out = motors->get_throttle()``) and
what MAVLink's ``VFR_HUD.throttle`` sends in whole percent, truncated
(``ArduCopter/GCS_Mavlink.cpp``, ``vfr_hud_throttle()``: ``(int16_t)(
motors->get_throttle() * 100)``). The hover thrust ``MOT_THST_HOVER``
(``CTUN.ThH``) is in the same unit: with ``MOT_HOVER_LEARN`` the autopilot
low-passes ``get_throttle()`` into it while hovering
(``AP_MotorsMulticopter::update_throttle_hover``). So, as for PX4, the
thrust along body up is ``ThO / ThH`` times the weight.

The motors' outputs are that thrust through the thrust curve
(``libraries/AP_Motors/AP_Motors_Thrust_Linearization.cpp``,
``thrust_to_actuator`` and ``apply_thrust_curve_and_volt_scaling``):
``actuator = spin_min + (spin_max - spin_min) * r`` with ``r`` solving
``thrust * lift_max = (1 - expo) r + expo r^2`` (``expo = MOT_THST_EXPO``,
default 0.65; ``MOT_SPIN_MIN`` 0.15, ``MOT_SPIN_MAX`` 0.95), and
``pwm = pwm_min + (pwm_max - pwm_min) * actuator`` (``MOT_PWM_MIN/MAX``; 0
means the throttle channel's ``RC3_MIN/MAX``). :func:`thrust_from_pwm`
inverts that chain for a log that has only the outputs (``RCOU``,
``SERVO_OUTPUT_RAW``): the mean over the motors of their thrust fractions.
It takes ``lift_max = 1`` and no air-density gain, i.e. battery-voltage
compensation off (``MOT_BAT_V_MAX = 0``, the default) and air near sea-level
density; where those are on, prefer ``ThO``/``VFR_HUD.throttle``, which the
readers do when the log has them.

Events (``libraries/AP_Logger/AP_Logger.h``, ``enum class LogEvent``):
ARMED 10, DISARMED 11, LAND_COMPLETE_MAYBE 17, LAND_COMPLETE 18,
NOT_LANDED 28. Motor outputs: ``SERVOn_FUNCTION`` 33..40 are motors 1..8
(``SRV_Channel::k_motor1``...).
"""
from __future__ import annotations

import math
import re

import numpy as np

__all__ = ["THRUST_CURVE_DEFAULTS", "thrust_from_actuator", "thrust_from_pwm", "motor_channels", "pwm_range",
           "EV_ARMED", "EV_DISARMED", "EV_LAND_COMPLETE_MAYBE", "EV_LAND_COMPLETE", "EV_NOT_LANDED",
           "VFR_HUD_TRUNCATION", "version_from_text", "finite_param", "MAV_AUTOPILOT_ARDUPILOTMEGA"]

#: the thrust curve's parameters and ArduCopter's defaults
#: (AP_Motors_Thrust_Linearization.cpp: THRST_LIN_*_DEFAULT, multicopter)
THRUST_CURVE_DEFAULTS = {"MOT_THST_EXPO": 0.65, "MOT_SPIN_MIN": 0.15, "MOT_SPIN_MAX": 0.95}
EV_ARMED, EV_DISARMED = 10, 11
EV_LAND_COMPLETE_MAYBE, EV_LAND_COMPLETE, EV_NOT_LANDED = 17, 18, 28
#: VFR_HUD.throttle is get_throttle()*100 truncated: its mean is half a percent low
VFR_HUD_TRUNCATION = 0.5
MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MOTOR_FUNCTIONS = range(33, 41)  # SERVOn_FUNCTION of motors 1..8


def thrust_from_actuator(actuator, expo: float, spin_min: float, spin_max: float) -> np.ndarray:
    """Thrust fraction (0..1) of an actuator output (0..1 of the PWM range):
    the inverse of ArduPilot's ``thrust_to_actuator`` with ``lift_max = 1``."""
    r = (np.asarray(actuator, dtype=np.float64) - spin_min) / (spin_max - spin_min)
    e = max(-1.0, min(1.0, float(expo)))
    if e == 0:
        thrust = r
    else:
        thrust = (1.0 - e) * r + e * r * r
    return np.clip(thrust, 0.0, 1.0)


def pwm_range(params: dict) -> tuple[float, float, str]:
    """(pwm_min, pwm_max, where they came from): MOT_PWM_MIN/MAX, or RC3_MIN/MAX where those are 0."""
    lo, hi = params.get("MOT_PWM_MIN", 0.0), params.get("MOT_PWM_MAX", 0.0)
    if lo > 0 and hi > lo:
        return float(lo), float(hi), "MOT_PWM_MIN/MAX"
    lo, hi = params.get("RC3_MIN", 1100.0), params.get("RC3_MAX", 1900.0)
    src = "RC3_MIN/MAX" if "RC3_MIN" in params else "ArduPilot's default 1100-1900 us"
    return float(lo), float(hi), src


def motor_channels(params: dict) -> tuple[list[int], str]:
    """The output channels (1-based) that drive motors, from SERVOn_FUNCTION;
    channels 1-4 (a quad's) when the log has no SERVOn_FUNCTION."""
    ch = sorted(int(m.group(1)) for k, v in params.items()
                if (m := re.fullmatch(r"SERVO(\d+)_FUNCTION", k)) and int(v) in MOTOR_FUNCTIONS)
    if ch:
        return ch, "SERVOn_FUNCTION 33-40"
    return [1, 2, 3, 4], "channels 1-4 (no SERVOn_FUNCTION in the log: a quad assumed)"


def thrust_from_pwm(pwm: np.ndarray, params: dict) -> tuple[np.ndarray, str]:
    """Collective thrust fraction (T,) from motor PWMs (T, motors) in µs,
    through the inverted thrust curve; and the text of the model used."""
    lo, hi, src = pwm_range(params)
    cur = {k: float(params.get(k, v)) for k, v in THRUST_CURVE_DEFAULTS.items()}
    act = (np.asarray(pwm, dtype=np.float64) - lo) / (hi - lo)
    with np.errstate(invalid="ignore"):
        per_motor = thrust_from_actuator(act, cur["MOT_THST_EXPO"], cur["MOT_SPIN_MIN"], cur["MOT_SPIN_MAX"])
    model = (f"mean over the motors of the inverted thrust curve (MOT_THST_EXPO {cur['MOT_THST_EXPO']:g}, "
             f"MOT_SPIN_MIN {cur['MOT_SPIN_MIN']:g}, MOT_SPIN_MAX {cur['MOT_SPIN_MAX']:g}, PWM {lo:g}-{hi:g} us "
             f"from {src}; no voltage compensation)")
    return per_motor.mean(axis=1), model


def version_from_text(text: str) -> str | None:
    """``ArduCopter V4.5.7`` from a firmware banner (a DataFlash MSG, a STATUSTEXT)."""
    m = re.search(r"(ArduCopter|APM:Copter|ArduPlane|ArduSub|Blimp|ArduRover|APM:Rover)\s+V?(\d+\.\d+(\.\d+)?\S*)",
                  text or "")
    return f"{m.group(1)} V{m.group(2)}" if m else None


def finite_param(params: dict, name: str) -> float | None:
    v = params.get(name)
    return float(v) if v is not None and math.isfinite(float(v)) else None
