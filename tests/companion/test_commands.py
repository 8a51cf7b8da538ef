"""The MAVLink command protocol as the companion speaks it
(companion.commands): one transmission per request, retransmitted only
without an answer, re-asked after a refusal, never repeated once accepted."""
from __future__ import annotations

import pytest
from pymavlink.dialects.v20 import common as M

from companion.commands import CommandRequest

pytestmark = pytest.mark.board
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM


def _request(acks, **kw):
    """A request whose transmissions are recorded and clear the id's ACK, as
    VehicleLink.command does."""
    sent = []

    def send(confirmation):
        sent.append(confirmation)
        acks.pop(ARM, None)

    return CommandRequest("ARM", ARM, send, retry_s=0.5, **kw), sent


def _run(req, acks, t0, t1, dt=0.01, answer=None):
    """Tick from t0 to t1; ``answer(t, acks)`` plays PX4."""
    t = t0
    while t < t1 - 1e-9:
        req.poll(t, acks)
        if answer:
            answer(t, acks)
        t += dt


def test_an_accepted_command_is_sent_once():
    acks = {}
    req, sent = _request(acks)
    _run(req, acks, 0.0, 2.0, answer=lambda t, a: a.setdefault(ARM, M.MAV_RESULT_ACCEPTED) if t > 0.05 else None)
    assert sent == [0]
    assert req.last_result == M.MAV_RESULT_ACCEPTED


def test_no_ack_retransmits_with_the_confirmation_counting_up():
    acks = {}
    req, sent = _request(acks)
    _run(req, acks, 0.0, 3.5)
    assert sent == [0, 1, 2, 3]  # at 0, 1, 2 and 3 s


def test_a_refusal_is_asked_again_after_retry_s_and_counted_to_the_limit():
    acks = {}
    req, sent = _request(acks, max_transmissions=3)

    def deny(t, a):
        a.setdefault(ARM, M.MAV_RESULT_DENIED)

    _run(req, acks, 0.0, 0.49, answer=deny)
    assert sent == [0]
    _run(req, acks, 0.49, 5.0, answer=deny)
    assert sent == [0, 0, 0]
    assert req.gave_up and req.describe_outcome() == "last answer DENIED"


def test_accepted_but_not_shown_is_asked_again_after_the_settle_time():
    acks = {}
    req, sent = _request(acks, settle_s=2.5)
    req.poll(0.0, acks)
    acks[ARM] = M.MAV_RESULT_ACCEPTED  # the ACK arrives before the next tick
    _run(req, acks, 0.01, 2.5)
    assert sent == [0]
    _run(req, acks, 2.5, 2.6)
    assert sent == [0, 0]
