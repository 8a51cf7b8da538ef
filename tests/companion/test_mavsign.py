"""flightcore.mavsign: the MAVLink 2 signature check both links install, on real frames."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from flightcore import mavsign

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _signer(key: bytes, timestamp: int, link_id: int = 0, sysid: int = 1, compid: int = 1):
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.signing.secret_key = key
    mav.signing.sign_outgoing = True
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    return mav


def _frame(mav) -> bytes:
    return bytes(M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(mav))


def _receiver(key: bytes, max_streams=mavsign.MAX_SIGNING_STREAMS):
    mav = M.MAVLink(None)
    mav.signing.secret_key = key
    mav.signing.timestamp = 0
    mavsign.install(mav, max_streams)
    return mav


def test_the_pure_pieces_read_a_signed_frame():
    buf = _frame(_signer(KEY, 123456789, link_id=7, sysid=5, compid=9))
    assert mavsign.signature_valid(KEY, buf) and not mavsign.signature_valid(OTHER, buf)
    assert not mavsign.signature_valid(KEY, buf[:10])
    assert mavsign.frame_timestamp(buf) == 123456789
    assert mavsign.stream_id(buf, 5, 9) == (7, 5, 9)
    assert mavsign.parse_signing_key("0x" + KEY.hex()) == KEY
    with pytest.raises(ValueError, match="64 hex digits"):
        mavsign.parse_signing_key("abcd")


def test_a_forged_far_future_frame_moves_no_timestamp_and_a_replay_is_refused():
    rx = _receiver(KEY)
    t0 = mavsign.signing_timestamp_now()
    good = _signer(KEY, t0)
    first = _frame(good)
    assert rx.check_signature(bytearray(first), 1, 1)
    stored = dict(rx.signing.stream_timestamps)
    forged = _frame(_signer(OTHER, t0 + 10**12))  # the autopilot's ids and link id, the wrong key
    assert not rx.check_signature(bytearray(forged), 1, 1)
    assert rx.signing.stream_timestamps == stored and rx.signing.timestamp == mavsign.frame_timestamp(first)
    assert rx.check_signature(bytearray(_frame(good)), 1, 1)  # the genuine stream goes on
    assert not rx.check_signature(bytearray(first), 1, 1)  # a replay is old


def test_new_streams_are_bounded_like_the_c_librarys_table_and_clock():
    t0 = mavsign.signing_timestamp_now()
    rx = _receiver(KEY, max_streams=2)
    assert rx.check_signature(bytearray(_frame(_signer(KEY, t0, link_id=0))), 1, 1)
    assert rx.check_signature(bytearray(_frame(_signer(KEY, t0, link_id=1))), 1, 1)
    assert not rx.check_signature(bytearray(_frame(_signer(KEY, t0, link_id=2))), 1, 1)  # table full
    unbounded = _receiver(KEY, max_streams=None)
    for link_id in range(20):
        assert unbounded.check_signature(bytearray(_frame(_signer(KEY, t0, link_id=link_id))), 1, 1)
    # a new stream more than a minute behind the receiver's clock
    late = _frame(_signer(KEY, t0 - 2 * mavsign.NEW_STREAM_BEHIND_MAX, link_id=99))
    assert not unbounded.check_signature(bytearray(late), 1, 1)
