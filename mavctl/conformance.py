"""`mavctl conformance`: the same scripted scenarios against sim-bridge and a real PX4, diffed.

    mavctl conformance --px4-dir DIR [--speed F] [--scenarios a,b,...] --out DIR

Each scenario is one pymavlink script (a function of `Client`), written once
and run against both vehicles: sim-bridge (params/px4_sih.toml, PX4 SIH's
airframe, in real time x F, its own readiness wait) and a fresh real PX4
(mavctl.px4sitl.Px4Sitl, PX4_SIM_SPEED_FACTOR F).  The two run side by side,
each in its own thread, both from their boot.  Per scenario and vehicle it
records the modes the heartbeat showed, every COMMAND_ACK result, the
STATUSTEXTs, the landed state and armed state at the end, named outcome items
and timings in vehicle time (ATTITUDE.time_boot_ms: simulated time on both).

The diff: an outcome item (modes, ACKs, landed, armed, the scenario's own
items) is the same on both or it differs; a timing or rate agrees within 25 %
or not.  It writes conformance.md (scenario, item, PX4, sim-bridge, verdict)
and conformance.json, and exits 1 when an outcome differs that is not a
known, explained difference (KNOWN below, docs/conformance.md).

Scenarios, in the order they run (each starts and ends landed and disarmed):
readiness, takeoff_land, offboard, rtl, mission, params, streams.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path

SCENARIOS = ("readiness", "takeoff_land", "offboard", "rtl", "mission", "params", "streams")
TOLERANCE = 0.25                 # timings and rates agree within 25 %
PARAMS_FILE = "params/px4_sih.toml"
CLIENT_SYS, CLIENT_COMP = 245, 190   # MAVSDK's ids: a ground station / API on the offboard link

MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
AUTO_SUB = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND", 7: "RTGS", 8: "FOLLOW",
            9: "PRECLAND"}
RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
           5: "IN_PROGRESS", 6: "CANCELLED"}
LANDED = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}
CMD_NAMES = {400: "ARM_DISARM", 22: "NAV_TAKEOFF", 21: "NAV_LAND", 20: "NAV_RTL", 176: "DO_SET_MODE",
             192: "DO_REPOSITION", 300: "MISSION_START", 511: "SET_MESSAGE_INTERVAL", 512: "REQUEST_MESSAGE"}

# Differences measured and explained in docs/conformance.md: (scenario, item) -> why.  An outcome
# listed here does not make the run fail; it is still shown as it was measured.
_RTL_LANDING = ("PX4's landing after the RTL is bimodal: from 'RTL: land at destination' to 'Landing detected' "
                "took 17.0-17.6 s in 3 runs and 8.4 s in 1 (last waypoint to disarmed 16.3-29.8 s over 6 runs at "
                "speed 4-5, mean 24); sim-bridge's 24.6-24.9 s is at the mean")
_RTL_NEAR = ("from 5 m away PX4 begins its descent before it is home ('RTL: land at destination' 3.2-5.3 s "
             "after the ACK) and lands 1.3-2.0 m from home; sim-bridge flies home first (7.0-12.5 s) and lands "
             "there: ACK to disarmed 17.6-19.6 s on PX4, 23.0-29.2 s on sim-bridge over 3 runs")
_NO_STREAM = "sim-bridge does not send it (PX4's onboard link streams it by default; nothing of ours reads it)"
KNOWN: dict[tuple[str, str], str] = {
    ("takeoff_land", "land: ACK to ON_GROUND, s"):
        "PX4's own landing time varies from run to run (6.9-10.1 s over 5 runs at speed 4-5); sim-bridge's "
        "10.4 s is at the top of that spread: it lands from 2.56 m (PX4's estimate 2.1-2.4 m) and touches "
        "down 5.7-6.0 s after the ACK (PX4's estimate 4.1-4.7 s), then its land detector takes 4.3 s",
    ("takeoff_land", "land: ACK to disarmed, s"):
        "the same spread: PX4 9.3-12.5 s over 5 runs, sim-bridge 12.4 s",
    ("mission", "last waypoint to ON_GROUND, s"): _RTL_LANDING,
    ("mission", "last waypoint to disarmed, s"): _RTL_LANDING,
    ("rtl", "RTL: ACK to ON_GROUND, s"): _RTL_NEAR,
    ("rtl", "RTL: ACK to disarmed, s"): _RTL_NEAR,
    ("params", "integer PARAM encoding (AUTOPILOT_VERSION)"):
        "sim-bridge advertises PARAM_ENCODE_C_CAST and casts integers; PX4 advertises neither and sends "
        "them bytewise (the values are the same once decoded as advertised)",
    ("params", "MPC_THR_HOVER"): "sim-bridge has no such PARAM (its position controller knows the mass)",
    ("params", "NAV_DLL_ACT"): "sim-bridge has no data-link-loss failsafe, hence no NAV_DLL_ACT",
    ("streams", "default LOCAL_POSITION_NED, msg/s"):
        "(before px4_sih.toml took the px4 estimator) the paper's estimator's LOCAL_POSITION_NED is the 10 Hz "
        "GPS samples; the px4 estimator sends it at 30 Hz as PX4",
    ("offboard", "climb: ARM to 1.8 m (90 % of 2), s"):
        "judged on the truth, so it carries the estimator's height offset: both vehicles fly on their "
        "estimates, and px4_sih.toml's calibrated estimate wanders by EKF2's 0.24 m (std, z) with a random "
        "offset per seed, while SIH's noise is the same at every boot; with the paper's estimator "
        "sim-bridge took 7.05 s against PX4's 6.55 s, with the calibrated one 9.2 s against 6.19 s",
    ("mission", "ARM to last waypoint, s"):
        "PX4 flies the mission's legs more slowly (docs/px4-fidelity.md: 27-29 s against 17 s from start to "
        "the last waypoint); 21.4 s against 25.2 s before the estimate was calibrated, 17.7 s against 23.7 s "
        "after (the vehicle now flies its estimate)",
    ("streams", "default BATTERY_STATUS, msg/s"): _NO_STREAM,
    ("streams", "default VFR_HUD, msg/s"): _NO_STREAM,
    ("streams", "default ALTITUDE, msg/s"): _NO_STREAM,
}


class ConformanceError(RuntimeError):
    """A vehicle could not be started or a scenario could not run at all."""


def mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = MAIN.get(main, f"MAIN{main}")
    if main == 4:
        name += "." + AUTO_SUB.get(sub, str(sub))
    return name


def _dedup(seq) -> list:
    out = []
    for x in seq:
        if not out or out[-1] != x:
            out.append(x)
    return out


@dataclass
class Record:
    """What one scenario showed on one vehicle."""
    modes: list = field(default_factory=list)
    acks: list = field(default_factory=list)        # "CMD: RESULT", consecutive repeats collapsed
    texts: list = field(default_factory=list)       # (vehicle time s, text)
    items: dict = field(default_factory=dict)       # outcome items: compared for equality
    timings: dict = field(default_factory=dict)     # s of vehicle time: compared within 25 %
    rates: dict = field(default_factory=dict)       # msg/s: compared within 25 %
    info: dict = field(default_factory=dict)        # shown, not compared
    mode_times: list = field(default_factory=list)  # (vehicle time s, mode), in conformance.json only
    track: list = field(default_factory=list)       # (t, N, E, up, mode, armed) at 5 Hz, in conformance.json only
    landed: str | None = None
    armed_end: bool | None = None
    error: str | None = None

    def as_dict(self) -> dict:
        return {"modes": self.modes, "acks": _dedup(self.acks), "texts": self.texts, "items": self.items,
                "timings": self.timings, "rates": self.rates, "info": self.info, "landed": self.landed,
                "armed_end": self.armed_end, "error": self.error,
                "mode_times": self.mode_times, "track": self.track}


class ScenarioFailed(RuntimeError):
    pass


# ------------------------------------------------------------------------ the client
class Client:
    """A pymavlink client of one vehicle's offboard link: a reader thread keeps
    the vehicle's state and an inbox; the scenario scripts call its methods."""

    def __init__(self, conn, speed: float, name: str):
        from pymavlink.dialects.v20 import common as M
        self.M = M
        self.conn, self.speed, self.name = conn, float(speed), name
        self.lock = threading.Condition()
        self.send_lock = threading.Lock()
        self.t = None                    # vehicle time, s (ATTITUDE / SYSTEM_TIME time_boot_ms)
        self.sysid = None
        self.mode = None
        self.armed = None
        self.landed = None
        self.pos = None                  # LOCAL_POSITION_NED (x, y, z)
        self.gpos = None                 # GLOBAL_POSITION_INT (lat deg, lon deg, alt AMSL m, relative alt m)
        self.home = None
        self.capabilities = None
        self.mission_current = None
        self.z_ground = None
        self.counts: dict[str, int] = {}
        self.inbox: deque = deque(maxlen=2000)
        self.rec: Record | None = None
        self._chunks: dict[int, list] = {}
        self.stop = False
        self.setpoint = None             # (x, y, z, yaw) streamed while set
        self.reader = threading.Thread(target=self._read, daemon=True, name=f"conformance-{name}-read")
        self.sender = threading.Thread(target=self._send_loop, daemon=True, name=f"conformance-{name}-send")
        self.reader.start()
        self.sender.start()

    # ---- the link
    def send(self, msg) -> None:
        with self.send_lock:
            self.conn.mav.send(msg)

    def _send_loop(self):
        """Our HEARTBEAT at 1 Hz and the offboard setpoint at 20 Hz (vehicle time)."""
        M = self.M
        next_hb = 0.0
        while not self.stop:
            now = time.monotonic()
            try:
                if now >= next_hb:
                    self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
                    next_hb = now + 1.0 / self.speed
                sp = self.setpoint
                if sp is not None and self.sysid is not None:
                    x, y, z, yaw = sp
                    self.send(M.MAVLink_set_position_target_local_ned_message(
                        int((self.t or 0) * 1000), self.sysid, 1, M.MAV_FRAME_LOCAL_NED, 0x0DF8,
                        x, y, z, 0, 0, 0, 0, 0, 0, yaw, 0))
            except OSError:
                pass
            time.sleep(0.05 / self.speed)

    def _read(self):
        while not self.stop:
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.05)
            except (OSError, ValueError):
                continue
            if m is None:
                continue
            kind = m.get_type()
            if kind == "BAD_DATA":
                continue
            with self.lock:
                self.counts[kind] = self.counts.get(kind, 0) + 1
                self._take(m, kind)
                self.lock.notify_all()

    def _take(self, m, kind):
        if kind in ("ATTITUDE", "SYSTEM_TIME"):
            t = m.time_boot_ms / 1000.0
            if self.t is None or t > self.t:
                self.t = t
        elif kind == "HEARTBEAT":
            if m.autopilot == 12 and m.get_srcComponent() == 1:
                self.sysid = m.get_srcSystem()
                mode = mode_name(m.custom_mode)
                self.armed = bool(m.base_mode & 128)
                if self.rec is not None and (not self.rec.modes or self.rec.modes[-1] != mode):
                    self.rec.modes.append(mode)
                    self.rec.mode_times.append((round(self.t or 0.0, 2), mode))
                self.mode = mode
        elif kind == "EXTENDED_SYS_STATE":
            self.landed = LANDED.get(m.landed_state, str(m.landed_state))
        elif kind == "LOCAL_POSITION_NED":
            self.pos = (m.x, m.y, m.z)
            if self.rec is not None and self.t is not None and (
                    not self.rec.track or self.t - self.rec.track[-1][0] >= 0.2):
                up = (self.z_ground - m.z) if self.z_ground is not None else -m.z
                self.rec.track.append((round(self.t, 2), round(m.x, 2), round(m.y, 2), round(up, 2), self.mode,
                                       self.armed))
        elif kind == "MISSION_CURRENT":
            self.mission_current = m.seq
        elif kind == "AUTOPILOT_VERSION":
            self.capabilities = m.capabilities
        elif kind == "GLOBAL_POSITION_INT":
            self.gpos = (m.lat / 1e7, m.lon / 1e7, m.alt / 1000.0, m.relative_alt / 1000.0)
        elif kind == "HOME_POSITION":
            self.home = (m.latitude / 1e7, m.longitude / 1e7, m.altitude / 1000.0)
        elif kind == "STATUSTEXT":
            text = self._statustext(m)
            if text is not None and self.rec is not None:
                self.rec.texts.append((round(self.t or 0.0, 2), text))
                self.inbox.append(("TEXT", text))
            return
        if kind in ("COMMAND_ACK", "PARAM_VALUE", "MISSION_REQUEST", "MISSION_REQUEST_INT", "MISSION_ACK",
                    "MISSION_ITEM_REACHED"):
            self.inbox.append((kind, m))

    def _statustext(self, m) -> str | None:
        raw = m.text
        text = raw.decode(errors="replace") if isinstance(raw, (bytes, bytearray)) else str(raw)
        text = text.split("\0")[0].rstrip()      # PX4 ends each text with a tab
        sid = getattr(m, "id", 0) or 0
        if sid == 0:
            return text
        parts = self._chunks.setdefault(sid, [])
        parts.append(text)
        if len(text) < 50:
            del self._chunks[sid]
            return "".join(parts)
        return None

    def close(self):
        self.stop = True
        self.setpoint = None
        self.reader.join(1.0)
        self.sender.join(1.0)
        try:
            self.conn.close()
        except OSError:
            pass

    # ---- waiting, in vehicle time
    def now(self) -> float:
        return self.t or 0.0

    def wait(self, pred, timeout_s: float) -> bool:
        """Until pred() (under the state lock) or timeout_s of vehicle time (and a
        generous wall bound, should the vehicle's clock stall)."""
        t_end = None
        wall_end = time.monotonic() + timeout_s / self.speed * 3.0 + 5.0
        with self.lock:
            while True:
                if pred():
                    return True
                if self.t is not None:
                    t_end = self.t + timeout_s if t_end is None else t_end
                    if self.t >= t_end:
                        return False
                if time.monotonic() > wall_end:
                    return False
                self.lock.wait(0.02)

    def sleep(self, s: float) -> None:
        self.wait(lambda: False, s)

    def take(self, kind: str, match, timeout_s: float):
        """The first inbox message of this kind for which match(m) holds (removed), or None."""
        found = []

        def look():
            for i, (k, m) in enumerate(self.inbox):
                if k == kind and match(m):
                    found.append(m)
                    del self.inbox[i]
                    return True
            return False
        return found[0] if self.wait(look, timeout_s) else None

    # ---- commands
    def command(self, cmd: int, *params, record: bool = True, tries: int = 3, use_int=None) -> str:
        """COMMAND_LONG (or COMMAND_INT with use_int=(frame, x, y, z)) to the vehicle;
        the COMMAND_ACK's result name (NO_ACK after `tries` 1-s waits)."""
        M = self.M
        p = [float(x) for x in params] + [0.0] * (7 - len(params))
        result = "NO_ACK"
        for attempt in range(tries):
            if use_int is not None:
                frame, x, y, z = use_int
                msg = M.MAVLink_command_int_message(self.sysid, 1, frame, cmd, 0, 0, *p[:4], x, y, z)
            else:
                msg = M.MAVLink_command_long_message(self.sysid, 1, cmd, attempt, *p)
            self.send(msg)
            ack = self.take("COMMAND_ACK", lambda m: m.command == cmd and m.result != 5, 1.0)
            if ack is not None:
                result = RESULTS.get(ack.result, str(ack.result))
                break
        if record and self.rec is not None:
            self.rec.acks.append(f"{CMD_NAMES.get(cmd, cmd)}: {result}")
        return result

    def arm(self, on: bool = True, force: bool = False, record: bool = True) -> str:
        return self.command(400, 1.0 if on else 0.0, 21196.0 if force else 0.0, record=record)

    def set_mode(self, main: int, sub: int = 0) -> str:
        return self.command(176, 1.0, float(main), float(sub))

    def text_after(self, t0: float, needle: str) -> str | None:
        for t, text in (self.rec.texts if self.rec else []):
            if t >= t0 - 0.05 and needle.lower() in text.lower():
                return text
        return None

    def alt(self) -> float:
        if self.pos is None or self.z_ground is None:
            return 0.0
        return self.z_ground - self.pos[2]

    # ---- common steps
    def ready_on_ground(self, timeout_s: float = 40.0) -> None:
        """Landed and disarmed, in Hold (switched to, unrecorded, should an earlier scenario
        have left another mode); remembers the estimate's height on the ground."""
        if not self.wait(lambda: self.armed is False and self.pos is not None and self.t is not None, timeout_s):
            raise ScenarioFailed("not disarmed on the ground")
        if self.mode != "AUTO.LOITER":
            self.command(176, 1.0, 4.0, 3.0, record=False)
            self.wait(lambda: self.mode == "AUTO.LOITER", 2.0)
            if self.rec is not None:
                self.rec.modes[:] = [self.mode]
                self.rec.mode_times[:] = [(round(self.now(), 2), self.mode)]
        self.z_ground = self.pos[2]

    def takeoff(self, timeout_s: float = 20.0, alt_m: float = 2.0) -> tuple[str, str, float | None]:
        """ARM, NAV_TAKEOFF to MIS_TAKEOFF_ALT (2.5 m); (arm result, takeoff result, s from the
        takeoff's ACK until alt_m: 80 %, since PX4's estimate levels off at 2.3 m)."""
        self.ready_on_ground()
        a = self.arm()
        r = self.command(22, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        t0 = self.now()
        ok = self.wait(lambda: self.alt() >= alt_m, timeout_s)
        return a, r, (self.now() - t0) if ok else None

    def wait_disarmed(self, timeout_s: float) -> tuple[float | None, float | None]:
        """(s until EXTENDED_SYS_STATE said ON_GROUND, s until disarmed), from now."""
        t0 = self.now()
        t_landed = [None]

        def done():
            if t_landed[0] is None and self.landed == "ON_GROUND":
                t_landed[0] = self.now() - t0
            return self.armed is False
        ok = self.wait(done, timeout_s)
        return t_landed[0], (self.now() - t0) if ok else None

    def end(self) -> None:
        if self.rec is not None:
            self.rec.landed = self.landed
            self.rec.armed_end = self.armed


# ------------------------------------------------------------------------ the scenarios
def _r(x, nd=2):
    return None if x is None else round(float(x), nd)


def sc_readiness(c: Client, rec: Record) -> None:
    """From boot: ARM every 0.2 s (vehicle time) until it is accepted."""
    if not c.wait(lambda: c.sysid is not None and c.t is not None, 30.0):
        raise ScenarioFailed("no heartbeat and ATTITUDE from the vehicle")
    first = None
    t_ok = None
    results = []
    t_start = c.now()
    while c.now() - t_start < 30.0:
        r = c.arm()
        results.append(r)
        if r == "ACCEPTED":
            t_ok = c.now()
            break
        first = first or (r, c.now())
        c.sleep(0.2)
    rec.items["ARM before ready"] = first[0] if first else "(accepted at once)"
    c.sleep(0.3)
    rec.items["its STATUSTEXT"] = c.text_after(0.0, "Arming denied") or "(none)"
    rec.items["ARM once ready"] = results[-1] if results else "NO_ACK"
    rec.timings["ARM first accepted (vehicle time)"] = _r(t_ok)
    rec.info["ARM refusals"] = len(results) - (1 if t_ok else 0)
    rec.info["first ARM sent at"] = _r(t_start)
    if t_ok is not None:
        rec.items["DISARM on the ground"] = c.arm(False)
        c.wait(lambda: c.armed is False, 3.0)
    c.end()


def sc_takeoff_land(c: Client, rec: Record) -> None:
    """ARM, NAV_TAKEOFF (MIS_TAKEOFF_ALT), DISARM in the air (denied), NAV_LAND."""
    a, r, t_alt = c.takeoff()
    rec.items["ARM"], rec.items["NAV_TAKEOFF"] = a, r
    rec.timings["takeoff: ACK to 2 m (80 % of 2.5)"] = _r(t_alt)
    c.wait(lambda: c.mode != "AUTO.TAKEOFF", 10.0)
    rec.items["mode after takeoff"] = c.mode
    c.sleep(1.0)
    t0 = c.now()
    rec.items["DISARM in the air"] = c.arm(False)
    c.sleep(0.5)
    rec.items["its STATUSTEXT"] = c.text_after(t0, "Disarming denied") or "(none)"
    rec.items["armed after it"] = c.armed
    rec.items["NAV_LAND"] = c.command(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    t_landed, t_disarmed = c.wait_disarmed(40.0)
    rec.timings["land: ACK to ON_GROUND"] = _r(t_landed)
    rec.timings["land: ACK to disarmed"] = _r(t_disarmed)
    c.end()


def sc_offboard(c: Client, rec: Record) -> None:
    """Position setpoints at 20 Hz, DO_SET_MODE offboard, ARM, hold 2 m for 3 s; then the
    setpoints stop: how long until the vehicle leaves OFFBOARD, and for which mode."""
    c.ready_on_ground()
    x0, y0, _ = c.pos
    c.setpoint = (x0, y0, c.z_ground - 2.0, math.nan)
    c.sleep(0.5)
    rec.items["DO_SET_MODE offboard"] = c.set_mode(6)
    rec.items["heartbeat shows OFFBOARD"] = c.wait(lambda: c.mode == "OFFBOARD", 3.0)
    rec.items["ARM"] = c.arm()
    t0 = c.now()
    ok = c.wait(lambda: c.alt() >= 1.8, 15.0)
    rec.timings["climb: ARM to 1.8 m (90 % of 2)"] = _r(c.now() - t0) if ok else None
    c.sleep(3.0)
    dx = (c.pos[0] - x0, c.pos[1] - y0, c.alt() - 2.0)
    rec.info["hold error after 3 s (N, E, up), m"] = [round(v, 2) for v in dx]
    rec.items["mode while streaming"] = c.mode
    c.setpoint = None
    t_stop = c.now()
    left = c.wait(lambda: c.mode != "OFFBOARD", 10.0)
    rec.timings["setpoints stopped to leaving OFFBOARD"] = _r(c.now() - t_stop) if left else None
    rec.items["mode after the loss"] = c.mode
    c.sleep(2.0)
    rec.items["mode 2 s later"] = c.mode
    rec.items["NAV_LAND"] = c.command(21, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
    _, t_disarmed = c.wait_disarmed(40.0)
    rec.info["land: ACK to disarmed"] = _r(t_disarmed)
    c.end()


def _north_of(c: Client, metres: float, east: float = 0.0):
    lat, lon, alt, _ = c.gpos
    dlat = metres / 6378137.0 * 180.0 / math.pi
    dlon = east / (6378137.0 * math.cos(math.radians(lat))) * 180.0 / math.pi
    return lat + dlat, lon + dlon, alt


def sc_rtl(c: Client, rec: Record) -> None:
    """Takeoff, DO_REPOSITION 5 m north (COMMAND_INT), then NAV_RTL: modes, time to disarmed."""
    a, r, _ = c.takeoff()
    rec.items["ARM"], rec.items["NAV_TAKEOFF"] = a, r
    c.wait(lambda: c.mode != "AUTO.TAKEOFF", 10.0)
    c.sleep(1.0)
    x0, y0, _ = c.pos
    lat, lon, alt = _north_of(c, 5.0)
    t0 = c.now()
    rec.items["DO_REPOSITION 5 m north"] = c.command(192, -1.0, 1.0, 0.0, math.nan,
                                                     use_int=(0, int(round(lat * 1e7)), int(round(lon * 1e7)), alt))
    rec.items["mode after DO_REPOSITION"] = (c.wait(lambda: c.mode is not None, 0.5), c.mode)[1]
    ok = c.wait(lambda: math.hypot(c.pos[0] - x0 - 5.0, c.pos[1] - y0) < 0.5, 20.0)
    rec.timings["goto: ACK to within 0.5 m"] = _r(c.now() - t0) if ok else None
    c.sleep(2.0)
    rec.items["NAV_RTL"] = c.command(20)
    t_landed, t_disarmed = c.wait_disarmed(60.0)
    rec.timings["RTL: ACK to ON_GROUND"] = _r(t_landed)
    rec.timings["RTL: ACK to disarmed"] = _r(t_disarmed)
    rec.info["end, m from where it took off (N, E)"] = [_r(c.pos[0] - x0 + 5.0 - 5.0, 1), _r(c.pos[1] - y0, 1)]
    c.end()


def _upload(c: Client, items) -> str:
    M = c.M
    c.send(M.MAVLink_mission_count_message(c.sysid, 1, len(items), 0))
    for _ in range(len(items) * 3 + 3):
        m = None
        t_end = c.now() + 3.0
        while m is None and c.now() < t_end:
            m = c.take("MISSION_REQUEST_INT", lambda m: True, 0.1) or c.take("MISSION_REQUEST", lambda m: True, 0.0) \
                or c.take("MISSION_ACK", lambda m: True, 0.0)
        if m is None:
            return "NO_REPLY"
        if m.get_type() == "MISSION_ACK":
            return {0: "ACCEPTED"}.get(m.type, f"MAV_MISSION_RESULT {m.type}")
        c.send(items[m.seq])
    return "NO_ACK"


def sc_mission(c: Client, rec: Record) -> None:
    """Four waypoints (a 10 m square at 3 m, the last 5 m from home) then RTL; AUTO.MISSION, ARM."""
    M = c.M
    c.ready_on_ground()
    corners = [(5.0, 0.0), (5.0, 10.0), (-5.0, 10.0), (-5.0, 0.0)]
    items = []
    for seq, (n, e) in enumerate(corners):
        lat, lon, _ = _north_of(c, n, e)
        items.append(M.MAVLink_mission_item_int_message(c.sysid, 1, seq, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16,
                                                        0, 1, 0, 0, 0, math.nan, int(round(lat * 1e7)),
                                                        int(round(lon * 1e7)), 3.0, 0))
    items.append(M.MAVLink_mission_item_int_message(c.sysid, 1, 4, 2, 20, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0))
    rec.items["upload"] = _upload(c, items)
    rec.items["DO_SET_MODE mission"] = c.set_mode(4, 4)
    c.wait(lambda: c.mode == "AUTO.MISSION", 2.0)
    t0 = c.now()
    rec.items["ARM"] = c.arm()
    # the last waypoint (seq 3) is reached at MISSION_ITEM_REACHED 3, or once MISSION_CURRENT or
    # the mode has moved on to the RTL item (PX4 sends no MISSION_ITEM_REACHED on this link)
    c.mission_current = None
    last = c.wait(lambda: any(k == "MISSION_ITEM_REACHED" and m.seq >= 3 for k, m in c.inbox)
                  or (c.mission_current or 0) >= 4 or c.mode == "AUTO.RTL", 120.0)
    rec.items["last waypoint reached"] = last
    rec.info["MISSION_ITEM_REACHED seen"] = sorted({m.seq for k, m in c.inbox if k == "MISSION_ITEM_REACHED"})
    if last:
        t_last = c.now()
        rec.timings["ARM to last waypoint"] = _r(t_last - t0)
        t_landed, t_disarmed = c.wait_disarmed(60.0)
        rec.timings["last waypoint to ON_GROUND"] = _r(t_landed)
        rec.timings["last waypoint to disarmed"] = _r(t_disarmed)
        rec.items["down and disarmed within 30 s of it"] = t_disarmed is not None and t_disarmed <= 30.0
    else:
        c.wait_disarmed(60.0)
    c.end()


PARAM_NAMES = ("MPC_XY_VEL_MAX", "MPC_XY_CRUISE", "MPC_Z_VEL_MAX_UP", "MPC_Z_VEL_MAX_DN", "MPC_TKO_SPEED",
               "MPC_LAND_SPEED", "MPC_LAND_ALT1", "MPC_LAND_ALT2", "MPC_Z_V_AUTO_DN", "MPC_THR_HOVER",
               "MPC_TKO_RAMP_T", "COM_SPOOLUP_TIME",
               "COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_DISARM_LAND", "COM_DISARM_PRFLT",
               "NAV_ACC_RAD", "NAV_DLL_ACT", "NAV_RCL_ACT", "MIS_TAKEOFF_ALT",
               "RTL_RETURN_ALT", "RTL_DESCEND_ALT", "RTL_LAND_DELAY", "RTL_CONE_ANG", "RTL_MIN_DIST")
PARAM_TYPES = {1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32", 9: "REAL32", 10: "REAL64"}


CAP_PARAM_ENCODE_C_CAST = 131072


def _param_value(m, c_cast: bool) -> float:
    """PARAM_VALUE's value: an integer is sent bytewise in the float (PX4; MAVLink's PARAM_ENCODE_BYTEWISE,
    what a client assumes of a PX4 that advertises neither), or cast (PARAM_ENCODE_C_CAST advertised)."""
    import struct
    if m.param_type in (1, 2, 3, 4, 5, 6) and not c_cast:
        raw = struct.pack("<f", m.param_value)
        fmt = {1: "<B3x", 2: "<b3x", 3: "<H2x", 4: "<h2x", 5: "<I", 6: "<i"}[m.param_type]
        return float(struct.unpack(fmt, raw)[0])
    return float(m.param_value)


def sc_params(c: Client, rec: Record) -> None:
    """PARAM_REQUEST_READ by name: the type and value of each on both."""
    M = c.M
    for _ in range(3):
        c.command(512, 148, record=False)            # REQUEST_MESSAGE AUTOPILOT_VERSION
        if c.wait(lambda: c.capabilities is not None, 1.0):
            break
    c_cast = bool((c.capabilities or 0) & CAP_PARAM_ENCODE_C_CAST)
    rec.items["integer PARAM encoding (AUTOPILOT_VERSION)"] = "C_CAST" if c_cast else "BYTEWISE"
    for name in PARAM_NAMES:
        got = None
        for _ in range(3):
            c.send(M.MAVLink_param_request_read_message(c.sysid, 1, name.encode(), -1))
            got = c.take("PARAM_VALUE", lambda m: (m.param_id.decode() if isinstance(m.param_id, bytes)
                                                   else m.param_id).split("\0")[0] == name, 1.0)
            if got is not None:
                break
        if got is None:
            rec.items[name] = "(none)"
            continue
        v = _param_value(got, c_cast)
        rec.items[name] = f"{PARAM_TYPES.get(got.param_type, got.param_type)} {v:.6g}"
    c.end()


STREAMS = ("HEARTBEAT", "ATTITUDE", "ATTITUDE_QUATERNION", "HIGHRES_IMU", "LOCAL_POSITION_NED", "ODOMETRY",
           "GLOBAL_POSITION_INT", "SYS_STATUS", "EXTENDED_SYS_STATE", "GPS_RAW_INT", "HOME_POSITION",
           "TIMESYNC", "SYSTEM_TIME", "BATTERY_STATUS", "VFR_HUD", "ALTITUDE")


def _rates(c: Client, s: float) -> dict:
    with c.lock:
        n0, t0 = dict(c.counts), c.t
    c.sleep(s)
    with c.lock:
        n1, t1 = dict(c.counts), c.t
    dt = max(1e-3, t1 - t0)
    return {k: (n1.get(k, 0) - n0.get(k, 0)) / dt for k in n1 if n1.get(k, 0) > n0.get(k, 0)}


def sc_streams(c: Client, rec: Record) -> None:
    """Message rates on the offboard link by default, then after SET_MESSAGE_INTERVAL
    LOCAL_POSITION_NED 10 Hz, ATTITUDE 50 Hz and HEARTBEAT off (-1)."""
    base = _rates(c, 4.0)
    for k in STREAMS:
        rec.rates[f"default {k}"] = _r(base.get(k, 0.0), 1)
    rec.info["types only on this vehicle (default)"] = sorted(base)
    rec.rates["default total"] = _r(sum(base.values()), 0)
    rec.items["SET_MESSAGE_INTERVAL LOCAL_POSITION_NED 100000 us"] = c.command(511, 32, 100000)
    rec.items["SET_MESSAGE_INTERVAL ATTITUDE 20000 us"] = c.command(511, 30, 20000)
    rec.items["SET_MESSAGE_INTERVAL HEARTBEAT -1"] = c.command(511, 0, -1)
    c.sleep(0.5)
    after = _rates(c, 4.0)
    for k in ("LOCAL_POSITION_NED", "ATTITUDE", "HEARTBEAT"):
        rec.rates[f"after {k}"] = _r(after.get(k, 0.0), 1)
    rec.items["SET_MESSAGE_INTERVAL back to default (0)"] = _dedup(
        [c.command(511, 32, 0), c.command(511, 30, 0)])
    c.end()


FUNCS = {"readiness": sc_readiness, "takeoff_land": sc_takeoff_land, "offboard": sc_offboard, "rtl": sc_rtl,
         "mission": sc_mission, "params": sc_params, "streams": sc_streams}


def until_ready(c: Client, timeout_s: float = 30.0) -> None:
    """Before any scenario but readiness: ARM until accepted, then DISARM (not recorded)."""
    c.wait(lambda: c.sysid is not None and c.t is not None, timeout_s)
    t0 = c.now()
    while c.now() - t0 < timeout_s:
        if c.arm(record=False) == "ACCEPTED":
            c.arm(False, record=False)
            c.wait(lambda: c.armed is False, 3.0)
            return
        c.sleep(0.5)
    raise ConformanceError(f"{c.name}: not ready to arm after {timeout_s:g} s")


def run_scenarios(c: Client, names) -> dict:
    out = {}
    if names and names[0] != "readiness":
        until_ready(c)
    for name in names:
        rec = Record()
        c.rec = rec
        if c.mode is not None:
            rec.modes.append(c.mode)
        try:
            FUNCS[name](c, rec)
        except ScenarioFailed as e:
            rec.error = str(e)
        except Exception as e:                       # a script's bug or a dead link: recorded, the run goes on
            rec.error = f"{type(e).__name__}: {e}"
        c.setpoint = None
        if rec.error:
            c.end()
        c.rec = None
        out[name] = rec
    return out


# ------------------------------------------------------------------------ the vehicles
def _listen(speed: float, name: str):
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=CLIENT_SYS,
                                      source_component=CLIENT_COMP, dialect="common")
    port = conn.port.getsockname()[1]
    return conn, port


def run_px4(px4_dir, speed: float, names, workdir: Path, instance: int | None = None, px4=None) -> dict:
    """A fresh PX4 SITL (SIH), talked to from its boot: our socket is its offboard link's partner.
    px4: a Px4Sitl not started yet, made with client_port=None and speed_factor=speed (a test's
    fixture gives one); else one is made on a free instance among 20-29."""
    from .px4sitl import Px4Sitl, Px4SitlError
    if px4 is None:
        n = _free_instance() if instance is None else instance
        px4 = Px4Sitl(px4_dir, workdir=workdir, instance=n, speed_factor=speed, client_port=None)
    else:
        n = px4.instance
        if px4.running or px4._want_client_port is not None or px4.speed_factor != float(speed):
            raise ConformanceError("run_px4: give a PX4 not started, with client_port=None and this speed")
    conn, _port = _listen(speed, "px4")
    addr = ("127.0.0.1", px4.ports.offboard_px4)            # we talk first: PX4 streams to us
    conn.clients.add(addr)
    conn.clients_last_alive[addr] = time.time()
    c = Client(conn, speed, "px4")
    err = []
    starter = threading.Thread(target=lambda: _start(px4, err), daemon=True)
    starter.start()
    try:
        if not c.wait(lambda: c.sysid is not None or err, 20.0 * speed):
            raise ConformanceError(f"PX4 instance {n}: no heartbeat on its offboard link")
        if err:
            raise ConformanceError(f"PX4 did not start: {err[0]}")
        return run_scenarios(c, names)
    except Px4SitlError as e:
        raise ConformanceError(str(e)) from None
    finally:
        c.close()
        starter.join(60)
        px4.stop()


def _start(px4, err):
    try:
        px4.start()
    except Exception as e:          # noqa: BLE001  (reported by the caller)
        err.append(str(e))


def _free_instance() -> int:
    from .px4sitl import PX4_TMP_DIR, Ports, _lock_holder, ports_free
    for n in range(20, 30):
        if _lock_holder(os.path.join(PX4_TMP_DIR, f"px4_lock-{n}")) is None and ports_free(Ports(n).bound):
            return n
    raise ConformanceError("no free PX4 instance number among 20-29")


def run_sim(speed: float, names, log_path: Path | None = None, params_file: str = PARAMS_FILE) -> dict:
    """sim-bridge on PX4 SIH's airframe, in real time x speed, with PX4's readiness wait."""
    import subprocess
    from .mavlink.simulator import command
    conn, port = _listen(speed, "sim")
    # PX4's SITL startup (ROMFS init.d-posix/rcS) sets COM_OF_LOSS_T to 1 s x PX4_SIM_SPEED_FACTOR (and the
    # data-link and RC loss times alike): give sim-bridge the same, so both run the same parameters
    extra = ["--speed", f"{speed:g}"] + (["--param", f"COM_OF_LOSS_T={speed * 1.0:g}"] if speed != 1.0 else [])
    # PX4's takeoff handling with PX4 main's defaults (sim-bridge's PARAMs default to 0: docs/conformance.md)
    extra += ["--param", "COM_SPOOLUP_TIME=1", "--param", "MPC_TKO_RAMP_T=3"]
    argv = command(params_file, port, lockstep=False, extra=extra, ready_after=None)
    out = open(log_path, "w") if log_path else subprocess.DEVNULL
    proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT)
    c = Client(conn, speed, "sim")
    try:
        if not c.wait(lambda: c.sysid is not None or proc.poll() is not None, 30.0 * speed):
            raise ConformanceError("sim-bridge: no heartbeat")
        if proc.poll() is not None:
            raise ConformanceError(f"sim-bridge exited with {proc.returncode} (log {log_path})")
        return run_scenarios(c, names)
    finally:
        c.close()
        proc.terminate()
        try:
            proc.wait(5)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        if log_path:
            out.close()


# ------------------------------------------------------------------------ the diff
def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return f"{v:g}"
    if isinstance(v, (list, tuple)):
        return " → ".join(map(str, v)) if v and all(isinstance(x, str) for x in v) else json.dumps(v)
    return str(v)


def _close(a, b) -> tuple[bool, str]:
    if a is None or b is None:
        return (a is None and b is None), "missing" if (a is None) != (b is None) else "neither"
    ref = max(abs(a), abs(b), 1e-9)
    rel = abs(a - b) / ref if max(abs(a), abs(b)) > 0.05 else 0.0
    return rel <= TOLERANCE, f"{rel * 100:.0f} %"


def diff(px4: dict, sim: dict) -> list[dict]:
    """Rows: scenario, item, kind (outcome/timing/info), px4, sim, ok, verdict."""
    rows = []
    for name in px4:
        a, b = px4[name], sim.get(name)
        if b is None:
            continue

        def add(item, kind, va, vb, ok=None, note=""):
            known = KNOWN.get((name, item))
            if kind == "outcome":
                ok = va == vb
                verdict = "same" if ok else ("explained: " + known if known else "DIFFERS")
            elif kind in ("timing", "rate"):
                ok, rel = _close(va, vb)
                verdict = (f"within 25 % ({rel})" if ok else
                           (f"explained ({rel}): {known}" if known else f"OFF BY {rel}"))
            else:
                verdict = "info" + (f": {known}" if known else "")
            rows.append({"scenario": name, "item": item, "kind": kind, "px4": va, "sim": vb, "ok": ok,
                         "known": bool(known), "verdict": verdict})
        if a.error or b.error:
            add("error", "outcome", a.error, b.error)
        add("modes", "outcome", a.modes, b.modes)
        add("COMMAND_ACKs", "outcome", _dedup(a.acks), _dedup(b.acks))
        for k in dict.fromkeys(list(a.items) + list(b.items)):
            add(k, "outcome", a.items.get(k), b.items.get(k))
        add("landed at the end", "outcome", a.landed, b.landed)
        add("armed at the end", "outcome", a.armed_end, b.armed_end)
        for k in dict.fromkeys(list(a.timings) + list(b.timings)):
            add(k + ", s", "timing", a.timings.get(k), b.timings.get(k))
        for k in dict.fromkeys(list(a.rates) + list(b.rates)):
            add(k + ", msg/s", "rate", a.rates.get(k), b.rates.get(k))
        for k in dict.fromkeys(list(a.info) + list(b.info)):
            va, vb = a.info.get(k), b.info.get(k)
            if isinstance(va, list) and isinstance(vb, list) and k.startswith("types only"):
                va, vb = sorted(set(va) - set(vb)), sorted(set(vb) - set(va))
            add(k, "info", va, vb)
        add("STATUSTEXTs", "info", [t for _, t in a.texts], [t for _, t in b.texts])
    return rows


def failures(rows) -> list[dict]:
    """Outcomes that differ and are not explained."""
    return [r for r in rows if r["kind"] == "outcome" and not r["ok"] and not r["known"]]


def write(out: Path, rows, px4: dict, sim: dict, meta: dict) -> None:
    out.mkdir(parents=True, exist_ok=True)
    doc = {"meta": meta, "px4": {k: v.as_dict() for k, v in px4.items()},
           "sim_bridge": {k: v.as_dict() for k, v in sim.items()}, "rows": rows,
           "outcomes_differ": len(failures(rows))}
    (out / "conformance.json").write_text(json.dumps(doc, indent=1, default=str) + "\n")
    lines = [f"# Conformance: sim-bridge against the real PX4 (speed {meta['speed']:g})", "",
             f"PX4: {meta['px4_dir']}; sim-bridge: {meta['params']}.  Times are vehicle time.", "",
             "| scenario | item | PX4 | sim-bridge | verdict |", "|---|---|---|---|---|"]

    def cell(v):
        return _fmt(v).replace("|", "\\|").replace("\n", " ")
    for r in rows:
        lines.append(f"| {r['scenario']} | {r['item']} | {cell(r['px4'])} | {cell(r['sim'])} | {r['verdict']} |")
    n = len(failures(rows))
    lines += ["", f"{n} outcome(s) differ" + ("" if n else ": every outcome is the same on both") + "."]
    (out / "conformance.md").write_text("\n".join(lines) + "\n")


def conform(px4_dir, speed: float, names, out: Path, px4=None) -> tuple[list, dict, dict]:
    """Both vehicles side by side; the rows of the diff (and writes out/).  px4: see run_px4."""
    from .px4sitl import check_build_dir
    build = check_build_dir(px4_dir)
    out.mkdir(parents=True, exist_ok=True)
    res: dict[str, object] = {}

    def go(key, fn):
        try:
            res[key] = fn()
        except Exception as e:          # noqa: BLE001
            res[key] = e
    tp = threading.Thread(target=go, args=("px4", lambda: run_px4(build, speed, names, out / "px4", px4=px4)))
    ts = threading.Thread(target=go, args=("sim", lambda: run_sim(speed, names, out / "sim-bridge.log")))
    tp.start()
    ts.start()
    tp.join()
    ts.join()
    for key in ("px4", "sim"):
        if isinstance(res[key], Exception):
            e = res[key]
            raise e if isinstance(e, ConformanceError) else ConformanceError(f"{key}: {type(e).__name__}: {e}")
    rows = diff(res["px4"], res["sim"])
    write(out, rows, res["px4"], res["sim"], {"speed": speed, "px4_dir": str(build), "params": PARAMS_FILE,
                                              "scenarios": list(names)})
    return rows, res["px4"], res["sim"]


# ------------------------------------------------------------------------ the command
def parse_scenarios(text: str | None) -> list[str]:
    from .fly_cli import UsageError
    if not text:
        return list(SCENARIOS)
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [s for s in names if s not in SCENARIOS]
    if bad or not names:
        raise UsageError(f"conformance: unknown scenario {', '.join(bad) or repr(text)} "
                         f"(known: {', '.join(SCENARIOS)})")
    return [s for s in SCENARIOS if s in names]


def _run(args) -> int:
    from .fly_cli import UsageError
    build = args.px4_dir or os.environ.get("PX4_SITL_DIR")
    if not build:
        raise UsageError("conformance: give --px4-dir DIR (a PX4 build directory) or set PX4_SITL_DIR")
    names = parse_scenarios(args.scenarios)
    from .px4sitl import check_build_dir
    check_build_dir(build)                       # Px4BuildDirError: one line, exit 2
    if not Path(PARAMS_FILE).is_file():
        raise UsageError(f"conformance: {PARAMS_FILE} not found (run from the project's root)")
    out = Path(args.out)
    rows, _, _ = conform(build, args.speed, names, out)
    bad = failures(rows)
    for r in bad:
        print(f"DIFFERS {r['scenario']}: {r['item']}: PX4 {_fmt(r['px4'])} / sim-bridge {_fmt(r['sim'])}")
    slow = [r for r in rows if r["kind"] in ("timing", "rate") and not r["ok"]]
    print(f"{len(names)} scenarios; {len(bad)} outcome(s) differ, {len(slow)} timing(s)/rate(s) outside 25 %; "
          f"wrote {out / 'conformance.md'} and {out / 'conformance.json'}")
    return 1 if bad else 0


def add_commands(sub) -> None:
    from .px4_cli import _speed
    p = sub.add_parser("conformance", help="the same scripted scenarios against sim-bridge and a real PX4, diffed",
                       description=__doc__.splitlines()[0])
    p.add_argument("--px4-dir", default=None, help="a PX4 SITL build directory (default $PX4_SITL_DIR)")
    p.add_argument("--speed", type=_speed, default=4.0,
                   help="PX4_SIM_SPEED_FACTOR and sim-bridge --speed (default 4)")
    p.add_argument("--scenarios", default=None, help=f"comma-separated, of {','.join(SCENARIOS)} (default all)")
    p.add_argument("--out", required=True, help="directory for conformance.md and conformance.json")
    p.set_defaults(func=_run)
