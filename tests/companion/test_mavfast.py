"""The loop's MAVLink fast paths give what pymavlink gives, byte for byte, and step aside for anything else."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as M

from companion.mavfast import HOT_TYPES, STATE_FIELDS, SetpointSender, StateFrames, decode_datagram

pytestmark = pytest.mark.board


class _Sink:
    def __init__(self):
        self.out = []

    def write(self, buf):
        self.out.append(bytes(buf))


def _random_message(cls, rng):
    """A ``cls`` message with random fields, a third of them zero (MAVLink 2
    cuts the zeros at the end of a payload)."""
    array_length = dict(zip(cls.ordered_fieldnames, cls.array_lengths))  # (wire order)

    def one(ftype):
        if rng.random() < 0.3:
            return 0
        if ftype in ("float", "double"):
            return float(np.float32(rng.normal(0, 100)))
        if ftype.startswith("int"):  # signed: both signs
            bits = {"int8_t": 7, "int16_t": 15, "int32_t": 31, "int64_t": 62}[ftype]
            return int(rng.integers(-(2 ** bits), 2 ** bits))
        bits = {"uint8_t": 8, "uint16_t": 16, "uint32_t": 32, "uint64_t": 63}[ftype]
        return int(rng.integers(0, 2 ** bits))

    args = []
    for name, ftype in zip(cls.fieldnames, cls.fieldtypes):
        n = array_length[name]
        args.append([one(ftype) for _ in range(n)] if n else one(ftype))
    return cls(*args)


def _same(a, b):
    assert type(a) is type(b)
    for k, v in a.to_dict().items():
        w = b.to_dict()[k]
        if isinstance(v, float) and math.isnan(v):
            assert math.isnan(w)
        else:
            assert v == w, k
    assert a._msgbuf == b._msgbuf and a._payload == b._payload and a._crc == b._crc and a._signed == b._signed
    ha, hb = a._header, b._header
    assert (ha.msgId, ha.incompat_flags, ha.compat_flags, ha.mlen, ha.seq, ha.srcSystem, ha.srcComponent) == \
        (hb.msgId, hb.incompat_flags, hb.compat_flags, hb.mlen, hb.seq, hb.srcSystem, hb.srcComponent)


@pytest.mark.parametrize("with_fastcrc", [True, False])
def test_hot_frames_decode_as_pymavlink_decodes_them(with_fastcrc, monkeypatch):
    import flightcore.mavpack as mavpack

    if not with_fastcrc:  # pymavlink's pure-Python CRC, where fastcrc is not installed
        monkeypatch.setattr(mavpack, "_mcrf4xx", None)
    rng = np.random.default_rng(0)
    for trial in range(400):
        tx = M.MAVLink(_Sink(), srcSystem=int(rng.integers(1, 256)), srcComponent=int(rng.integers(0, 256)))
        tx.seq = int(rng.integers(0, 256))
        frames = [_random_message(HOT_TYPES[int(rng.integers(len(HOT_TYPES)))], rng).pack(tx)
                  for _ in range(int(rng.integers(1, 4)))]
        data = b"".join(frames)
        ref, fast = M.MAVLink(None), M.MAVLink(None)
        want = ref.parse_buffer(data)
        got = decode_datagram(fast, data)
        assert got is not None and len(got) == len(want) == len(frames)
        for a, b in zip(got, want):
            _same(a, b)
        assert (fast.total_packets_received, fast.total_bytes_received) == \
            (ref.total_packets_received, ref.total_bytes_received)


def test_anything_else_is_left_to_pymavlink():
    tx = M.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    good = M.MAVLink_local_position_ned_message(1234, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3).pack(tx)
    heartbeat = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(tx)
    bad_crc = good[:-1] + bytes([good[-1] ^ 0xFF])
    flipped = good[:12] + bytes([good[12] ^ 0x01]) + good[13:]
    signer = M.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = M.MAVLink_local_position_ned_message(1234, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3).pack(signer)
    v1 = bytes([0xFE]) + good[1:]
    for data in (heartbeat, good + heartbeat, bad_crc, flipped, signed, v1, good[:-3], good + b"\x00",
                 good[:5], b"", b"\xfd"):
        assert decode_datagram(M.MAVLink(None), data) in (None, []), data
    assert decode_datagram(M.MAVLink(None), b"") == []  # nothing in it: nothing to decode
    keyed = M.MAVLink(None)
    keyed.signing.secret_key = bytes(32)
    assert decode_datagram(keyed, good) is None  # a signing link checks every frame itself
    partial = M.MAVLink(None)
    partial.parse_buffer(good[:7])
    assert decode_datagram(partial, good) is None  # pymavlink holds part of a frame: it must see what follows
    assert decode_datagram(M.MAVLink(None), good)[0].x == 1.0


@pytest.mark.parametrize("with_fastcrc", [True, False])
def test_state_frames_give_the_fields_pymavlink_decodes(with_fastcrc, monkeypatch):
    import flightcore.mavpack as mavpack

    if not with_fastcrc:
        monkeypatch.setattr(mavpack, "_mcrf4xx", None)
    rng = np.random.default_rng(2)
    classes = list(STATE_FIELDS)
    reader = StateFrames()
    for trial in range(300):
        tx = M.MAVLink(_Sink(), srcSystem=int(rng.integers(1, 256)), srcComponent=int(rng.integers(0, 256)))
        tx.seq = int(rng.integers(0, 256))
        cls = classes[trial % len(classes)]
        data = bytes(_random_message(cls, rng).pack(tx))
        (want,) = M.MAVLink(None).parse_buffer(data)
        msgid, src, comp, values = reader.decode(data)
        assert (msgid, src, comp) == (cls.id, tx.srcSystem, tx.srcComponent)
        assert values == tuple(getattr(want, name) for name in STATE_FIELDS[cls])


def test_state_frames_refuse_anything_but_one_clean_state_frame():
    tx = M.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    good = bytes(M.MAVLink_attitude_target_message(1000, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5).pack(tx))
    position = bytes(M.MAVLink_local_position_ned_message(1234, 1.0, 2.0, 3.0, 0.1, 0.2, 0.3).pack(tx))
    signer = M.MAVLink(_Sink(), srcSystem=1, srcComponent=1)
    signer.signing.secret_key = bytes(32)
    signer.signing.sign_outgoing = True
    signed = bytes(M.MAVLink_attitude_target_message(1000, 0, [1.0, 0.0, 0.0, 0.0], 0.0, 0.0, 0.0, 0.5).pack(signer))
    reader = StateFrames()
    assert reader.decode(good)[3] == (1000, 0.5)
    for data in (position, good + good, good[:-1], good + b"\x00", good[:-1] + bytes([good[-1] ^ 1]),
                 good[:11] + bytes([good[11] ^ 1]) + good[12:], signed, bytes([0xFE]) + good[1:], b"", good[:5]):
        assert reader.decode(data) is None, data


@pytest.mark.parametrize("with_fastcrc", [True, False])
def test_the_setpoint_is_packed_and_sent_as_pymavlink_sends_it(with_fastcrc, monkeypatch):
    import flightcore.mavpack as mavpack

    if not with_fastcrc:
        monkeypatch.setattr(mavpack, "_mcrf4xx", None)
    rng = np.random.default_rng(1)
    a, b = _Sink(), _Sink()
    ref = M.MAVLink(a, srcSystem=1, srcComponent=191)
    mine = M.MAVLink(b, srcSystem=1, srcComponent=191)
    sender = SetpointSender(mine)
    assert sender.usable()
    for k in range(600):
        vals = [float(np.float32(v)) if rng.random() < 0.8 else 0.0 for v in rng.normal(0, 10, 11)]
        fields = (int(rng.integers(0, 2 ** 32)), int(rng.integers(0, 256)), int(rng.integers(0, 256)),
                  int(rng.integers(0, 256)), int(rng.integers(0, 2 ** 16)), *vals)
        ref.set_position_target_local_ned_send(*fields)
        sender.send(*fields)
    assert b.out == a.out
    assert (mine.seq, mine.total_packets_sent, mine.total_bytes_sent) == \
        (ref.seq, ref.total_packets_sent, ref.total_bytes_sent)
    mine.signing.sign_outgoing = True
    assert not sender.usable()
