"""One MAVLink command per request, its COMMAND_ACK awaited.

The MAVLink command protocol (mavlink.io, "Command Protocol"; PX4's
``MavlinkReceiver::handle_message_command_long`` answers every COMMAND_LONG
with one COMMAND_ACK): the sender transmits a command once and waits for its
acknowledgement; only when none comes within a timeout does it retransmit,
with the ``confirmation`` field counting up. An ACCEPTED command is done:
the vehicle's HEARTBEAT shows the new mode or arming state within its next
period or two (PX4 sends HEARTBEAT at 1 Hz), so the companion waits for it
rather than repeating the command. A refusal (DENIED, FAILED,
TEMPORARILY_REJECTED, ...) is logged with PX4's result and the request is
made again, as a new command, after ``retry_s``.

:class:`CommandRequest` is that state machine, clocked by vehicle time (the
flight's ticks; in lockstep, vehicle time is the only clock). It holds no
socket: ``send(confirmation)`` transmits, and the link's ``acks`` (command id
to the last MAV_RESULT received, cleared by each transmission) are read back.
"""
from __future__ import annotations

import logging
import math
from typing import Callable

from pymavlink.dialects.v20 import common as M

log = logging.getLogger("companion.commands")

#: wait this long (s, vehicle time) for a COMMAND_ACK before retransmitting
ACK_TIMEOUT_S = 1.0
#: after ACCEPTED, wait this long (s) for the HEARTBEAT to show the result
#: (PX4's heartbeat is 1 Hz: two periods and some) before asking again
SETTLE_S = 2.5

_RESULT_NAME = {k: v.name.replace("MAV_RESULT_", "") for k, v in M.enums["MAV_RESULT"].items()}


def result_name(result: int) -> str:
    """``MAV_RESULT`` value by name (``ACCEPTED``, ``DENIED``, ...)."""
    return _RESULT_NAME.get(result, str(result))


class CommandRequest:
    """A command the flight wants done: sent once, then acknowledged or retried.

    ``poll(t_s, acks)`` is called every tick while the flight still wants the
    command's effect (the mode or arming state not yet seen); it returns True
    when it transmitted. After ``max_transmissions`` (None: no limit) it
    sends no more and :attr:`gave_up` turns True, once the last one is
    answered or timed out.
    """

    def __init__(self, name: str, command_id: int, send: Callable[[int], None],
                 retry_s: float = 0.5, ack_timeout_s: float = ACK_TIMEOUT_S, settle_s: float = SETTLE_S,
                 max_transmissions: int | None = None):
        self.name = name
        self.command_id = command_id
        self._send = send
        self.retry_s = retry_s
        self.ack_timeout_s = ack_timeout_s
        self.settle_s = settle_s
        self.max_transmissions = max_transmissions
        self.gave_up = False
        self.transmissions = 0
        self.last_result: int | None = None
        self._confirmation = 0
        self._t_sent = math.nan
        self._t_acked = math.nan
        self._t_refused = math.nan
        self._waiting_ack = False

    def _transmit(self, t_s: float, confirmation: int) -> bool:
        if self.max_transmissions is not None and self.transmissions >= self.max_transmissions:
            self.gave_up = True
            return False
        self._send(confirmation)
        self.transmissions += 1
        self._confirmation = confirmation
        self._t_sent = t_s
        self._waiting_ack = True
        return True

    def describe_outcome(self) -> str:
        """What PX4 said last, for an abort message."""
        if self.last_result is None:
            return "no COMMAND_ACK"
        return f"last answer {result_name(self.last_result)}"

    def poll(self, t_s: float, acks: dict[int, int]) -> bool:
        """One step at vehicle time ``t_s``; True if the command was (re)sent."""
        if self.gave_up:
            return False
        if self.transmissions == 0:
            return self._transmit(t_s, 0)
        if self._waiting_ack:
            result = acks.get(self.command_id)
            if result is None or result == M.MAV_RESULT_IN_PROGRESS:
                if t_s - self._t_sent >= self.ack_timeout_s:
                    # no answer: the command protocol's retransmission
                    log.warning("[t=%.2f] no COMMAND_ACK for %s in %.1f s; sending it again",
                                t_s, self.name, t_s - self._t_sent)
                    return self._transmit(t_s, min(self._confirmation + 1, 255))
                return False
            self._waiting_ack = False
            self.last_result = result
            if result == M.MAV_RESULT_ACCEPTED:
                self._t_acked = t_s
            else:
                self._t_refused = t_s
                log.warning("[t=%.2f] PX4 answered %s with %s", t_s, self.name, result_name(result))
            return False
        if self.last_result == M.MAV_RESULT_ACCEPTED:
            if t_s - self._t_acked >= self.settle_s:
                # accepted, yet the heartbeat does not show it: ask again
                log.warning("[t=%.2f] %s was accepted %.1f s ago but the vehicle does not show it; asking again",
                            t_s, self.name, t_s - self._t_acked)
                return self._transmit(t_s, 0)
            return False
        if t_s - self._t_refused >= self.retry_s:
            return self._transmit(t_s, 0)
        return False
