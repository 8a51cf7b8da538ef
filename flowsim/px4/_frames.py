"""Compiled (numba) MAVLink 2 frames of the streams made of the telemetry vector alone.

At 100 Hz flowsim sends about seven frames a tick; packed one at a time in
Python (:class:`flightcore.mavpack.FramePacker`) that was most of a tick's
cost. :class:`FrameTable` lays out, once, each message type's wire fields
(pymavlink's order and types, from its ``unpacker`` format) with where each
field's value comes from: an entry of the telemetry vector
(:mod:`flowsim.px4.telemetry`) or a constant; :func:`encode_frames` then
packs every due frame of a link in one call: header, payload, MAVLink 2's
trailing-zero truncation and the CRC-16/MCRF4XX with the message's CRC
extra, what ``cls(*fields).pack(mav)`` gives for a link that does not sign.
``tests/flowsim/test_fast_frames.py`` checks the bytes against pymavlink's.
A link that signs goes through pymavlink (:meth:`flowsim.px4.link.UdpLink.send_fields`).

Integer fields travel as float64: exact below 2**53, which every field
packed here stays within (a boot time in nanoseconds reaches it after 104
days).
"""
from __future__ import annotations

import inspect
import re
import sys

import numba as nb
import numpy as np

from flightcore import mavpack

# struct format character -> (kernel type code, size in bytes)
_WIRE = {"B": (0, 1), "b": (1, 1), "H": (2, 2), "h": (3, 2), "I": (4, 4), "i": (5, 4),
         "Q": (6, 8), "q": (7, 8), "f": (8, 4), "d": (9, 8)}
HEADER_LEN = 10
CRC_LEN = 2
LITTLE_ENDIAN = sys.byteorder == "little"  # the kernel writes host-order floats: x86 and aarch64


def _wire_types(cls) -> list[str]:
    """The struct format characters of ``cls``'s payload, one per scalar, in wire order."""
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    out = []
    for count, ch in re.findall(r"(\d*)([a-zA-Z])", fmt.lstrip("<")):
        if ch not in _WIRE:
            raise ValueError(f"{cls.msgname}: field type {ch!r} is not packed here")
        out.extend(ch * (int(count) if count else 1))
    return out


class FrameTable:
    """The wire layouts of message types whose fields are telemetry-vector
    entries or constants.

    ``spec``: message name -> (pymavlink class, constructor arguments), each
    argument a slot name of ``slot``, a number, or for an array field a
    sequence of those; arguments left off the end take the constructor's
    defaults. :attr:`code` numbers the messages for :func:`encode_frames`;
    :meth:`vector` gives a telemetry vector with this table's constants in
    place after the ``n_slots`` entries the kernel fills.
    """

    def __init__(self, spec: dict, slot: dict[str, int], n_slots: int):
        self.names = tuple(spec)
        self.code = {name: k for k, name in enumerate(self.names)}
        consts: list[float] = []
        src, typ, off, cnt, msgid, extra, plen = [], [], [], [], [], [], []

        def source(v, what: str) -> int:
            if isinstance(v, str):
                if v not in slot:
                    raise ValueError(f"{what}: no telemetry slot {v!r}")
                return slot[v]
            consts.append(float(v))
            return n_slots + len(consts) - 1

        for name in self.names:
            cls, args = spec[name]
            tail = mavpack.constructor_defaults(cls)[len(args):]
            if any(d is inspect.Parameter.empty for d in tail):
                raise ValueError(f"{name}: {len(cls.fieldnames)} fields needed, {len(args)} given")
            args = list(args) + list(tail)
            types = _wire_types(cls)
            off.append(len(src))
            i = 0
            for pos, n in mavpack.wire_order(cls):
                v = args[pos]
                for e in (list(v)[:n] if n else [v]):
                    src.append(source(e, f"{name}.{cls.fieldnames[pos]}"))
                    typ.append(_WIRE[types[i]][0])
                    i += 1
            if i != len(types):
                raise ValueError(f"{name}: {i} values for {len(types)} wire fields")
            cnt.append(i)
            msgid.append(cls.id)
            extra.append(cls.crc_extra)
            plen.append(sum(_WIRE[t][1] for t in types))
        self.n_slots = n_slots
        self.consts = np.array(consts, dtype=np.float64)
        self.src = np.array(src, dtype=np.int64)
        self.typ = np.array(typ, dtype=np.int64)
        self.off = np.array(off, dtype=np.int64)
        self.cnt = np.array(cnt, dtype=np.int64)
        self.msgid = np.array(msgid, dtype=np.int64)
        self.extra = np.array(extra, dtype=np.int64)
        self.max_frame_len = HEADER_LEN + max(plen) + CRC_LEN
        self.packed = (self.src, self.typ, self.off, self.cnt, self.msgid, self.extra)  # what the kernel takes

    def vector(self) -> np.ndarray:
        tv = np.zeros(self.n_slots + len(self.consts))
        tv[self.n_slots:] = self.consts
        return tv

    def out_buffer(self, n_frames: int) -> np.ndarray:
        """Room for ``n_frames`` frames back to back."""
        return np.zeros(n_frames * self.max_frame_len, dtype=np.uint8)


@nb.njit(cache=True)
def _crc_accumulate(crc, b):
    tmp = b ^ (crc & 0xFF)
    tmp = (tmp ^ (tmp << 4)) & 0xFF
    return ((crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)) & 0xFFFF


@nb.njit(cache=True)
def encode_frames(tv, codes, seqs, n, sysid, compid, src, typ, off, cnt, msgid, extra, out, ends):
    """Pack ``n`` frames, message ``codes[j]`` with sequence number
    ``seqs[j]``, back to back into ``out``; frame j is ``out[ends[j]:ends[j+1]]``
    (``ends[0]`` = 0). Returns the bytes written."""
    o = 0
    ends[0] = 0
    for j in range(n):
        m = codes[j]
        p = o + 10
        for k in range(off[m], off[m] + cnt[m]):
            x = tv[src[k]]
            t = typ[k]
            if t == 8:
                u = np.int64(np.float32(x).view(np.uint32))
                size = 4
            elif t == 9:
                u = np.float64(x).view(np.int64)
                size = 8
            else:
                u = np.int64(x)
                size = (1, 1, 2, 2, 4, 4, 8, 8)[t]
            for b in range(size):
                out[p + b] = (u >> (8 * b)) & 0xFF
            p += size
        plen = p - (o + 10)
        while plen > 1 and out[o + 10 + plen - 1] == 0:  # MAVLink 2: the payload's trailing zeros are cut
            plen -= 1
        mid = msgid[m]
        out[o] = 0xFD
        out[o + 1] = plen
        out[o + 2] = 0
        out[o + 3] = 0
        out[o + 4] = seqs[j] & 0xFF
        out[o + 5] = sysid
        out[o + 6] = compid
        out[o + 7] = mid & 0xFF
        out[o + 8] = (mid >> 8) & 0xFF
        out[o + 9] = (mid >> 16) & 0xFF
        crc = 0xFFFF
        for i in range(o + 1, o + 10 + plen):
            crc = _crc_accumulate(crc, np.int64(out[i]))
        crc = _crc_accumulate(crc, extra[m])
        e = o + 10 + plen
        out[e] = crc & 0xFF
        out[e + 1] = crc >> 8
        o = e + 2
        ends[j + 1] = o
    return o
