"""The MAVLink mission microservice as PX4 implements it
(src/modules/mavlink/mavlink_mission.cpp, MavlinkMissionManager), for the
simulated vehicle: the stored plans (mission, fence, rally) and the transfer
state machine for upload, download and clear, with PX4's timeouts and
retries.

Pure: no sockets, no clock, no files.  Every entry point takes the vehicle
time (us) and returns the messages to send (pymavlink objects, addressed to
the transfer's partner); the bridge sends them.  What the vehicle flies is
the mission store (`plans[MISSION]` and `current`), read by
sim_bridge.navigator.

Items are kept as PX4 keeps them after parsing: geographic positions in
degrees (MISSION_ITEM_INT's degE7 and MISSION_ITEM's float degrees alike),
the altitude with its frame.  They are converted to the local frame in one
place, sim_bridge.navigator.item_target (through streams.global_to_ned).

Departures: one transfer at a time for all partners, as PX4 has (a second
partner is refused with MAV_MISSION_DENIED while one is under way); items
are checked on arrival (check_item), as PX4's parse_mavlink_mission_item and
its feasibility checker do, and a bad one ends the upload with a MISSION_ACK
naming the problem, plus a STATUSTEXT (returned in `say`).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as M  # noqa: E402  (the dialect streams uses; streams imports vehicle)

# MAV_MISSION_TYPE
MISSION, FENCE, RALLY, ALL = 0, 1, 2, 255
TYPE_NAMES = {MISSION: "mission", FENCE: "fence", RALLY: "rally"}
# MAV_MISSION_RESULT
ACCEPTED, ERROR, UNSUPPORTED_FRAME, UNSUPPORTED, NO_SPACE, INVALID = 0, 1, 2, 3, 4, 5
INVALID_PARAM1, INVALID_PARAM2, INVALID_PARAM3, INVALID_PARAM4 = 6, 7, 8, 9
INVALID_PARAM5_X, INVALID_PARAM6_Y, INVALID_PARAM7 = 10, 11, 12
INVALID_SEQUENCE, DENIED, OPERATION_CANCELLED = 13, 14, 15

# MAV_FRAME of a mission item
FRAME_GLOBAL, FRAME_MISSION, FRAME_GLOBAL_REL, FRAME_GLOBAL_INT, FRAME_GLOBAL_REL_INT = 0, 2, 3, 5, 6
GLOBAL_FRAMES = (FRAME_GLOBAL, FRAME_GLOBAL_INT)            # altitude AMSL
RELATIVE_FRAMES = (FRAME_GLOBAL_REL, FRAME_GLOBAL_REL_INT)  # altitude above home
# MAV_CMD of the items flown (sim_bridge.navigator)
NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_RTL, NAV_LAND, NAV_TAKEOFF = 16, 17, 19, 20, 21, 22
DO_JUMP, DO_CHANGE_SPEED, DO_SET_HOME = 177, 178, 179
NAV_WITH_POSITION = (NAV_WAYPOINT, NAV_LOITER_UNLIM, NAV_LOITER_TIME, NAV_LAND, NAV_TAKEOFF)
NAV_ITEMS = NAV_WITH_POSITION + (NAV_RTL,)
# DO / condition items PX4 takes in a mission (src/modules/mavlink/mavlink_mission.cpp,
# parse_mavlink_mission_item, the commands passed through to the navigator) that
# change nothing here: they are marked reached when their turn comes, as PX4 marks them.
# 93 NAV_DELAY is left out (it would have to wait), 177 DO_JUMP too (not implemented).
DO_ITEMS = frozenset({DO_CHANGE_SPEED, DO_SET_HOME, 112, 114, 115, 176, 183, 184, 189, 194, 195, 196, 197, 200,
                      201, 202, 203, 204, 205, 206, 208, 211, 214, 216, 530, 531, 532, 1000, 1001, 2000, 2001,
                      2003, 2004, 2005, 2500, 2501, 3000, 5000, 5001, 5002, 5003, 5004, 5100, 5101, 5200})
MAX_ITEMS = 1000                # a bound on one plan (PX4's dataman holds some hundreds)
# PX4 (src/modules/mavlink/mavlink_mission.h): a transfer gives up after
# MAVLINK_MISSION_PROTOCOL_TIMEOUT_DEFAULT of silence, and re-sends its last
# request after MAVLINK_MISSION_RETRY_TIMEOUT_DEFAULT without an answer
ACTION_TIMEOUT_US = 5_000_000
RETRY_TIMEOUT_US = 250_000


@dataclass(frozen=True)
class Item:
    """One mission item as stored (degrees, the altitude in its frame)."""
    seq: int
    frame: int
    command: int
    params: tuple              # param1..param4
    lat: float                 # deg (NaN: not given)
    lon: float
    alt: float                 # m, AMSL or above home (frame)
    autocontinue: int = 1
    mission_type: int = MISSION

    def as_item_int(self, target_system: int, target_component: int, current: int):
        x = int(round(self.lat * 1e7)) if math.isfinite(self.lat) else 0
        y = int(round(self.lon * 1e7)) if math.isfinite(self.lon) else 0
        frame = {FRAME_GLOBAL: FRAME_GLOBAL_INT, FRAME_GLOBAL_REL: FRAME_GLOBAL_REL_INT}.get(self.frame, self.frame)
        return M.MAVLink_mission_item_int_message(target_system, target_component, self.seq, frame, self.command,
                                                  int(current), self.autocontinue, *self.params, x, y, self.alt,
                                                  self.mission_type)

    def as_item(self, target_system: int, target_component: int, current: int):
        frame = {FRAME_GLOBAL_INT: FRAME_GLOBAL, FRAME_GLOBAL_REL_INT: FRAME_GLOBAL_REL}.get(self.frame, self.frame)
        lat = self.lat if math.isfinite(self.lat) else 0.0
        lon = self.lon if math.isfinite(self.lon) else 0.0
        return M.MAVLink_mission_item_message(target_system, target_component, self.seq, frame, self.command,
                                              int(current), self.autocontinue, *self.params, lat, lon, self.alt,
                                              self.mission_type)


def item_from_msg(msg) -> Item:
    """MISSION_ITEM_INT (degE7) or MISSION_ITEM (float degrees) -> Item."""
    if msg.get_type() == "MISSION_ITEM_INT":
        lat, lon = msg.x / 1e7, msg.y / 1e7
    else:
        lat, lon = float(msg.x), float(msg.y)
    return Item(int(msg.seq), int(msg.frame), int(msg.command),
                (float(msg.param1), float(msg.param2), float(msg.param3), float(msg.param4)),
                lat, lon, float(msg.z), int(msg.autocontinue), int(getattr(msg, "mission_type", 0)))


def check_item(it: Item) -> tuple[int, str] | None:
    """Why PX4 would refuse a mission item (MAV_MISSION_RESULT, one line), or
    None.  Fence and rally items are taken as they come (nothing flies them
    here).  Mission: a command of NAV_ITEMS or DO_ITEMS; a position item in
    a global frame with a plausible latitude, longitude and altitude; a
    non-negative hold time (param1) and acceptance radius (param2) for a
    waypoint; DO_CHANGE_SPEED with a finite speed; no infinite parameter."""
    if it.mission_type != MISSION:
        return None
    c = it.command
    if c not in NAV_ITEMS and c not in DO_ITEMS:
        return UNSUPPORTED, f"Mission item {it.seq}: command {c} unsupported"
    for i, v in enumerate(it.params):
        if math.isinf(v):
            return INVALID_PARAM1 + i, f"Mission item {it.seq}: param{i + 1} infinite"
    if c in NAV_WITH_POSITION:
        if it.frame not in GLOBAL_FRAMES + RELATIVE_FRAMES:
            return UNSUPPORTED_FRAME, f"Mission item {it.seq}: frame {it.frame} unsupported"
        takeoff_or_land = c in (NAV_TAKEOFF, NAV_LAND)
        for v, lim, code, name in ((it.lat, 90.0, INVALID_PARAM5_X, "latitude"),
                                   (it.lon, 180.0, INVALID_PARAM6_Y, "longitude")):
            if math.isnan(v) and takeoff_or_land:
                continue                            # here (PX4 takes the current position)
            if not (math.isfinite(v) and abs(v) <= lim):
                return code, f"Mission item {it.seq}: {name} {v:g} invalid"
        if not math.isfinite(it.alt) and not (takeoff_or_land and math.isnan(it.alt)):
            return INVALID_PARAM7, f"Mission item {it.seq}: altitude {it.alt:g} invalid"
        if math.isfinite(it.alt) and not -1000.0 <= it.alt <= 10000.0:
            return INVALID_PARAM7, f"Mission item {it.seq}: altitude {it.alt:g} out of range"
        if c in (NAV_WAYPOINT, NAV_LOITER_TIME) and it.params[0] < 0:
            return INVALID_PARAM1, f"Mission item {it.seq}: hold time {it.params[0]:g} s"
        if c == NAV_WAYPOINT and it.params[1] < 0:
            return INVALID_PARAM2, f"Mission item {it.seq}: acceptance radius {it.params[1]:g}"
    if c == DO_CHANGE_SPEED and not math.isfinite(it.params[1]):
        return INVALID_PARAM2, f"Mission item {it.seq}: speed {it.params[1]:g}"
    return None


@dataclass
class Transfer:
    """An upload (GETLIST) or a download (SENDLIST) under way."""
    kind: str                  # "upload" or "download"
    mission_type: int
    count: int
    partner: tuple             # (system, component)
    seq: int = 0               # upload: the item wanted next
    items: list = field(default_factory=list)
    use_int: bool = True       # download: answer with ITEM_INT (else ITEM); upload: ask with REQUEST_INT
    last_sent: object = None   # the message a retry re-sends
    t_sent_us: int = 0
    t_heard_us: int = 0


class MissionProtocol:
    """The plans and the one transfer PX4's MavlinkMissionManager runs.

    handle(msg, now_us) and poll(now_us) return the messages to send;
    `say` collects (severity, text) STATUSTEXTs; `changed` is set when a
    mission-type plan was replaced or cleared (the navigator restarts it),
    `current_set` when MISSION_SET_CURRENT moved the current item."""

    def __init__(self):
        self.plans: dict[int, list[Item]] = {MISSION: [], FENCE: [], RALLY: []}
        self.current = 0                   # the mission's current item
        self.transfer: Transfer | None = None
        self.say: list[tuple[int, str]] = []
        self.changed = False
        self.current_set = False

    # ------------------------------------------------------------ helpers
    def _ack(self, partner, result: int, mission_type: int):
        return M.MAVLink_mission_ack_message(partner[0], partner[1], result, mission_type)

    def _refuse(self, partner, result: int, mission_type: int, why: str):
        self.say.append((4, why[:50]))
        return [self._ack(partner, result, mission_type)]

    def _request(self, t: Transfer):
        cls = M.MAVLink_mission_request_int_message if t.use_int else M.MAVLink_mission_request_message
        return cls(t.partner[0], t.partner[1], t.seq, t.mission_type)

    def _sent(self, t: Transfer, msg, now_us: int):
        t.last_sent, t.t_sent_us = msg, now_us
        return [msg]

    # ------------------------------------------------------------ messages
    def handle(self, msg, now_us: int) -> list:
        """A mission-protocol message addressed to this vehicle."""
        kind = msg.get_type()
        partner = (msg.get_srcSystem(), msg.get_srcComponent())
        mtype = int(getattr(msg, "mission_type", 0))
        if kind in ("MISSION_COUNT", "MISSION_CLEAR_ALL", "MISSION_REQUEST_LIST") and \
                mtype not in TYPE_NAMES and not (kind == "MISSION_CLEAR_ALL" and mtype == ALL):
            return self._refuse(partner, UNSUPPORTED, mtype, f"Mission type {mtype} unsupported")
        t = self.transfer
        busy = t is not None and now_us - t.t_heard_us < ACTION_TIMEOUT_US
        if t is not None and not busy:
            self.transfer = t = None                   # timed out long ago (poll ends it too)
        if kind == "MISSION_COUNT":
            if t is not None and (t.partner != partner or t.kind != "upload"):
                return self._refuse(partner, DENIED, mtype, "Mission transfer busy, denied")
            n = int(msg.count)
            if n > MAX_ITEMS:
                self.transfer = None
                return self._refuse(partner, NO_SPACE, mtype, f"Mission: {n} items, at most {MAX_ITEMS}")
            if n == 0:                                 # an empty plan: cleared at once (PX4)
                self.transfer = None
                self._store(mtype, [])
                return [self._ack(partner, ACCEPTED, mtype)]
            self.transfer = t = Transfer("upload", mtype, n, partner, t_heard_us=now_us)
            return self._sent(t, self._request(t), now_us)
        if kind in ("MISSION_ITEM_INT", "MISSION_ITEM"):
            if t is None or t.kind != "upload" or t.partner != partner:
                return []                              # PX4 ignores an item outside an upload
            if mtype != t.mission_type:
                return []
            seq = int(msg.seq)
            if seq != t.seq:
                # a repeat of the previous item (our request crossed it): ask again for the one wanted
                t.t_heard_us = now_us
                return self._sent(t, self._request(t), now_us) if seq < t.seq else []
            try:
                it = item_from_msg(msg)
            except (ValueError, TypeError, OverflowError) as e:
                self.transfer = None
                return self._refuse(partner, ERROR, mtype, f"Mission item {seq}: {e}")
            bad = check_item(it)
            if bad is not None:
                self.transfer = None
                return self._refuse(partner, bad[0], mtype, bad[1])
            t.items.append(it)
            if kind == "MISSION_ITEM":
                t.use_int = False                      # answer a legacy partner in kind (PX4's _int_mode)
            t.t_heard_us = now_us
            t.seq += 1
            if t.seq < t.count:
                return self._sent(t, self._request(t), now_us)
            self.transfer = None
            self._store(mtype, t.items)
            return [self._ack(partner, ACCEPTED, mtype)]
        if kind == "MISSION_REQUEST_LIST":
            if t is not None and t.partner != partner:
                return self._refuse(partner, DENIED, mtype, "Mission transfer busy, denied")
            items = self.plans[mtype]
            self.transfer = None
            if items:
                self.transfer = Transfer("download", mtype, len(items), partner, t_heard_us=now_us)
            return [M.MAVLink_mission_count_message(partner[0], partner[1], len(items), mtype)]
        if kind in ("MISSION_REQUEST_INT", "MISSION_REQUEST"):
            items = self.plans.get(mtype)
            seq = int(msg.seq)
            if items is None:
                return self._refuse(partner, UNSUPPORTED, mtype, f"Mission type {mtype} unsupported")
            if not 0 <= seq < len(items):
                self.transfer = None
                return self._refuse(partner, INVALID_SEQUENCE, mtype, f"Mission request {seq} of {len(items)}")
            if t is not None and t.kind == "download":
                t.t_heard_us = now_us
            it = items[seq]
            cur = int(mtype == MISSION and seq == self.current)
            if kind == "MISSION_REQUEST_INT":
                return [it.as_item_int(partner[0], partner[1], cur)]
            return [it.as_item(partner[0], partner[1], cur)]
        if kind == "MISSION_ACK":
            if t is not None and t.kind == "download" and t.partner == partner:
                self.transfer = None                   # the download is over
            return []
        if kind == "MISSION_CLEAR_ALL":
            if t is not None and t.partner != partner:
                return self._refuse(partner, DENIED, mtype, "Mission transfer busy, denied")
            self.transfer = None
            for k in ((MISSION, FENCE, RALLY) if mtype == ALL else (mtype,)):
                self._store(k, [])
            return [self._ack(partner, ACCEPTED, mtype)]
        if kind == "MISSION_SET_CURRENT":
            return self.set_current(int(msg.seq))
        return []

    def set_current(self, seq: int) -> list:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: PX4 answers with
        MISSION_CURRENT, or a STATUSTEXT if the item does not exist."""
        n = len(self.plans[MISSION])
        if not 0 <= seq < max(n, 1) or (n == 0 and seq != 0):
            self.say.append((4, f"Mission current {seq} out of range ({n} items)"))
            return []
        self.current = seq
        self.current_set = True
        return []

    def poll(self, now_us: int) -> list:
        """Retries and timeouts of the transfer under way (PX4's eventloop)."""
        t = self.transfer
        if t is None:
            return []
        if now_us - t.t_heard_us >= ACTION_TIMEOUT_US:
            self.transfer = None
            if t.kind == "upload":
                self.say.append((4, f"Mission upload timed out at item {t.seq}"))
                return [self._ack(t.partner, OPERATION_CANCELLED, t.mission_type)]
            return []
        if t.kind == "upload" and t.last_sent is not None and now_us - t.t_sent_us >= RETRY_TIMEOUT_US:
            return self._sent(t, self._request(t), now_us)
        return []

    def _store(self, mtype: int, items: list) -> None:
        self.plans[mtype] = list(items)
        if mtype == MISSION:
            self.current = 0
            self.changed = True

    def mission(self) -> list[Item]:
        return self.plans[MISSION]
