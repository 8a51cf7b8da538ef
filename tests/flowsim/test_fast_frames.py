"""flowsim's compiled telemetry frames are pymavlink's, and their numbers the plain formulas'.

:mod:`flowsim.px4._frames` packs, at 100 Hz, the messages made of the
telemetry vector (:mod:`flowsim.px4.telemetry`); a client must not see a
byte of difference from what pymavlink would send, and the vector must hold
what :mod:`flightcore.frames` and Python's ``math`` compute from the snapshot.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from flightcore import frames
from flowsim.autopilot.params import ParamStore
from flowsim.autopilot.position_control import Setpoint
from flowsim.headless import fly_offboard
from flowsim.px4 import streams
from flowsim.px4 import telemetry as T
from flowsim.px4._frames import FrameTable, encode_frames
from flowsim.sim import Simulation


def _setpoint(t_s: float) -> Setpoint:
    k = int(round(t_s * 100))
    if k % 7 == 0:  # parts of the target not set: NaN in the message, bits in its mask
        return Setpoint(pos_enu_m=np.array([np.nan, 0.1, 0.8]), vel_enu_m_s=np.array([0.2 * math.sin(t_s), np.nan, 0.0]),
                        yaw_rad=math.nan if k % 2 else 0.3)
    return Setpoint(pos_enu_m=np.array([0.3 * math.sin(0.9 * t_s), 0.2 * math.cos(0.7 * t_s), 0.6 + 0.3 * math.sin(t_s)]),
                    vel_enu_m_s=np.zeros(3), acc_enu_m_s2=np.array([0.1, -0.2, 0.05]), yaw_rad=2.5 * math.sin(0.8 * t_s))


@pytest.fixture(scope="module")
def snapshots():
    """A seeded flight's snapshots: on the ground, the take-off, then a wide
    yaw sweep (headings through north, so the heading wraps) at speed."""
    sim = Simulation("confined", params=ParamStore(), seed=4)
    out = []
    fly_offboard(sim, _setpoint, 6.0, on_tick=lambda s, snap: out.append(snap))
    return out


def _pymavlink_frame(cls, fields, seq: int, sysid: int, compid: int) -> bytes:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.seq = seq % 256
    return cls(*fields).pack(mav)


@pytest.mark.parametrize("sysid,compid", [(1, 1), (7, 200)])
def test_compiled_frames_are_pymavlink_s_for_every_telemetry_message(snapshots, sysid, compid):
    table = streams.FRAMES
    names = list(streams.SNAPSHOT_MESSAGES)
    codes = np.array([table.code[n] for n in names], dtype=np.int64)
    out = table.out_buffer(len(names))
    ends = np.zeros(len(names) + 1, dtype=np.int64)
    home = np.array([0.3, -0.2, 0.1])
    for k, snap in enumerate(snapshots[::3]):
        seqs = np.arange(len(names), dtype=np.int64) + 250 + k  # across the wrap at 256
        tv = streams.telemetry_vector(snap, home)
        n = encode_frames(tv, codes, seqs, len(names), sysid, compid, *table.packed, out, ends)
        assert n == ends[len(names)]
        tm = streams.Telemetry(snap, home, tv)
        for j, name in enumerate(names):
            cls, fields = streams.fields(name, tm, {})
            want = _pymavlink_frame(cls, fields, int(seqs[j]), sysid, compid)
            assert out[ends[j]:ends[j + 1]].tobytes() == want, (name, snap.t_s)


def _random_value(ch: str, rng):
    if ch in "fd":
        r = rng.random()
        if r < 0.05:
            return math.nan
        if r < 0.08:
            return -math.inf if r < 0.065 else math.inf
        if r < 0.15:
            return 0.0
        return float(rng.normal() * 10.0 ** rng.integers(-6, 8)) if ch == "d" else float(rng.normal() * 1e3)
    bits = {"B": 8, "b": 8, "H": 16, "h": 16, "I": 32, "i": 32, "Q": 53, "q": 53}[ch]  # 64-bit: what float64 holds
    signed = ch in "bhiq"
    lo, hi = (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if signed else (0, (1 << bits) - 1)
    if ch in "Qq":
        lo = -(1 << 53) if signed else 0
        hi = 1 << 53
    if rng.random() < 0.2:
        return int(rng.choice([lo, hi, 0]))
    return int(lo + int(rng.random() * (hi - lo)))


# every wire type: int8 (BATTERY_STATUS), double (WHEEL_DISTANCE), int64 (TIMESYNC), uint64, extensions
@pytest.mark.parametrize("cls", [M.MAVLink_battery_status_message, M.MAVLink_wheel_distance_message,
                                 M.MAVLink_timesync_message, M.MAVLink_high_latency2_message,
                                 M.MAVLink_odometry_message, M.MAVLink_gps_raw_int_message],
                         ids=lambda c: c.msgname)
def test_the_frame_table_packs_every_wire_type_as_pymavlink(cls):
    from flowsim.px4._frames import _wire_types

    rng = np.random.default_rng(cls.id)
    types = {}
    wire = _wire_types(cls)
    i = 0
    for name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        types[name] = wire[i:i + max(n, 1)]
        i += max(n, 1)
    for k in range(60):
        fields = []
        for name, n in zip(cls.fieldnames, [cls.array_lengths[cls.ordered_fieldnames.index(f)] for f in cls.fieldnames]):
            vals = [_random_value(ch, rng) for ch in types[name]]
            fields.append(vals if n else vals[0])
        if k % 4 == 0:  # trailing zeros: MAVLink 2 cuts them, down to one byte
            fields = [[0] * len(v) if isinstance(v, list) else 0 for v in fields]
        table = FrameTable({"X": (cls, fields)}, {}, 0)
        out = table.out_buffer(1)
        ends = np.zeros(2, dtype=np.int64)
        encode_frames(table.vector(), np.zeros(1, np.int64), np.array([k]), 1, 1, 1, *table.packed, out, ends)
        assert out[:ends[1]].tobytes() == _pymavlink_frame(cls, fields, k, 1, 1), (k, fields)


def test_a_frame_table_refuses_what_it_cannot_pack():
    with pytest.raises(ValueError, match="no telemetry slot 'nope'"):
        FrameTable({"ATTITUDE": (M.MAVLink_attitude_message, ("nope",) * 7)}, T.SLOT, T.N_SLOTS)
    with pytest.raises(ValueError, match="fields needed"):
        FrameTable({"ATTITUDE": (M.MAVLink_attitude_message, ("t_ms",))}, T.SLOT, T.N_SLOTS)
    with pytest.raises(ValueError, match="is not packed here"):
        FrameTable({"STATUSTEXT": (M.MAVLink_statustext_message, (6, "hi"))}, T.SLOT, T.N_SLOTS)


def _plain(snap, home) -> dict:
    """The telemetry's numbers by the plain formulas: flightcore.frames and math."""
    pos = frames.enu_to_ned(snap.pos_enu_m - home)
    vel = frames.enu_to_ned(snap.vel_enu_m_s)
    R = frames.rot_enu_flu_to_ned_frd(frames.quat_to_rot(snap.q_enu_flu))
    roll, pitch, yaw = frames.euler_ned_frd(R)
    q = frames.rot_to_quat(R)
    qs = frames.quat_enu_flu_to_ned_frd(snap.q_sp_enu_flu)
    rates = frames.flu_to_frd(snap.omega_flu_rad_s)
    acc = frames.flu_to_frd(snap.specific_force_flu_m_s2)
    lat = T.HOME_LAT_DEG + math.degrees(pos[0] / T.EARTH_RADIUS_M)
    lon = T.HOME_LON_DEG + math.degrees(pos[1] / (T.EARTH_RADIUS_M * math.cos(math.radians(T.HOME_LAT_DEG))))
    alt = T.HOME_ALT_AMSL_M - pos[2]
    gs = math.hypot(vel[0], vel[1])
    sp = snap.setpoint
    p, v, a = (frames.enu_to_ned(sp.pos_enu_m - home), frames.enu_to_ned(sp.vel_enu_m_s),
               frames.enu_to_ned(sp.acc_enu_m_s2))
    mask = sum(bit << shift for shift, vec in ((0, p), (3, v), (6, a)) for i, bit in enumerate((1, 2, 4))
               if not math.isfinite(vec[i]))
    return {
        "t_ms": round(snap.t_s * 1000), "t_us": round(snap.t_s * 1e6), "t_ns": round(snap.t_s * 1e6) * 1000,
        "pn": pos[0], "pe": pos[1], "pd": pos[2], "vn": vel[0], "ve": vel[1], "vd": vel[2],
        "roll": roll, "pitch": pitch, "yaw": yaw, "qw": q[0], "qx": q[1], "qy": q[2], "qz": q[3],
        "qsw": qs[0], "qsx": qs[1], "qsy": qs[2], "qsz": qs[3], "p": rates[0], "q": rates[1], "r": rates[2],
        "ax": acc[0], "ay": acc[1], "az": acc[2], **dict(zip(("vbx", "vby", "vbz"), R.T @ vel)),
        "lat_e7": round(lat * 1e7), "lon_e7": round(lon * 1e7), "alt_amsl": alt, "alt_amsl_mm": round(alt * 1000),
        "rel_alt": -pos[2], "rel_alt_mm": round(-pos[2] * 1000),
        "vn_cm": round(vel[0] * 100), "ve_cm": round(vel[1] * 100), "vd_cm": round(vel[2] * 100),
        "hdg_cdeg": round(math.degrees(yaw) % 360 * 100), "hdg_deg": round(math.degrees(yaw) % 360),
        "pressure_hpa": 101325.0 * (1 - 2.25577e-5 * alt) ** 5.25588 / 100.0, "climb": -vel[2],
        "bottom_clearance": snap.pos_enu_m[2] - snap.floor_z_m, "thrust": snap.thrust_norm,
        "throttle_pct": round(100 * snap.thrust_norm), "gs": gs, "gs_cm": round(gs * 100),
        "cog_cdeg": round(math.degrees(math.atan2(vel[1], vel[0])) % 360 * 100) if gs > 0.1 else 65535,
        "sp_pn": p[0], "sp_pe": p[1], "sp_pd": p[2], "sp_vn": v[0], "sp_ve": v[1], "sp_vd": v[2],
        "sp_an": a[0], "sp_ae": a[1], "sp_ad": a[2], "sp_mask": mask,
        "sp_yaw": frames.yaw_enu_to_ned(sp.yaw_rad) if math.isfinite(sp.yaw_rad) else math.nan,
    }


