"""The MAVLink mission protocol as PX4's mavlink_mission.cpp speaks it.

Upload (MISSION_COUNT -> MISSION_REQUEST_INT per item -> MISSION_ACK),
download (MISSION_REQUEST_LIST -> MISSION_COUNT, MISSION_REQUEST(_INT) ->
MISSION_ITEM(_INT)), MISSION_CLEAR_ALL, MISSION_SET_CURRENT; MISSION_CURRENT
and MISSION_ITEM_REACHED go out from the face (:mod:`.server`). Items are
checked as PX4's feasibility checker checks them: an item flowsim cannot fly
is refused with MAV_MISSION_UNSUPPORTED and a STATUSTEXT, a coordinate that
is not a finite latitude/longitude with MAV_MISSION_INVALID_PARAM5_X/6_Y.
Geofence and rally uploads get MAV_MISSION_UNSUPPORTED (PX4 stores them;
flowsim has neither), their downloads an empty list.

Protocol timeouts are wall clock, as PX4's (hrt): a missing item is asked
for again every MISSION_RETRY_S and the transfer given up after
MISSION_TIMEOUT_S (PX4 MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT and
MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT).
"""
from __future__ import annotations

import logging
import math
import time

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from flightcore import frames

from ..autopilot import navigator as nav
from . import streams

log = logging.getLogger("flowsim.px4.mission")
M = mavlink

MISSION_RETRY_S = 0.25
MISSION_TIMEOUT_S = 5.0
MAX_ITEMS = 500  # PX4 (DM_KEY_WAYPOINTS_OFFBOARD) stores up to 500 on SITL's data manager

_GLOBAL_FRAMES = {M.MAV_FRAME_GLOBAL, M.MAV_FRAME_GLOBAL_INT}
_RELATIVE_FRAMES = {M.MAV_FRAME_GLOBAL_RELATIVE_ALT, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT}


def item_target_enu(frame: int, command: int, x_deg: float, y_deg: float, z_m: float,
                    origin_enu_m: np.ndarray, home_enu_m: np.ndarray) -> tuple[np.ndarray | None, int]:
    """World ENU target of an item, or (None, MAV_MISSION_RESULT) if it cannot
    be flown. A latitude/longitude of 0/0 or NaN on a takeoff or land item
    means "here" (NaN in the target)."""
    tgt = np.full(3, np.nan)
    if command == nav.DO_CHANGE_SPEED:
        return tgt, M.MAV_MISSION_ACCEPTED
    if command == nav.NAV_RETURN_TO_LAUNCH:
        return tgt, M.MAV_MISSION_ACCEPTED
    if frame not in _GLOBAL_FRAMES | _RELATIVE_FRAMES:
        return None, M.MAV_MISSION_UNSUPPORTED_FRAME
    here_ok = command in (nav.NAV_TAKEOFF, nav.NAV_LAND)
    no_xy = (not math.isfinite(x_deg) or not math.isfinite(y_deg)) or (x_deg == 0 and y_deg == 0)
    if no_xy and not here_ok:
        return None, M.MAV_MISSION_INVALID_PARAM5_X
    if not no_xy:
        if not -90 <= x_deg <= 90:
            return None, M.MAV_MISSION_INVALID_PARAM5_X
        if not -180 <= y_deg <= 180:
            return None, M.MAV_MISSION_INVALID_PARAM6_Y
    if not math.isfinite(z_m) or abs(z_m) > 10000:
        if command != nav.NAV_LAND:
            return None, M.MAV_MISSION_INVALID_PARAM7
        z_m = math.nan
    if frame in _RELATIVE_FRAMES:
        home_amsl = streams.HOME_ALT_AMSL_M + float(home_enu_m[2] - origin_enu_m[2])
        alt_amsl = home_amsl + z_m
    else:
        alt_amsl = z_m
    if not no_xy:
        n, e, d = streams.geodetic_to_ned(x_deg, y_deg, alt_amsl if math.isfinite(alt_amsl) else streams.HOME_ALT_AMSL_M)
        tgt[:2] = (frames.ned_to_enu(np.array([n, e, d])) + origin_enu_m)[:2]
    if math.isfinite(alt_amsl) and command != nav.NAV_LAND:
        tgt[2] = origin_enu_m[2] + (alt_amsl - streams.HOME_ALT_AMSL_M)
    return tgt, M.MAV_MISSION_ACCEPTED


