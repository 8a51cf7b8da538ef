"""Unsigned MAVLink 2 frames packed without pymavlink's generic encoder, byte for byte pymavlink's.

pymavlink packs a frame by building a message object, a header object and
three intermediate byte strings, and runs its CRC in Python (or fastcrc)
twice; that is 5-8 µs a frame on an x86 core, two to three times that on a
board's. Both ends of the project's 100 Hz link send several frames per
tick: flowsim its telemetry streams, the companion its setpoint.
:class:`FramePacker` packs one message type from its constructor's
arguments into what ``cls(*fields).pack(mav)`` gives for a link that does
not sign (MAVLink 2, the payload's trailing zeros cut, the link's sequence
number and system and component ids in the header); a link that signs goes
through pymavlink (:func:`can_pack`). The tests check it against pymavlink
on every message type the project sends this way.
"""
from __future__ import annotations

import inspect
import operator
import struct

from pymavlink.dialects.v20 import common as M

V2_MARKER = M.PROTOCOL_MARKER_V2
HEADER = struct.Struct("<BBBBBBBHB")  # marker, length, incompat, compat, seq, sysid, compid, msgid (24 bits)
CRC = struct.Struct("<H")

_mcrf4xx = getattr(M, "mcrf4xx", None)  # fastcrc's, where pymavlink found it


def checksum(body, crc_extra: bytes) -> int:
    """MAVLink's CRC-16/MCRF4XX of ``body`` (the frame from its length byte
    to the payload's end) and the message's CRC extra (one byte), as
    pymavlink computes it (with fastcrc where it has it)."""
    if _mcrf4xx is not None:
        return _mcrf4xx(crc_extra, _mcrf4xx(body, 0xFFFF))
    c = M.x25crc(body)
    c.accumulate(crc_extra)
    return c.crc


def can_pack(mav) -> bool:
    """Whether :class:`FramePacker` frames are what ``mav`` (a pymavlink
    ``MAVLink``) would send: MAVLink 2, not signing."""
    return not mav.signing.sign_outgoing and float(M.WIRE_PROTOCOL_VERSION) == 2.0


def wire_order(cls) -> tuple[tuple[int, int], ...]:
    """``cls``'s payload fields in wire order (pymavlink's ordered fields,
    largest type first), each as (its constructor position, its array
    length; 0: a scalar)."""
    return tuple((cls.fieldnames.index(name), n) for name, n in zip(cls.ordered_fieldnames, cls.array_lengths))


def constructor_defaults(cls) -> tuple:
    """The defaults of ``cls``'s constructor arguments in their order (the
    MAVLink 2 extension fields'), ``inspect.Parameter.empty`` where there is none."""
    params = list(inspect.signature(cls.__init__).parameters.values())[1:]
    return tuple(p.default for p in params[:len(cls.fieldnames)])


class FramePacker:
    """One message type's unsigned MAVLink 2 frames.

    ``cls``: a pymavlink message class. :meth:`frame` takes the fields in
    the order of ``cls``'s constructor, arrays as sequences, a character
    field as ``bytes`` (or a ``str``, encoded as pymavlink encodes it).
    """

    def __init__(self, cls):
        self.cls = cls
        self._chars = frozenset(i for i, t in enumerate(cls.fieldtypes) if t == "char")
        self._pack = cls.unpacker.pack
        self._extra = bytes((cls.crc_extra,))
        self._id_lo = cls.id & 0xFFFF
        self._id_hi = cls.id >> 16
        # a character field packs as one string ("10s"), whatever its length
        wire = tuple((i, 0 if i in self._chars else n) for i, n in wire_order(cls))
        self._wire = wire
        self._flat = all(n == 0 for _, n in wire) and not self._chars
        self._scalars = operator.itemgetter(*(i for i, _ in wire)) if self._flat and len(wire) > 1 else None
        self._n = len(cls.fieldnames)
        self._defaults = constructor_defaults(cls)  # for fields left off the end

    def payload(self, fields) -> bytes:
        """The full payload (nothing cut) of the message with these fields."""
        if len(fields) < self._n:
            tail = self._defaults[len(fields):]
            if any(d is inspect.Parameter.empty for d in tail):
                raise TypeError(f"{self.cls.msgname} needs {self._n} fields, got {len(fields)}")
            fields = tuple(fields) + tail
        if self._scalars is not None:
            return self._pack(*self._scalars(fields))
        vals = []
        for i, n in self._wire:
            if n:
                vals.extend(fields[i][:n])
            elif i in self._chars:
                v = fields[i]
                vals.append(v.encode("utf-8") if isinstance(v, str) else v)
            else:
                vals.append(fields[i])
        return self._pack(*vals)

    def frame(self, mav, fields) -> bytes:
        """The frame ``self.cls(*fields).pack(mav)`` gives, with ``mav``'s
        current sequence number (not advanced: :func:`advance` does that)."""
        payload = self.payload(fields)
        plen = len(payload)
        while plen > 1 and payload[plen - 1] == 0:
            plen -= 1
        body = HEADER.pack(V2_MARKER, plen, 0, 0, mav.seq, mav.srcSystem, mav.srcComponent, self._id_lo,
                           self._id_hi) + payload[:plen]
        return body + CRC.pack(checksum(body[1:], self._extra))


