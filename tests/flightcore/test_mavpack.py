"""flightcore.mavpack packs what pymavlink packs, byte for byte."""
from __future__ import annotations

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

import flightcore.mavpack as mavpack
from flightcore.mavpack import FrameLayouts, FramePacker, advance, can_pack, decode_frames

pytestmark = pytest.mark.board


def _random_fields(cls, rng):
    """Constructor arguments of ``cls`` with random values of each field's type
    (about one in four zero, so that payloads end in zeros to cut)."""
    out = []
    for name, typ in zip(cls.fieldnames, cls.fieldtypes):
        n = cls.array_lengths[cls.ordered_fieldnames.index(name)]
        if typ == "char":  # a string of up to n letters (zero-padded on the wire)
            out.append(bytes(int(c) for c in rng.integers(65, 91, int(rng.integers(0, n + 1)))))
            continue

        def one():
            if rng.random() < 0.25:
                return 0.0 if typ in ("float", "double") else 0
            if typ == "float":
                return float(np.float32(rng.normal(0, 100)))
            if typ == "double":
                return float(rng.normal(0, 1e6))
            bits = int(typ.strip("uint_"))  # "uint16_t" -> 16, "int8_t" -> 8
            lo, hi = (0, 2 ** bits) if typ.startswith("u") else (-2 ** (bits - 1), 2 ** (bits - 1))
            return int(lo + int(rng.random() * (hi - lo)))  # (numpy's integers stop at int64)

        out.append([one() for _ in range(n)] if n else one())
    return tuple(out)


# every message type flowsim streams (flowsim.px4.streams.fields), and the companion's setpoint
TYPES = [M.MAVLink_heartbeat_message, M.MAVLink_attitude_message, M.MAVLink_attitude_quaternion_message,
         M.MAVLink_highres_imu_message, M.MAVLink_local_position_ned_message, M.MAVLink_odometry_message,
         M.MAVLink_global_position_int_message, M.MAVLink_attitude_target_message,
         M.MAVLink_position_target_local_ned_message, M.MAVLink_altitude_message, M.MAVLink_vfr_hud_message,
         M.MAVLink_sys_status_message, M.MAVLink_extended_sys_state_message, M.MAVLink_estimator_status_message,
         M.MAVLink_system_time_message, M.MAVLink_battery_status_message, M.MAVLink_home_position_message,
         M.MAVLink_gps_raw_int_message, M.MAVLink_ping_message, M.MAVLink_mission_current_message,
         M.MAVLink_timesync_message, M.MAVLink_autopilot_version_message,
         M.MAVLink_set_position_target_local_ned_message]
# ... and with character fields: flowsim's truth (DEBUG_VECT) and a status text
CHAR_TYPES = [M.MAVLink_debug_vect_message, M.MAVLink_statustext_message, M.MAVLink_named_value_float_message]


@pytest.mark.parametrize("with_fastcrc", [True, False])
@pytest.mark.parametrize("cls", TYPES + CHAR_TYPES, ids=lambda c: c.msgname)
def test_frames_are_pymavlink_s(cls, with_fastcrc, monkeypatch):
    if not with_fastcrc:
        monkeypatch.setattr(mavpack, "_mcrf4xx", None)
    rng = np.random.default_rng(cls.id)
    ref = M.MAVLink(None, srcSystem=1, srcComponent=1)
    mine = M.MAVLink(None, srcSystem=1, srcComponent=1)
    packer = FramePacker(cls)
    for k in range(120):
        fields = _random_fields(cls, rng)
        want = cls(*fields).pack(ref)
        ref.seq = (ref.seq + 1) % 256
        got = packer.frame(mine, fields)
        advance(mine, got)
        assert got == want, (k, fields)
        assert mine.parse_buffer(got)[0].get_msgId() == cls.id
    assert mine.seq == 120 % 256 and mine.total_packets_sent == 120


def test_fields_left_off_the_end_take_the_constructor_s_defaults():
    # BATTERY_STATUS's MAVLink 2 extensions (time_remaining, charge_state, voltages_ext, ...)
    base = (0, M.MAV_BATTERY_FUNCTION_ALL, M.MAV_BATTERY_TYPE_LIPO, 2500, [4000] * 10, 1500, -1, -1, 95)
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    packer = FramePacker(M.MAVLink_battery_status_message)
    assert packer.frame(mav, base) == M.MAVLink_battery_status_message(*base).pack(mav)
    with pytest.raises(TypeError, match="needs"):
        packer.frame(mav, base[:3])


def test_a_character_field_may_be_a_str_and_signing_links_are_refused():
    mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
    packer = FramePacker(M.MAVLink_debug_vect_message)
    assert packer.frame(mav, ("RES_ENU", 7, 1.0, 2.0, 3.0)) == \
        M.MAVLink_debug_vect_message(b"RES_ENU", 7, 1.0, 2.0, 3.0).pack(mav)
    mav = M.MAVLink(None)
    assert can_pack(mav)
    mav.signing.sign_outgoing = True
    assert not can_pack(mav)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.msgname)
def test_decoded_frames_are_pymavlink_s(cls):
    # decode_frames gives the messages parse_buffer gives (fields, frame bytes, header, counters)
    rng = np.random.default_rng(cls.id + 1)
    layouts = FrameLayouts([cls])
    tx = M.MAVLink(None, srcSystem=3, srcComponent=1)
    for k in range(40):
        tx.seq = k * 7 % 256
        data = b"".join(cls(*_random_fields(cls, rng)).pack(tx) for _ in range(1 + k % 3))
        ref, mine = M.MAVLink(None), M.MAVLink(None)
        want, got = ref.parse_buffer(data), decode_frames(mine, data, layouts)
        assert got is not None and len(got) == len(want)
        for a, b in zip(got, want):
            assert type(a) is type(b) and repr(a.to_dict()) == repr(b.to_dict())
            assert (a._msgbuf, a._payload, a._crc, a._signed) == (b._msgbuf, b._payload, b._crc, b._signed)
            assert vars(a._header) == vars(b._header)
        assert (mine.total_packets_received, mine.total_bytes_received) == \
            (ref.total_packets_received, ref.total_bytes_received)
    assert decode_frames(M.MAVLink(None), data[:-1], layouts) is None  # truncated: pymavlink's to say
    assert decode_frames(M.MAVLink(None), data, FrameLayouts([])) is None  # not a type it was given
    with pytest.raises(ValueError, match="character"):
        FrameLayouts([M.MAVLink_statustext_message])