# where the vector's arithmetic is not the plain formula's to the bit: the
# quaternions' norms (sums of squares here, BLAS there), the body velocity
# (sums in index order here, numpy's matmul there), the ground speed (a square
# root of the sum of squares here, math.hypot's correctly rounded one there),
# the standard atmosphere (numba's pow)
_ULPS = {"qw", "qx", "qy", "qz", "qsw", "qsx", "qsy", "qsz", "vbx", "vby", "vbz", "gs", "pressure_hpa"}


def test_the_telemetry_vector_is_the_plain_formulas(snapshots):
    home = np.array([0.3, -0.2, 0.1])
    headings = set()
    for snap in snapshots:
        tv = streams.telemetry_vector(snap, home)
        want = _plain(snap, home)
        assert set(want) == set(T.SLOT)
        for name, w in want.items():
            got = tv[T.SLOT[name]]
            if name in _ULPS:
                assert got == pytest.approx(w, rel=1e-15, abs=1e-15), (name, snap.t_s)
            elif math.isnan(w):
                assert math.isnan(got), (name, snap.t_s)
            else:
                assert got == w, (name, snap.t_s)
        headings.add(int(tv[T.SLOT["hdg_deg"]]) // 90)
    assert headings >= {0, 1, 2, 3}  # the flight's yaw went all the way round (360 rounds to 360)