def advance(mav, frame: bytes) -> None:
    """Count a frame sent on ``mav`` as ``MAVLink.send`` does: the sequence
    number (mod 256) and the packet and byte counters."""
    mav.seq = (mav.seq + 1) % 256
    mav.total_packets_sent += 1
    mav.total_bytes_sent += len(frame)


class _Layout:
    """How pymavlink's decoder turns one message type's unpacked payload into
    constructor arguments (``orders``, ``lengths``; arrays gathered)."""

    def __init__(self, cls):
        self.cls = cls
        self.size = cls.unpacker.size
        self.unpack = cls.unpacker.unpack
        self.crc_extra = bytes((cls.crc_extra,))
        orders, lengths = cls.orders, cls.lengths
        self.flat = sum(lengths) == len(lengths)
        self.orders = tuple(orders)
        self.identity = self.flat and self.orders == tuple(range(len(orders)))  # the unpacked tuple as it is
        self.slices = tuple((sum(lengths[:o]), lengths[o]) for o in orders)

    def args(self, t: tuple) -> list:
        if self.flat:
            return [t[o] for o in self.orders]
        out = []
        for tip, n in self.slices:
            field = t[tip]
            out.append(field if n == 1 or isinstance(field, bytes) else list(t[tip:tip + n]))
        return out


class FrameLayouts(dict):
    """The message types :func:`decode_frames` decodes (message id -> layout):
    pymavlink classes without character-array fields (``ValueError`` otherwise)."""

    def __init__(self, classes):
        super().__init__()
        for cls in classes:
            if any(t == "char" for t in cls.fieldtypes):
                raise ValueError(f"{cls.msgname} has character fields; let pymavlink decode it")
            self[cls.id] = _Layout(cls)


def unpack_frame(data: bytes, i: int, layouts: FrameLayouts):
    """(its layout, its payload unpacked, the index past it) for the frame at
    ``data[i:]`` when it is an unsigned MAVLink 2 frame of a ``layouts``
    message, whole, with a valid checksum; None otherwise."""
    n = len(data)
    if n - i < 12 or data[i] != V2_MARKER or data[i + 2] != 0:  # (incompat_flags 0: unsigned)
        return None
    end = i + 12 + data[i + 1]
    lay = layouts.get(data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16))
    if end > n or lay is None:
        return None
    if checksum(data[i + 1:end - 2], lay.crc_extra) != data[end - 2] | (data[end - 1] << 8):
        return None
    payload = data[i + 10:end - 2]
    if len(payload) < lay.size:
        payload = payload + bytes(lay.size - len(payload))  # MAVLink 2 cuts trailing zeros
    return lay, lay.unpack(payload[:lay.size]), end


def decode_frames(mav, data: bytes, layouts: FrameLayouts) -> list | None:
    """The messages of ``data`` (one UDP datagram) as ``mav.parse_buffer(data)``
    would give them, pymavlink's own message objects with the fields and
    private attributes its decoder gives them, when every frame in it is an
    unsigned MAVLink 2 frame of a ``layouts`` message with a valid checksum
    (:func:`unpack_frame`) and ``mav`` (a pymavlink ``MAVLink``) has no
    signing key, no partial frame buffered and no callback; None otherwise
    (then let pymavlink parse it: a signed, unknown, malformed, truncated or
    corrupted frame)."""
    if mav.signing.secret_key is not None or mav.callback is not None or mav.buf_len() != 0:
        return None
    n = len(data)
    i = 0
    out = []
    while i < n:
        got = unpack_frame(data, i, layouts)
        if got is None:
            return None
        lay, t, end = got
        m = lay.cls(*(t if lay.identity else lay.args(t)))
        msgbuf = bytearray(data[i:end])
        m._signed = False
        m._msgbuf = msgbuf
        m._payload = msgbuf[6:-2]  # (pymavlink's own slice)
        m._crc = data[end - 2] | (data[end - 1] << 8)
        m._header = M.MAVLink_header(lay.cls.id, 0, data[i + 3], data[i + 1], data[i + 4], data[i + 5], data[i + 6])
        out.append(m)
        i = end
    mav.total_bytes_received += n
    mav.total_packets_received += len(out)
    return out
