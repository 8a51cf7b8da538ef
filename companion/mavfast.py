"""The 100 Hz loop's MAVLink frames without pymavlink's general machinery, byte for byte pymavlink's.

Each control tick the companion reads about five telemetry frames and sends
one setpoint. Through pymavlink's byte-stream parser (a state machine that
slices and copies its buffer several times per frame) and its generic
encoder each costs 9-13 µs of Python on an x86 core, two to three times that
on a board's. Here, for exactly those frames:

- :func:`decode_datagram`: a UDP datagram made only of complete, unsigned
  MAVLink 2 frames of the messages the loop reads (:data:`HOT_TYPES`), each
  with a valid checksum, becomes pymavlink's own message objects, with the
  fields and private attributes pymavlink's decoder gives them. Anything
  else gives None and goes through pymavlink as before: a signed, unknown,
  malformed, truncated or corrupted frame; a link with a signing key; a
  parser holding a partial frame; a parser with a callback.
- :class:`SetpointSender`: SET_POSITION_TARGET_LOCAL_NED packed as pymavlink
  packs it (MAVLink 2, trailing zeros of the payload cut, the link's
  sequence number and counters advanced), for a link that does not sign;
  pymavlink's send callback is not called (the frame is returned, for the
  caller's log).
- :class:`StateFrames`: for the three state messages the loop only folds
  into its vehicle state (attitude, thrust, accelerometer: three of a
  tick's four or five datagrams), the fields it reads from a datagram that
  is exactly one such frame, unsigned, with a valid checksum, and no
  message object at all; None for anything else.

``tests/companion/test_mavfast.py`` checks both against pymavlink.
"""
from __future__ import annotations

import operator

from pymavlink.dialects.v20 import common as M

from flightcore.mavpack import FrameLayouts, FramePacker, advance, can_pack, decode_frames, unpack_frame

#: the messages the loop reads at its rate (companion.link asks for them), and
#: the numeric ones PX4 streams to a companion at 5-10 Hz besides (a third of a
#: message a tick that went through pymavlink's parser)
HOT_TYPES = (
    M.MAVLink_local_position_ned_message,
    M.MAVLink_attitude_quaternion_message,
    M.MAVLink_attitude_target_message,
    M.MAVLink_highres_imu_message,
    M.MAVLink_timesync_message,
    M.MAVLink_sys_status_message,
    M.MAVLink_extended_sys_state_message,
    M.MAVLink_gps_raw_int_message,
)

_LAYOUTS = FrameLayouts(HOT_TYPES)


def decode_datagram(mav, data: bytes) -> list | None:
    """The messages of ``data`` as ``mav.parse_buffer(data)`` would give
    them, when every frame in it is an unsigned MAVLink 2 frame of a
    :data:`HOT_TYPES` message with a valid checksum and ``mav`` (a
    pymavlink ``MAVLink``) has no signing key, no partial frame buffered and
    no callback; None otherwise (then let pymavlink parse it)."""
    return decode_frames(mav, data, _LAYOUTS)


class SetpointSender:
    """SET_POSITION_TARGET_LOCAL_NED on ``mav`` (a pymavlink ``MAVLink``,
    whose ``file`` the frame is written to), packed as ``mav.send`` packs it
    (:class:`flightcore.mavpack.FramePacker`). :meth:`usable` says whether
    this link can take it (it does not sign); otherwise send through pymavlink."""

    def __init__(self, mav):
        self.mav = mav
        self._packer = FramePacker(M.MAVLink_set_position_target_local_ned_message)

    def usable(self) -> bool:
        return can_pack(self.mav)

    def encode(self, *fields) -> bytes:
        """The frame of the message's fields (its constructor's order:
        time_boot_ms, target_system, target_component, coordinate_frame,
        type_mask, x, y, z, vx, vy, vz, afx, afy, afz, yaw, yaw_rate), with
        the link's current sequence number (not advanced)."""
        return self._packer.frame(self.mav, fields)

    def send(self, *fields) -> bytes:
        """Encode (the arguments of :meth:`encode`), write, and advance the
        link's sequence number and counters, as ``mav.send`` does; returns
        the frame sent."""
        buf = self._packer.frame(self.mav, fields)
        self.mav.file.write(buf)
        advance(self.mav, buf)
        return buf


#: the messages the loop folds into its vehicle state and never returns, and
#: the fields it reads from each (its link's ``_fold_*`` methods take them in
#: this order)
STATE_FIELDS = {
    M.MAVLink_attitude_quaternion_message: ("time_boot_ms", "q1", "q2", "q3", "q4"),
    M.MAVLink_attitude_target_message: ("time_boot_ms", "thrust"),
    M.MAVLink_highres_imu_message: ("time_usec", "xacc", "yacc", "zacc"),
}


def _unpacked_index(cls, name: str) -> int:
    """Where field ``name`` is in ``cls.unpacker.unpack``'s tuple (wire order, arrays flattened)."""
    i = 0
    for field_name, n in zip(cls.ordered_fieldnames, cls.array_lengths):
        if field_name == name:
            return i
        i += max(n, 1)
    raise KeyError(f"{cls.msgname} has no field {name!r}")


class StateFrames:
    """:meth:`decode` one datagram of a :data:`STATE_FIELDS` message."""

    def __init__(self):
        self._layouts = FrameLayouts(STATE_FIELDS)
        self._pick = {cls.id: operator.itemgetter(*(_unpacked_index(cls, n) for n in names))
                      for cls, names in STATE_FIELDS.items()}

    def decode(self, data: bytes):
        """(message id, system id, component id, the fields of
        :data:`STATE_FIELDS` as pymavlink decodes them) when ``data`` is
        exactly one unsigned MAVLink 2 frame of one of those messages with a
        valid checksum (:func:`flightcore.mavpack.unpack_frame`); None
        otherwise (a signed, truncated, corrupted or other frame; more than
        one frame)."""
        if len(data) < 12 or len(data) != 12 + data[1]:
            return None
        got = unpack_frame(data, 0, self._layouts)
        if got is None:
            return None
        lay, t, _ = got
        return lay.cls.id, data[5], data[6], self._pick[lay.cls.id](t)
