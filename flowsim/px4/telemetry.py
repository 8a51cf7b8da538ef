"""The NED quantities PX4's telemetry streams report, from one snapshot, in one compiled call.

Every message :mod:`flowsim.px4.streams` builds from the vehicle's state alone
(attitude, IMU, position, odometry, targets, altitude, GNSS, ...) takes its
fields from one vector, ``tv``, computed here once a tick by
:func:`telemetry_into`: positions and velocities in local NED, the FRD
attitude, its quaternion and Euler angles, the WGS84 fix, and the integer
fields PX4 rounds (millimetres, centimetres per second, centidegrees) already
rounded as Python's ``round`` rounds (half to even). :data:`SLOTS` names the
vector's entries; an integer slot holds an integral float (exact below 2**53:
a boot time in nanoseconds for 104 days).

The compiled publish path (:mod:`flowsim.px4._frames`) packs frames straight
from ``tv``; the Python path (:func:`flowsim.px4.streams.fields`, for links
that sign, the held clock's republish and messages requested once) reads the
same numbers through :class:`flowsim.px4.streams.Telemetry`, so both send
the same bytes. ``tests/flowsim/test_fast_frames.py`` checks ``tv`` against
the plain formulas (:mod:`flightcore.frames` and Python's ``math``).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from .._kernels import ned_frd_attitude

# PX4 SITL's default home (Zurich), as in its iris world.
HOME_LAT_DEG = 47.397742
HOME_LON_DEG = 8.545594
HOME_ALT_AMSL_M = 488.0
EARTH_RADIUS_M = 6371000.0

# CPython's math.degrees and math.radians: x * (180/pi) and x * (pi/180), constants rounded once
_RAD_TO_DEG = 180.0 / math.pi
_DEG_TO_RAD = math.pi / 180.0
_COS_HOME_LAT = math.cos(HOME_LAT_DEG * _DEG_TO_RAD)

# the vector's entries, in order; "int" ones hold integral values
SLOTS = (
    ("t_ms", "int"), ("t_us", "int"), ("t_ns", "int"),
    ("pn", "m"), ("pe", "m"), ("pd", "m"),  # position from home, NED
    ("vn", "m/s"), ("ve", "m/s"), ("vd", "m/s"),
    ("roll", "rad"), ("pitch", "rad"), ("yaw", "rad"),  # aerospace ZYX, NED/FRD
    ("qw", ""), ("qx", ""), ("qy", ""), ("qz", ""),  # attitude, FRD -> NED
    ("qsw", ""), ("qsx", ""), ("qsy", ""), ("qsz", ""),  # attitude setpoint, FRD -> NED
    ("p", "rad/s"), ("q", "rad/s"), ("r", "rad/s"),  # body rates, FRD
    ("ax", "m/s2"), ("ay", "m/s2"), ("az", "m/s2"),  # specific force, FRD
    ("vbx", "m/s"), ("vby", "m/s"), ("vbz", "m/s"),  # velocity in the body frame, FRD
    ("lat_e7", "int"), ("lon_e7", "int"), ("alt_amsl", "m"), ("alt_amsl_mm", "int"),
    ("rel_alt", "m"), ("rel_alt_mm", "int"),
    ("vn_cm", "int"), ("ve_cm", "int"), ("vd_cm", "int"), ("hdg_cdeg", "int"), ("hdg_deg", "int"),
    ("pressure_hpa", "hPa"), ("climb", "m/s"), ("bottom_clearance", "m"),
    ("thrust", ""), ("throttle_pct", "int"),
    ("gs", "m/s"), ("gs_cm", "int"), ("cog_cdeg", "int"),
    # the position target, NED from home (NaN: not set), and its ignore-mask
    ("sp_pn", "m"), ("sp_pe", "m"), ("sp_pd", "m"),
    ("sp_vn", "m/s"), ("sp_ve", "m/s"), ("sp_vd", "m/s"),
    ("sp_an", "m/s2"), ("sp_ae", "m/s2"), ("sp_ad", "m/s2"),
    ("sp_yaw", "rad"), ("sp_mask", "int"),
)
SLOT = {name: i for i, (name, _) in enumerate(SLOTS)}
INT_SLOTS = frozenset(name for name, unit in SLOTS if unit == "int")
N_SLOTS = len(SLOTS)
# the kernel's indices into the vector (numba takes module-level integers as constants)
_T_MS, _T_US, _T_NS, _PN = SLOT["t_ms"], SLOT["t_us"], SLOT["t_ns"], SLOT["pn"]
_PE, _PD, _VN, _VE = SLOT["pe"], SLOT["pd"], SLOT["vn"], SLOT["ve"]
_VD, _ROLL, _PITCH, _YAW = SLOT["vd"], SLOT["roll"], SLOT["pitch"], SLOT["yaw"]
_QW, _QX, _QY, _QZ = SLOT["qw"], SLOT["qx"], SLOT["qy"], SLOT["qz"]
_QSW, _QSX, _QSY, _QSZ = SLOT["qsw"], SLOT["qsx"], SLOT["qsy"], SLOT["qsz"]
_P, _Q, _R, _AX = SLOT["p"], SLOT["q"], SLOT["r"], SLOT["ax"]
_AY, _AZ, _VBX, _LAT_E7 = SLOT["ay"], SLOT["az"], SLOT["vbx"], SLOT["lat_e7"]
_LON_E7, _ALT_AMSL, _ALT_AMSL_MM, _REL_ALT = SLOT["lon_e7"], SLOT["alt_amsl"], SLOT["alt_amsl_mm"], SLOT["rel_alt"]
_REL_ALT_MM, _VN_CM, _VE_CM, _VD_CM = SLOT["rel_alt_mm"], SLOT["vn_cm"], SLOT["ve_cm"], SLOT["vd_cm"]
_HDG_CDEG, _HDG_DEG, _PRESSURE_HPA, _CLIMB = SLOT["hdg_cdeg"], SLOT["hdg_deg"], SLOT["pressure_hpa"], SLOT["climb"]
_BOTTOM_CLEARANCE, _THRUST, _THROTTLE_PCT, _GS = SLOT["bottom_clearance"], SLOT["thrust"], SLOT["throttle_pct"], SLOT["gs"]
_GS_CM, _COG_CDEG, _SP_PN, _SP_VN = SLOT["gs_cm"], SLOT["cog_cdeg"], SLOT["sp_pn"], SLOT["sp_vn"]
_SP_AN, _SP_YAW, _SP_MASK = SLOT["sp_an"], SLOT["sp_yaw"], SLOT["sp_mask"]


@nb.njit(cache=True)
def geodetic_from_ned(n_m, e_m, d_m):
    """Flat-earth local NED from home -> (latitude deg, longitude deg, altitude AMSL m)."""
    lat = HOME_LAT_DEG + (n_m / EARTH_RADIUS_M) * _RAD_TO_DEG
    lon = HOME_LON_DEG + (e_m / (EARTH_RADIUS_M * _COS_HOME_LAT)) * _RAD_TO_DEG
    return lat, lon, HOME_ALT_AMSL_M - d_m


@nb.njit(cache=True)
def telemetry_into(tv, t_s, pos_enu_m, vel_enu_m_s, q_enu_flu, q_sp_enu_flu, omega_flu_rad_s,
                   specific_force_flu_m_s2, thrust_norm, floor_z_m, home_enu_m,
                   sp_pos_enu_m, sp_vel_enu_m_s, sp_acc_enu_m_s2, sp_yaw_rad):
    """Fill ``tv[:N_SLOTS]`` from one snapshot (world ENU, body FLU; float64 arrays)."""
    tv[_T_MS] = round(t_s * 1000.0)
    t_us = round(t_s * 1e6)
    tv[_T_US] = t_us
    tv[_T_NS] = t_us * 1000
    # flightcore.frames.enu_to_ned(pos - home), enu_to_ned(vel)
    pn = pos_enu_m[1] - home_enu_m[1]
    pe = pos_enu_m[0] - home_enu_m[0]
    pd = -(pos_enu_m[2] - home_enu_m[2])
    vn, ve, vd = vel_enu_m_s[1], vel_enu_m_s[0], -vel_enu_m_s[2]
    tv[_PN], tv[_PE], tv[_PD] = pn, pe, pd
    tv[_VN], tv[_VE], tv[_VD] = vn, ve, vd
    R = np.empty((3, 3))
    qn = np.empty(4)
    eul = np.empty(3)
    qs = np.empty(4)
    ned_frd_attitude(q_enu_flu, q_sp_enu_flu, R, qn, eul, qs)
    tv[_ROLL], tv[_PITCH], tv[_YAW] = eul[0], eul[1], eul[2]
    tv[_QW], tv[_QX], tv[_QY], tv[_QZ] = qn[0], qn[1], qn[2], qn[3]
    tv[_QSW], tv[_QSX], tv[_QSY], tv[_QSZ] = qs[0], qs[1], qs[2], qs[3]
    # flightcore.frames.flu_to_frd
    tv[_P], tv[_Q], tv[_R] = omega_flu_rad_s[0], -omega_flu_rad_s[1], -omega_flu_rad_s[2]
    tv[_AX], tv[_AY], tv[_AZ] = specific_force_flu_m_s2[0], -specific_force_flu_m_s2[1], -specific_force_flu_m_s2[2]
    # R_ned_frd.T @ v_ned, the sums in index order
    for i in range(3):
        tv[_VBX + i] = R[0, i] * vn + R[1, i] * ve + R[2, i] * vd
    lat, lon, alt = geodetic_from_ned(pn, pe, pd)
    tv[_LAT_E7] = round(lat * 1e7)
    tv[_LON_E7] = round(lon * 1e7)
    tv[_ALT_AMSL] = alt
    tv[_ALT_AMSL_MM] = round(alt * 1000)
    tv[_REL_ALT] = -pd
    tv[_REL_ALT_MM] = round(-pd * 1000)
    tv[_VN_CM], tv[_VE_CM], tv[_VD_CM] = round(vn * 100), round(ve * 100), round(vd * 100)
    yaw_deg = eul[2] * _RAD_TO_DEG
    tv[_HDG_CDEG] = round(yaw_deg % 360 * 100)
    tv[_HDG_DEG] = round(yaw_deg % 360)
    tv[_PRESSURE_HPA] = 101325.0 * (1 - 2.25577e-5 * alt) ** 5.25588 / 100.0  # the standard atmosphere
    tv[_CLIMB] = -vd
    tv[_BOTTOM_CLEARANCE] = pos_enu_m[2] - floor_z_m
    tv[_THRUST] = thrust_norm
    tv[_THROTTLE_PCT] = round(100 * thrust_norm)
    gs = math.sqrt(vn * vn + ve * ve)
    tv[_GS] = gs
    tv[_GS_CM] = round(gs * 100)
    # course over ground; PX4 SITL's receiver reports 65535 (unknown) below 0.1 m/s
    tv[_COG_CDEG] = round(math.atan2(ve, vn) * _RAD_TO_DEG % 360 * 100) if gs > 0.1 else 65535
    mask = 0
    for i in range(3):
        j = (1, 0, 2)[i]  # flightcore.frames.enu_to_ned: north <- y, east <- x, down <- -z
        p = sp_pos_enu_m[j] - home_enu_m[j]
        v = sp_vel_enu_m_s[j]
        a = sp_acc_enu_m_s2[j]
        if i == 2:
            p, v, a = -p, -v, -a
        tv[_SP_PN + i] = p
        tv[_SP_VN + i] = v
        tv[_SP_AN + i] = a
        bit = 1 << i
        if not math.isfinite(p):
            mask |= bit
        if not math.isfinite(v):
            mask |= bit << 3
        if not math.isfinite(a):
            mask |= bit << 6
    tv[_SP_MASK] = mask
    # flightcore.frames.yaw_enu_to_ned
    tv[_SP_YAW] = math.pi / 2 - sp_yaw_rad if math.isfinite(sp_yaw_rad) else math.nan