class MissionProtocol:
    """One face's mission transfers (PX4: one MavlinkMissionManager, shared
    state, a transfer with one partner at a time)."""

    def __init__(self, face):
        self.face = face
        self.state = "idle"  # "idle" or "receiving"
        self._count = 0
        self._next = 0
        self._items: list[nav.MissionItem] = []
        self._partner = None  # (link, sysid, compid)
        self._int_mode = True
        self._last_tx = 0.0
        self._started = 0.0

    @property
    def mission(self) -> nav.Mission:
        return self.face.sim.commander.mission

    def _ack(self, link, msg, result: int, mission_type: int = M.MAV_MISSION_TYPE_MISSION) -> None:
        link.send(M.MAVLink_mission_ack_message(msg.get_srcSystem(), msg.get_srcComponent(), result, mission_type))

    def _request(self) -> None:
        link, sysid, compid = self._partner
        cls = M.MAVLink_mission_request_int_message if self._int_mode else M.MAVLink_mission_request_message
        link.send(cls(sysid, compid, self._next, M.MAV_MISSION_TYPE_MISSION))
        self._last_tx = time.monotonic()

    def tick(self) -> None:
        """Ask again for a missing item; give a stalled transfer up."""
        if self.state != "receiving":
            return
        now = time.monotonic()
        if now - self._started > MISSION_TIMEOUT_S + MISSION_RETRY_S * self._count:
            link, sysid, compid = self._partner
            log.warning("mission upload from system %d timed out at item %d of %d", sysid, self._next, self._count)
            link.send(M.MAVLink_mission_ack_message(sysid, compid, M.MAV_MISSION_OPERATION_CANCELLED,
                                                    M.MAV_MISSION_TYPE_MISSION))
            self.state = "idle"
        elif now - self._last_tx > MISSION_RETRY_S:
            self._request()

    def handle(self, link, msg) -> bool:
        """A mission-protocol message; False if ``msg`` is not one."""
        t = msg.get_type()
        mt = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        if t == "MISSION_COUNT":
            if mt != M.MAV_MISSION_TYPE_MISSION:
                self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED, mt)
            elif msg.count == 0:
                self.mission.clear()
                self.state = "idle"
                self._ack(link, msg, M.MAV_MISSION_ACCEPTED)
            elif msg.count > MAX_ITEMS:
                self._ack(link, msg, M.MAV_MISSION_NO_SPACE)
            elif self.state == "receiving" and self._partner[1] != msg.get_srcSystem():
                self._ack(link, msg, M.MAV_MISSION_DENIED)  # PX4: busy with another partner
            else:
                self.state = "receiving"
                self._count, self._next, self._items = int(msg.count), 0, []
                self._partner = (link, msg.get_srcSystem(), msg.get_srcComponent())
                self._int_mode = True
                self._started = time.monotonic()
                self._request()
        elif t in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            self._item(link, msg, t == "MISSION_ITEM_INT")
        elif t in ("MISSION_REQUEST_LIST",):
            n = len(self.mission.items) if mt == M.MAV_MISSION_TYPE_MISSION else 0
            link.send(M.MAVLink_mission_count_message(msg.get_srcSystem(), msg.get_srcComponent(), n, mt))
        elif t in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            self._send_item(link, msg, t == "MISSION_REQUEST_INT")
        elif t == "MISSION_CLEAR_ALL":
            if mt in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL):
                self.mission.clear()
            self._ack(link, msg, M.MAV_MISSION_ACCEPTED, mt)
        elif t == "MISSION_SET_CURRENT":
            if not self.mission.set_current(int(msg.seq)):
                # mavlink_mission.cpp handle_mission_set_current: send_statustext_critical
                self.face.statustext(link, M.MAV_SEVERITY_CRITICAL, "WPM: WP CURR CMD: Not in list\t")
        elif t == "MISSION_ACK":
            pass  # the end of a download
        else:
            return False
        return True

    def _item(self, link, msg, is_int: bool) -> None:
        if self.state != "receiving" or msg.get_srcSystem() != self._partner[1]:
            return  # PX4 ignores items outside a transfer
        if getattr(msg, "mission_type", 0) != M.MAV_MISSION_TYPE_MISSION:
            return
        if msg.seq != self._next:
            if msg.seq < self._next:
                self._request()  # a repeat: ask for the one we need
            else:
                self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE)
                self.state = "idle"
            return
        self._int_mode = is_int
        x_deg = msg.x / 1e7 if is_int else float(msg.x)
        y_deg = msg.y / 1e7 if is_int else float(msg.y)
        if msg.command not in nav.SUPPORTED_ITEMS:
            # mavlink_mission.cpp handle_mission_item_both: an item parse_mavlink_mission_item
            # refuses gets one line that names neither the item nor the reason; flowsim's
            # reason goes to its log (PX4 accepts more commands than flowsim can fly)
            log.warning("mission item %d refused: command %d is not one flowsim flies", msg.seq, msg.command)
            self.face.statustext(link, M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item\t")
            self._ack(link, msg, M.MAV_MISSION_UNSUPPORTED)
            self.state = "idle"
            return
        params = (msg.param1, msg.param2, msg.param3, msg.param4)
        c = self.face.sim.commander
        tgt, result = item_target_enu(msg.frame, msg.command, x_deg, y_deg, float(msg.z),
                                      self.face.home_enu_m, c.home_enu_m)
        if tgt is None:
            # as above (PX4 refuses an unsupported frame here; a bad latitude/longitude only in
            # its feasibility check after the upload)
            log.warning("mission item %d refused: invalid coordinates or frame %d (MISSION_ACK %d)",
                        msg.seq, msg.frame, result)
            self.face.statustext(link, M.MAV_SEVERITY_CRITICAL, "IGN MISSION_ITEM: Invalid item\t")
            self._ack(link, msg, result)
            self.state = "idle"
            return
        self._items.append(nav.MissionItem(int(msg.seq), int(msg.frame), int(msg.command), int(msg.autocontinue),
                                           params, msg.x, msg.y, float(msg.z), tgt))
        self._next += 1
        if self._next < self._count:
            self._request()
            return
        self.mission.replace(self._items)
        self.state = "idle"
        self._ack(link, msg, M.MAV_MISSION_ACCEPTED)
        log.info("mission of %d items uploaded by system %d", len(self._items), msg.get_srcSystem())

    def _send_item(self, link, msg, as_int: bool) -> None:
        mt = getattr(msg, "mission_type", M.MAV_MISSION_TYPE_MISSION)
        items = self.mission.items if mt == M.MAV_MISSION_TYPE_MISSION else []
        if not 0 <= msg.seq < len(items):
            self._ack(link, msg, M.MAV_MISSION_INVALID_SEQUENCE, mt)
            return
        it = items[msg.seq]
        was_int = isinstance(it.x, int)
        if as_int:
            x = it.x if was_int else (int(round(it.x * 1e7)) if math.isfinite(it.x) else 0)
            y = it.y if was_int else (int(round(it.y * 1e7)) if math.isfinite(it.y) else 0)
            cls = M.MAVLink_mission_item_int_message
        else:
            x = it.x / 1e7 if was_int else it.x
            y = it.y / 1e7 if was_int else it.y
            cls = M.MAVLink_mission_item_message
        link.send(cls(msg.get_srcSystem(), msg.get_srcComponent(), it.seq, it.frame, it.command,
                      int(it.seq == self.mission.current), it.autocontinue, *it.params, x, y, it.z, mt))
