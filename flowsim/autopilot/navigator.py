"""PX4's navigator, reduced to what a multicopter in a scene a few metres
across flies: the mission (its items and their execution in AUTO.MISSION),
the reposition target of Hold (DO_REPOSITION), and the "fly to a point"
setpoint that mission, reposition and return share.

Mirrors PX4 src/modules/navigator: mission.cpp / mission_block.cpp (item
reached: horizontal acceptance radius, NAV_MC_ALT_RAD, hold time; DO items
done at once; a takeoff work item before the first waypoint when the mission
starts on the ground), takeoff.cpp (acceptance), loiter.cpp (reposition).
PX4 flies jerk-limited trajectories (FlightTaskAuto); here the approach is
a velocity feed-forward at the cruise speed, limited so the vehicle can
brake at MPC_ACC_HOR, with the position loop closing the last metre.

Everything is world ENU, metres, seconds (vehicle time). Item coordinates
arrive already converted to ENU by the MAVLink face (flowsim.px4.mission).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .position_control import Setpoint

# MAV_CMD values of the items the mission executes (common.xml)
NAV_WAYPOINT = 16
NAV_RETURN_TO_LAUNCH = 20
NAV_LAND = 21
NAV_TAKEOFF = 22
DO_CHANGE_SPEED = 178
NAV_ITEMS = frozenset({NAV_WAYPOINT, NAV_RETURN_TO_LAUNCH, NAV_LAND, NAV_TAKEOFF})
SUPPORTED_ITEMS = NAV_ITEMS | {DO_CHANGE_SPEED}

# the last metre is closed by the position loop alone (no velocity feed-forward)
_POSITION_LOOP_RANGE_M = 1.0


@dataclass
class MissionItem:
    """One item as it came over MAVLink (kept for download) plus its target
    in world ENU (NaN where the item leaves a coordinate to the vehicle)."""

    seq: int
    frame: int
    command: int
    autocontinue: int
    params: tuple[float, float, float, float]
    x: float  # as on the wire: degrees*1e7 (MISSION_ITEM_INT) or degrees
    y: float
    z: float
    target_enu_m: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


def goto_setpoint(pos_enu_m, target_enu_m, speed_m_s: float, acc_m_s2: float, yaw_rad: float) -> Setpoint:
    """Fly straight to ``target_enu_m`` (its z NaN: keep the current height):
    velocity along the line at ``speed_m_s``, slowed so the vehicle can stop
    at ``acc_m_s2``; inside the last metre the position loop alone."""
    pos = np.asarray(pos_enu_m, dtype=float)
    tgt = np.array(target_enu_m, dtype=float)
    if not math.isfinite(tgt[2]):
        tgt[2] = pos[2]
    sp = Setpoint.hold(tgt, yaw_rad)
    d = tgt[:2] - pos[:2]
    dist = float(np.hypot(d[0], d[1]))
    if dist > _POSITION_LOOP_RANGE_M:
        v = min(speed_m_s, math.sqrt(2.0 * acc_m_s2 * (dist - 0.5 * _POSITION_LOOP_RANGE_M)))
        sp.pos_enu_m[:2] = math.nan
        sp.vel_enu_m_s[:2] = v * d / dist
    return sp


class Mission:
    """The stored mission and its progress (PX4 navigator Mission)."""

    def __init__(self) -> None:
        self.items: list[MissionItem] = []
        self.current = 0
        self.finished = False
        self.reached: list[int] = []  # seqs reached since the face last sent MISSION_ITEM_REACHED
        self.current_changed = True  # the face sends MISSION_CURRENT at once
        self._item_start_t: float | None = None
        self._arrived_t: float | None = None
        self._climb_first = False
        self._land_xy: np.ndarray | None = None

    @property
    def valid(self) -> bool:
        return bool(self.items)

    def replace(self, items: list[MissionItem]) -> None:
        self.items = list(items)
        self.set_current(0)

    def clear(self) -> None:
        self.replace([])

    def set_current(self, seq: int) -> bool:
        if self.items and not 0 <= seq < len(self.items):
            return False
        self.current = seq if self.items else 0
        self.finished = False
        self._item_start_t = None
        self.current_changed = True
        return True

    def pop_reached(self) -> list[int]:
        r, self.reached = self.reached, []
        return r

    # ----- execution -----
    def _advance(self, t_s: float) -> None:
        self.reached.append(self.current)
        if self.current + 1 >= len(self.items):
            self.finished = True
        else:
            self.current += 1
        self._item_start_t = None
        self.current_changed = True

    def step(self, t_s: float, pos_enu_m, landed: bool, p, home_enu_m, hold_enu_m, yaw_rad: float,
             cruise_m_s: float) -> tuple[Setpoint, str | None, float]:
        """The setpoint of the current item at ``t_s``; returns (setpoint,
        request, cruise speed) where request is None, "land" (a land item
        is descending), "rtl" (an RTL item: the commander switches to
        Return, as PX4's navigator does) or "done" (the mission finished:
        hold where it ended)."""
        pos = np.asarray(pos_enu_m, dtype=float)
        while not self.finished:
            it = self.items[self.current]
            if it.command == DO_CHANGE_SPEED:
                # param2: speed in m/s, -1 (or any value <= 0): no change (PX4 mission_block)
                if math.isfinite(it.params[1]) and it.params[1] > 0:
                    cruise_m_s = float(it.params[1])
                self._advance(t_s)
                continue
            if it.command == NAV_RETURN_TO_LAUNCH:
                self._advance(t_s)
                return Setpoint.hold(hold_enu_m, yaw_rad), "rtl", cruise_m_s
            break
        if self.finished:
            return Setpoint.hold(hold_enu_m, yaw_rad), "done", cruise_m_s
        it = self.items[self.current]
        if self._item_start_t is None:
            self._item_start_t = t_s
            self._arrived_t = None
            # PX4 mission.cpp: started on the ground, the vehicle first takes off
            # vertically to the item's altitude (its takeoff work item)
            self._climb_first = landed and it.command == NAV_WAYPOINT
            self._land_xy = None
        tgt = it.target_enu_m.copy()
        alt_rad = p["NAV_MC_ALT_RAD"]
        yaw = it.params[3] if it.command == NAV_WAYPOINT and math.isfinite(it.params[3]) else math.nan
        yaw_sp = yaw_rad if not math.isfinite(yaw) else yaw
        if it.command == NAV_TAKEOFF:
            tgt[:2] = hold_enu_m[:2]
            takeoff_above_home = tgt[2] - home_enu_m[2]
            rad = alt_rad if not 0 < takeoff_above_home < alt_rad else takeoff_above_home / 2.0
            if pos[2] > tgt[2] - rad:
                self._advance(t_s)
            return Setpoint.hold(tgt, yaw_sp), None, cruise_m_s
        if it.command == NAV_LAND:
            if self._land_xy is None:
                self._land_xy = tgt[:2].copy() if np.all(np.isfinite(tgt[:2])) else pos[:2].copy()
            horiz = float(np.hypot(*(self._land_xy - pos[:2])))
            if horiz > p["NAV_ACC_RAD"] and not landed:
                return goto_setpoint(pos, [*self._land_xy, pos[2]], cruise_m_s, p["MPC_ACC_HOR"], yaw_sp), None, cruise_m_s
            if landed and t_s - self._item_start_t > 1.0:
                self._advance(t_s)
                return Setpoint.hold(pos, yaw_sp), "done", cruise_m_s
            sp = Setpoint.hold([*self._land_xy, pos[2]], yaw_sp)
            sp.pos_enu_m[2] = math.nan
            sp.vel_enu_m_s[2] = -p["MPC_LAND_SPEED"]
            return sp, "land", cruise_m_s
        # NAV_WAYPOINT: param1 hold time (s), param2 acceptance radius (m; <= 0: NAV_ACC_RAD)
        if not np.all(np.isfinite(tgt[:2])):
            tgt[:2] = pos[:2]
        if not math.isfinite(tgt[2]):
            tgt[2] = pos[2]
        if self._climb_first:
            if pos[2] > tgt[2] - alt_rad:
                self._climb_first = False
            else:
                return Setpoint.hold([*hold_enu_m[:2], tgt[2]], yaw_rad), None, cruise_m_s
        acc_rad = it.params[1] if math.isfinite(it.params[1]) and it.params[1] > 0 else p["NAV_ACC_RAD"]
        horiz = float(np.hypot(*(tgt[:2] - pos[:2])))
        if self._arrived_t is None and horiz < acc_rad and abs(tgt[2] - pos[2]) < alt_rad:
            self._arrived_t = t_s
        hold_s = it.params[0] if math.isfinite(it.params[0]) and it.params[0] > 0 else 0.0
        if self._arrived_t is not None and t_s - self._arrived_t >= hold_s:
            self._advance(t_s)
            if not self.finished:
                return self.step(t_s, pos, landed, p, home_enu_m, tgt, yaw_sp, cruise_m_s)
            return Setpoint.hold(tgt, yaw_sp), "done", cruise_m_s
        return goto_setpoint(pos, tgt, cruise_m_s, p["MPC_ACC_HOR"], yaw_sp), None, cruise_m_s
