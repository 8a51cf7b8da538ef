"""MAVLink 2 signing, checked as MAVLink's C library checks it: written once.

The companion's link (:mod:`companion.link`) and flowsim's PX4 links
(:mod:`flowsim.px4.link`) both install :func:`check_signature` on their
pymavlink parser (``mav.check_signature``) in place of pymavlink's own.
The order of the checks is that of the C library (``mavlink_helpers.h``,
``mavlink_signature_check``, which PX4 and ground stations run): the
signature first, and only then the timestamp against its stream's
(link id, system, component); only a frame that passes both moves the
stream's timestamp and the receiver's.

pymavlink's own ``MAVLink.check_signature`` stores the stream's timestamp
before it looks at the signature: one forged frame with a real signer's ids
and link id and a far-future timestamp, however badly signed, would make
every later genuine frame from that signer "old" and lock it out for good.

The pieces are pure functions over the frame's bytes, the key and the
timestamps (units of 10 us since 2015-01-01 00:00:00 UTC), so that both
ends share them; :func:`check_signature` applies them to a pymavlink
``MAVLink`` object's ``signing`` state.
"""
from __future__ import annotations

import hashlib
import struct
import time
import types

__all__ = [
    "SIGNATURE_LEN", "SIGNING_TAIL_LEN", "SIGNING_EPOCH_S", "NEW_STREAM_BEHIND_MAX", "MAX_SIGNING_STREAMS",
    "signing_timestamp_now", "parse_signing_key", "signature_valid", "frame_timestamp", "stream_id",
    "timestamp_acceptable", "check_signature", "install",
]

SIGNATURE_LEN = 6  # bytes of the truncated SHA-256 at the end of a signed frame
SIGNING_TAIL_LEN = 13  # link id (1) + timestamp (6) + signature (6)
#: MAVLink signing timestamps count 10 us since this Unix time (2015-01-01 00:00:00 UTC)
SIGNING_EPOCH_S = 1420070400
#: a new stream's first timestamp may be at most this far (one minute, in
#: signing-timestamp units) behind the receiver's clock
NEW_STREAM_BEHIND_MAX = 6000 * 1000
#: MAVLINK_MAX_SIGNING_STREAMS of MAVLink's C library: its fixed table of streams
MAX_SIGNING_STREAMS = 16


def signing_timestamp_now() -> int:
    """The wall clock as a MAVLink signing timestamp (10 us since 2015)."""
    return int((time.time() - SIGNING_EPOCH_S) * 1e5)


def parse_signing_key(text: str) -> bytes:
    """A 32-byte MAVLink signing key from 64 hex digits (an optional ``0x``
    prefix allowed), as the companion's ``[link] signing_key_hex`` takes it
    (the key itself, not a passphrase). Raises ValueError naming the problem."""
    t = text.strip()
    if t.lower().startswith("0x"):
        t = t[2:]
    if len(t) != 64:
        raise ValueError(f"expected 64 hex digits (32 bytes), got {len(t)} characters")
    try:
        return bytes.fromhex(t)
    except ValueError:
        raise ValueError("expected 64 hex digits (32 bytes): not hexadecimal") from None


def signature_valid(secret_key: bytes, msgbuf: bytes) -> bool:
    """Whether the frame ``msgbuf`` (header to signature) is signed with ``secret_key``."""
    if len(msgbuf) < SIGNING_TAIL_LEN:
        return False
    h = hashlib.sha256()
    h.update(secret_key)
    h.update(msgbuf[:-SIGNATURE_LEN])
    return h.digest()[:SIGNATURE_LEN] == bytes(msgbuf[-SIGNATURE_LEN:])


def frame_timestamp(msgbuf: bytes) -> int:
    """The signing timestamp (48 bits, little endian) of a signed frame."""
    tlow, thigh = struct.unpack("<IH", msgbuf[-12:-6])
    return tlow + (thigh << 32)


def stream_id(msgbuf: bytes, src_system: int, src_component: int) -> tuple[int, int, int]:
    """The signing stream a signed frame belongs to: (link id, system, component)."""
    return (msgbuf[-SIGNING_TAIL_LEN], src_system, src_component)


def timestamp_acceptable(streams: dict, stream: tuple, timestamp: int, local_timestamp: int,
                         max_streams: int | None = MAX_SIGNING_STREAMS) -> bool:
    """Whether a validly signed frame's ``timestamp`` may be accepted on
    ``stream``, given the last timestamps of the streams seen (``streams``)
    and the receiver's own timestamp: newer than the stream's last, or, for
    a new stream, not more than a minute behind the receiver's clock and a
    free slot in the table (``max_streams``; None: no limit)."""
    last = streams.get(stream)
    if last is not None:
        return timestamp > last  # not: replayed or reordered
    if max_streams is not None and len(streams) >= max_streams:
        return False  # the C library's fixed stream table is full
    return timestamp + NEW_STREAM_BEHIND_MAX >= local_timestamp


def check_signature(mav, msgbuf: bytearray, src_system: int, src_component: int,
                    max_streams: int | None = MAX_SIGNING_STREAMS) -> bool:
    """pymavlink's ``MAVLink.check_signature`` done in the C library's order
    (see the module docstring): the signature with ``mav.signing.secret_key``,
    then the timestamp against ``mav.signing.stream_timestamps``; only a frame
    that passes both moves the stream's timestamp and ``mav.signing.timestamp``."""
    s = mav.signing
    if not signature_valid(s.secret_key, msgbuf):
        return False  # not signed with our key: changes nothing
    timestamp = frame_timestamp(msgbuf)
    stream = stream_id(msgbuf, src_system, src_component)
    if not timestamp_acceptable(s.stream_timestamps, stream, timestamp, s.timestamp, max_streams):
        return False
    s.stream_timestamps[stream] = timestamp
    s.timestamp = max(s.timestamp, timestamp)
    return True


def install(mav, max_streams: int | None = MAX_SIGNING_STREAMS) -> None:
    """Put :func:`check_signature` (with ``max_streams``) on the pymavlink
    parser ``mav`` in place of its own check."""
    def _check(self, msgbuf, src_system, src_component):
        return check_signature(self, msgbuf, src_system, src_component, max_streams)

    mav.check_signature = types.MethodType(_check, mav)
