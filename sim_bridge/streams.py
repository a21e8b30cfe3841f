"""What the vehicle sends: message builders (pure functions of the vehicle's
state) and the per-link stream schedule, with PX4's onboard-link rates
(SPEC.md 3) changeable by SET_MESSAGE_INTERVAL.

Every builder converts with mavctl.frames only and stamps with the vehicle's
boot clock.  Position messages are built from a released GPS sample and carry
its sample time t_k (docs/link.md).
"""

from __future__ import annotations

import math
import os

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink  # noqa: E402

from mavctl import frames  # noqa: E402
from mavctl.mavlink.codec import flip3  # noqa: E402 - frames.flip on floats (every quantum)

from mavctl.sim.sensors import EstimatorKind  # noqa: E402

from .vehicle import Mode  # noqa: E402

M = mavlink
# message ids
HEARTBEAT, SYS_STATUS, SYSTEM_TIME = 0, 1, 2
GPS_RAW_INT, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED = 24, 30, 31, 32
GLOBAL_POSITION_INT, MISSION_CURRENT = 33, 42
HIGHRES_IMU, TIMESYNC, AUTOPILOT_VERSION, HOME_POSITION = 105, 111, 148, 242
EXTENDED_SYS_STATE, NAMED_VALUE_FLOAT, ODOMETRY, DEBUG_FLOAT_ARRAY = 245, 251, 331, 350

# Hz on PX4's onboard link (SPEC.md 3; PX4 src/modules/mavlink/mavlink_main.cpp,
# configure_streams_to_default, MAVLINK_MODE_ONBOARD: GLOBAL_POSITION_INT 50 Hz,
# GPS_RAW_INT unlimited, i.e. as it comes); 0 = sent as it comes (with its source)
DEFAULT_RATES_HZ = {
    HEARTBEAT: 1.0, SYS_STATUS: 5.0, SYSTEM_TIME: 1.0, ATTITUDE: 100.0,
    ATTITUDE_QUATERNION: 50.0, HIGHRES_IMU: 50.0, TIMESYNC: 10.0,
    EXTENDED_SYS_STATE: 5.0, HOME_POSITION: 0.5, ODOMETRY: 30.0,
    GLOBAL_POSITION_INT: 50.0, MISSION_CURRENT: 1.0,
}
EVENT_STREAMS = {LOCAL_POSITION_NED: 30.0, GPS_RAW_INT: 0.0, DEBUG_FLOAT_ARRAY: 0.0, NAMED_VALUE_FLOAT: 0.0}
ON_REQUEST = {AUTOPILOT_VERSION}

# SET_MESSAGE_INTERVAL as PX4's mavlink module carries it out (mavlink_receiver.cpp
# set_message_interval, mavlink_main.cpp configure_stream and update_rate_mult,
# mavlink_stream.cpp update), measured on the PX4 of ../shared/px4-sih
# (docs/px4-fidelity.md):
# - Each link has a data rate, LINK_DATA_RATE_B_S (PX4 SITL starts its links with
#   `mavlink start -r 4000000`, bytes/s).  When the streams' requested traffic (size
#   times rate, constant-rate streams apart) exceeds it, PX4 stretches every
#   non-constant stream's interval by the same factor, the rate multiplier, which
#   never falls below RATE_MULT_MIN: 15 streams at 1 us ask for 750 MB/s, and
#   every other stream goes 20 times slower.
# - A stream whose interval, so stretched, is below STALL_US is never due
#   again in PX4's stream loop (0.3 of its 1.5 ms main loop delay): PX4 accepts
#   the request and stops sending it.  ATTITUDE at 450 us went on at 224 Hz, at
#   400 us it stopped; 15 streams at 1 us took PX4 from 408 to 5-14 msg/s.
# - Nothing goes faster than PX4 SITL's 250 Hz (its 4 ms lockstep loop):
#   MIN_INTERVAL_US.  (15 streams at 1000 us: 248 Hz each, the estimator's at 124.)
# HEARTBEAT is PX4's constant-rate stream: 1 Hz, SET_MESSAGE_INTERVAL on it is
# refused (MAV_RESULT_FAILED, as PX4 answers); MISSION_CURRENT is also left out
# of the multiplier (PX4 kept it at 1 Hz).  -1 disables a stream and 0 restores
# its default (MAVLink); any other negative, a non-finite interval or one longer
# than PX4's int32 microseconds is refused.  GT and GT_SIGMA (DEBUG_FLOAT_ARRAY,
# NAMED_VALUE_FLOAT: sim-bridge's ground truth, docs/link.md) are not PX4's
# streams: they follow ATTITUDE and the GPS samples and only switch on or off.
LINK_DATA_RATE_B_S = 4_000_000
RATE_MULT_MIN = 0.05
STALL_US = 450
MIN_INTERVAL_US = 4_000
MAX_RATE_HZ = 1e6 / MIN_INTERVAL_US
MAX_INTERVAL_US = (1 << 31) - 1
FIXED_RATE = {HEARTBEAT}
CONST_RATE = {HEARTBEAT, MISSION_CURRENT}
OWN_STREAMS = {DEBUG_FLOAT_ARRAY, NAMED_VALUE_FLOAT}
MAVLINK2_OVERHEAD_B = 12        # header 10, checksum 2


def frame_size(msg_id: int) -> int:
    """Bytes of one MAVLink 2 frame of the message (unsigned, full payload)."""
    return M.mavlink_map[msg_id].unpacker.size + MAVLINK2_OVERHEAD_B


HOME_LAT_DEG, HOME_LON_DEG = 47.397742, 8.545594         # PX4 SITL's default home
EARTH_R_M = 6378137.0


def ned_to_global(north: float, east: float, origin=None) -> tuple[float, float]:
    """Local north, east (m) -> latitude, longitude (deg): flat earth about the
    local origin (lat, lon; default PX4 SITL's home, the params file's [home]
    sets the vehicle's: Vehicle.origin)."""
    lat0, lon0 = (HOME_LAT_DEG, HOME_LON_DEG) if origin is None else origin
    lat = lat0 + math.degrees(north / EARTH_R_M)
    lon = lon0 + math.degrees(east / (EARTH_R_M * math.cos(math.radians(lat0))))
    return lat, lon


def global_to_ned(lat: float, lon: float, origin=None) -> tuple[float, float]:
    """Latitude, longitude (deg) -> local north, east (m): ned_to_global's inverse."""
    lat0, lon0 = (HOME_LAT_DEG, HOME_LON_DEG) if origin is None else origin
    north = math.radians(lat - lat0) * EARTH_R_M
    east = math.radians(lon - lon0) * EARTH_R_M * math.cos(math.radians(lat0))
    return north, east

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR)
SENSORS = (1 | 2 | 4 | 8 | 32 | 1024 | 2048 | 4096 | 8192 | 16384 | 32768 | (1 << 21) | (1 << 28))
MOTORS = 32768
# AUTOPILOT_VERSION capabilities (MAV_PROTOCOL_CAPABILITY_*): what PX4 advertises
# (src/modules/mavlink/mavlink_main.cpp, send_autopilot_capabilities): MISSION_FLOAT 1,
# PARAM_FLOAT 2, MISSION_INT 4, COMMAND_INT 8, FTP 32, SET_ATTITUDE_TARGET 64,
# SET_POSITION_TARGET_LOCAL_NED 128, SET_ACTUATOR_TARGET 1024 (now RESERVED3), MAVLINK2 8192,
# MISSION_FENCE 16384, MISSION_RALLY 32768; and, true here though PX4 leaves them out,
# SET_POSITION_TARGET_GLOBAL_INT 256 and PARAM_ENCODE_C_CAST 131072 (the PARAM encoding
# bridge.decode_param_value reads first).  MAVSDK refuses a mission upload without MISSION_INT.
CAPABILITIES = 1 | 2 | 4 | 8 | 32 | 64 | 128 | 256 | 1024 | 8192 | 16384 | 32768 | 131072
PX4_VERSION = (1 << 24) | (14 << 16) | (0 << 8) | 255       # v1.14.0, official


class StreamSet:
    """The streams of one link: what was asked of each (SET_MESSAGE_INTERVAL),
    the intervals in force after PX4's bounds (see above), and the next due
    time of each periodic stream, in vehicle time."""

    def __init__(self, data_rate_b_s: float = LINK_DATA_RATE_B_S):
        self.data_rate = float(data_rate_b_s)
        # asked: us, -1 off, 0 as it comes (an event stream); interval_us: in force, -1 not sent
        self.asked_us: dict[int, int] = {k: int(round(1e6 / hz)) for k, hz in DEFAULT_RATES_HZ.items()}
        # LOCAL_POSITION_NED is also periodic: in the px4 estimator mode it carries the current
        # estimate on this schedule (build), in the paper mode the samples as they are released
        self.asked_us[LOCAL_POSITION_NED] = int(round(1e6 / EVENT_STREAMS[LOCAL_POSITION_NED]))
        self.asked_us.update({k: 0 for k in EVENT_STREAMS if k != LOCAL_POSITION_NED})
        self.interval_us: dict[int, int] = {k: v for k, v in self.asked_us.items() if k not in EVENT_STREAMS
                                            or k == LOCAL_POSITION_NED}
        self.enabled_events = {k: True for k in EVENT_STREAMS}
        self.next_us: dict[int, int] = {k: 0 for k in self.interval_us}
        self.rate_mult = 1.0
        self.stalled: set[int] = set()

    def known(self, msg_id: int) -> bool:
        return msg_id in self.asked_us

    @staticmethod
    def interval_problem(msg_id: int, interval_us: float) -> str | None:
        """Why SET_MESSAGE_INTERVAL(msg_id, interval_us) is refused, or None
        (the bounds above; an unknown stream is for the caller to say)."""
        if msg_id in FIXED_RATE:
            return "HEARTBEAT is always 1 Hz"
        if not math.isfinite(interval_us):
            return "interval is not a number"
        if interval_us < 0 and interval_us != -1:
            return f"interval {interval_us:g} us (-1 disables)"
        if interval_us > MAX_INTERVAL_US:
            return f"interval {interval_us:g} us too long"
        return None

    def requested_b_s(self) -> tuple[float, float]:
        """(constant-rate, other) traffic the asked intervals stand for, bytes/s
        (PX4's update_rate_mult: a stream without a positive interval adds nothing)."""
        const = other = 0.0
        for k, iv in self.asked_us.items():
            if iv > 0 and k not in OWN_STREAMS:
                b = frame_size(k) * 1e6 / iv
                if k in CONST_RATE:
                    const += b
                else:
                    other += b
        return const, other

    def _apply(self, now_us: int) -> None:
        """The intervals in force from what was asked: PX4's rate multiplier,
        its stall and the 250 Hz loop; a changed interval goes on its grid."""
        const, other = self.requested_b_s()
        self.rate_mult = 1.0 if other <= 0.0 else min(max((self.data_rate - const) / other, RATE_MULT_MIN), 1.0)
        self.stalled = set()
        for k, asked in self.asked_us.items():
            if k in OWN_STREAMS:
                continue
            iv = asked
            if asked > 0:
                stretched = asked if k in CONST_RATE else asked / self.rate_mult
                if stretched < STALL_US:
                    self.stalled.add(k)
                    iv = -1
                else:
                    iv = max(int(round(stretched)), MIN_INTERVAL_US)
            if k in EVENT_STREAMS:
                self.enabled_events[k] = asked != -1 and k not in self.stalled
                if k != LOCAL_POSITION_NED:
                    continue
            if iv != self.interval_us.get(k):
                self.interval_us[k] = -1 if iv <= 0 else iv
                if iv > 0:
                    # on the grid of multiples of the interval since boot, so that streams
                    # of one rate (ATTITUDE and ODOMETRY at the client's rate) are sampled
                    # at the same instants and leave in the same datagram
                    self.next_us[k] = now_us + (-now_us) % iv

    def set_interval(self, msg_id: int, interval_us: float, now_us: int) -> int:
        """MAV_CMD_SET_MESSAGE_INTERVAL: -1 disables, 0 restores the default.
        Returns the interval now in force for it (us; -1 not sent: disabled or,
        asked too fast, stopped as PX4 stops it; 0 as it comes).  A refused
        request (interval_problem) changes nothing."""
        if self.interval_problem(msg_id, interval_us) is not None:
            return self.interval_us.get(msg_id, 0)
        iv = int(round(interval_us))
        if iv == 0:
            iv = (int(round(1e6 / DEFAULT_RATES_HZ[msg_id])) if msg_id in DEFAULT_RATES_HZ else
                  int(round(1e6 / EVENT_STREAMS[LOCAL_POSITION_NED])) if msg_id == LOCAL_POSITION_NED else 0)
        elif iv > 0 and msg_id in OWN_STREAMS:
            iv = 0                                   # as it comes, with ATTITUDE / the samples
        self.asked_us[msg_id] = iv
        if msg_id in OWN_STREAMS:
            self.enabled_events[msg_id] = iv != -1
        self._apply(now_us)
        if msg_id in EVENT_STREAMS and (msg_id != LOCAL_POSITION_NED or int(round(interval_us)) == 0):
            return 0 if self.enabled_events[msg_id] else -1      # as it comes (its default)
        return self.interval_us[msg_id]

    def attitude_interval_us(self) -> int:
        return self.interval_us[ATTITUDE]

    def due(self, now_us: int) -> list[int]:
        """Streams due at now_us, ATTITUDE last; advances their schedule."""
        out = []
        for k, iv in self.interval_us.items():
            if iv > 0 and self.next_us[k] <= now_us:
                nxt = self.next_us[k] + iv
                self.next_us[k] = nxt if nxt > now_us else now_us + iv
                out.append(k)
        if ATTITUDE in out and out[-1] != ATTITUDE:
            out.remove(ATTITUDE)
            out.append(ATTITUDE)
        return out

    def next_due_us(self) -> int:
        return min((self.next_us[k] for k, iv in self.interval_us.items() if iv > 0), default=1 << 62)


def stream_name(msg_id: int) -> str:
    cls = M.mavlink_map.get(msg_id)
    return cls.msgname if cls is not None else f"message {msg_id}"


def _ms(t_us: int) -> int:
    return int(t_us // 1000) & 0xFFFFFFFF


_att_memo: list = [None, None, None]          # vehicle, t_us, (ned, body)


def _ned_att(v):
    """The vehicle's attitude estimate -> (roll, pitch, yaw) NED/FRD and body
    rates FRD, as tuples of floats.  Several messages of one quantum need it:
    computed once per vehicle time."""
    if _att_memo[0] is v and _att_memo[1] == v.t_us:
        return _att_memo[2]
    angles, rates = v.attitude_estimate()
    out = _to_ned(angles, rates)
    _att_memo[:] = [v, v.t_us, out]
    return out


def _to_ned(angles, euler_rates):
    ned = flip3(angles)
    body = tuple(frames.euler_rates_to_body(ned[0], ned[1], flip3(euler_rates)).tolist())
    return ned, body


def heartbeat(v):
    base = 1 | (128 if v.armed else 0)     # CUSTOM_MODE_ENABLED | SAFETY_ARMED
    if v.failsafe:
        status = 5                          # CRITICAL
    else:
        status = 4 if v.armed else 3        # ACTIVE / STANDBY
    return M.MAVLink_heartbeat_message(2, 12, base, v.mode.custom_mode, status, 3)


GPS_SENSOR, PREARM_CHECK = 32, 1 << 28


def sys_status(v):
    enabled = SENSORS if v.armed else SENSORS & ~MOTORS
    # before the vehicle is ready (SIM_READY_T) its position estimate and its pre-arm checks are not
    # healthy (MAVSDK's health: global position and is_armable wait for them)
    health = SENSORS if v.ready else SENSORS & ~(GPS_SENSOR | PREARM_CHECK)
    return M.MAVLink_sys_status_message(SENSORS, enabled, health, 100, 16200, 500, 100,
                                        0, 0, 0, 0, 0, 0)


def system_time(v, unix0_us: int):
    return M.MAVLink_system_time_message(unix0_us + v.t_us, _ms(v.t_us))


def attitude(v):
    ned, body = _ned_att(v)
    return M.MAVLink_attitude_message(_ms(v.t_us), *ned, *body)


def attitude_quaternion(v):
    ned, body = _ned_att(v)
    q = frames.euler_to_quat(*ned)
    return M.MAVLink_attitude_quaternion_message(_ms(v.t_us), *q, *body, (0.0, 0.0, 0.0, 0.0))


def highres_imu(v):
    """Gyro = body rates (FRD) of the attitude estimate.  Accelerometer = the
    world's accelerometer (World.specific_force_estimate: the specific force
    of eq. 1 in the body frame, with the accelerometer's noise), FRD."""
    _, body = _ned_att(v)
    acc = flip3(v.world.specific_force_estimate())
    alt = v.pos[2]
    pressure = 1013.25 * (1.0 - 2.25577e-5 * (v.home_alt_amsl + alt)) ** 5.25588      # hPa, ISA
    return M.MAVLink_highres_imu_message(v.t_us, *acc, *body, 0.21, 0.0, 0.42,
                                         pressure, 0.0, alt, 20.0, 0x1FFF, 0)


def timesync_request(v):
    return M.MAVLink_timesync_message(0, v.t_us * 1000)


def extended_sys_state(v):
    return M.MAVLink_extended_sys_state_message(0, v.landed_state())


def home_position(v):
    """The vehicle's home (DO_SET_HOME moves it): lat/lon/alt and x, y, z NED about the local origin."""
    h = v.home
    n, e, d = frames.flip(h.local)
    return M.MAVLink_home_position_message(int(round(h.lat * 1e7)), int(round(h.lon * 1e7)),
                                           int(round(h.alt * 1000)), float(n), float(e), float(d),
                                           (1.0, 0.0, 0.0, 0.0), 0.0, 0.0, 0.0, v.t_us)


def mission_current(v):
    """MISSION_CURRENT: the current item and the count (PX4 streams it; MISSION_STATE:
    1 no mission, 2 not started, 3 active, 5 complete)."""
    items = v.missions.mission()
    n = len(items)
    if n == 0:
        state = 1
    elif v.mrun.phase == "done":
        state = 5
    elif v.mode is Mode.AUTO_MISSION:
        state = 3
    else:
        state = 2
    return M.MAVLink_mission_current_message(v.missions.current, n, state, 0)


def _estimator_px4(v) -> bool:
    return v.estimator is EstimatorKind.PX4


def odometry(v, vel_noise: float = 0.0):
    """The current velocity as the estimator says it (docs/link.md): NED,
    time now, position NaN; vel_noise is what the covariance reports.  In
    the px4 estimator mode the position too: the EKF's current estimate
    (Vehicle.position_estimate), as PX4 sends it."""
    vn = flip3(v.velocity_estimate())
    ned, body = _ned_att(v)
    q = frames.euler_to_quat(*ned)
    nan = math.nan
    if _estimator_px4(v):
        pn = frames.flip(v.position_estimate())
        pcov = _diagonal_covariance(v.p["SIM_EST_P_NOISE"] ** 2 + v.p["SIM_EST_P_WANDER"] ** 2)
        return M.MAVLink_odometry_message(v.t_us, 1, 1, *pn, q, *vn, *body, pcov,
                                          _diagonal_covariance(vel_noise ** 2), 0, 0, 100)
    vcov = _diagonal_covariance(vel_noise ** 2) if vel_noise > 0.0 else [nan] + [0.0] * 20    # NaN first: unknown
    return M.MAVLink_odometry_message(v.t_us, 1, 1, nan, nan, nan, q, *vn, *body,
                                      [nan] + [0.0] * 20, vcov, 0, 0, 100)


def _diagonal_covariance(var: float) -> list:
    """An ODOMETRY covariance (the upper triangle of 6 x 6, 21 entries) with
    var on x, y and z and nothing else; a new list per message."""
    cov = [0.0] * 21
    cov[0] = cov[6] = cov[11] = var
    return cov


def _pos_ned(sample, vel):
    return flip3(sample.pos), flip3(vel)


def local_position_ned(sample, vel):
    p, vv = _pos_ned(sample, vel)
    return M.MAVLink_local_position_ned_message(int(round(sample.t_sample * 1000)), *p, *vv)


def local_position_estimate(v):
    """px4 estimator mode: LOCAL_POSITION_NED as PX4 sends it, the EKF's
    current position and velocity estimate, time_boot_ms = now."""
    p, vv = frames.flip(v.position_estimate()), frames.flip(v.velocity_estimate())
    return M.MAVLink_local_position_ned_message(_ms(v.t_us), *p, *vv)


def gps_raw_int(sample, vel, origin, stamp_on_reception: bool = False):
    """A raw fix about the local origin (lat, lon, alt AMSL: Vehicle.origin).
    time_usec = its sample time t_k (the paper mode), or, as PX4 stamps it
    (stamp_on_reception, the px4 estimator mode), the time it reached the
    autopilot, t_k + the receiver's latency (EKF2_GPS_DELAY)."""
    p, vv = _pos_ned(sample, vel)
    lat, lon = ned_to_global(p[0], p[1], origin[:2])             # flat earth about the origin
    alt_mm = int(round((origin[2] - p[2]) * 1000))
    speed = math.hypot(vv[0], vv[1]) if all(math.isfinite(x) for x in vv) else 0.0
    cog = int(round(math.degrees(math.atan2(vv[1], vv[0])) % 360 * 100)) if speed > 0.01 else 65535
    t_stamp = sample.t_release if stamp_on_reception else sample.t_sample
    return M.MAVLink_gps_raw_int_message(int(round(t_stamp * 1e6)), 3, int(round(lat * 1e7)),
                                         int(round(lon * 1e7)), alt_mm, 100, 100, int(round(speed * 100)),
                                         cog, 10, alt_mm, 500, 500, 100, 0, 0)


def global_position_int(v):
    """The vehicle's position in lat/lon/alt (PX4 streams it from its
    estimator): here the newest GPS sample released (the one LOCAL_POSITION_NED
    last carried), with its sample time t_k as time_boot_ms (docs/link.md), and
    the sample's velocity; before the first sample, home at t = 0.  hdg from
    the attitude estimate's yaw.  In the px4 estimator mode: the EKF's
    current estimate, time_boot_ms = now (PX4 streams it from its estimator)."""
    smp = v.last_fix
    if _estimator_px4(v):
        t_ms, p, vv = _ms(v.t_us), frames.flip(v.position_estimate()), frames.flip(v.velocity_estimate())
    elif smp is None:
        t_ms, p, vv = 0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    else:
        t_ms = int(round(smp.t_sample * 1000))
        p, vv = _pos_ned(smp, smp.vel)
    lat, lon = ned_to_global(p[0], p[1], v.origin[:2])
    ned, _ = _ned_att(v)
    cm_s = [max(-32767, min(32767, int(round(x * 100)))) if math.isfinite(x) else 0 for x in vv]
    return M.MAVLink_global_position_int_message(t_ms & 0xFFFFFFFF, int(round(lat * 1e7)), int(round(lon * 1e7)),
                                                 int(round((v.home_alt_amsl - p[2]) * 1000)),
                                                 int(round((v.home_alt_amsl - p[2] - v.home.alt) * 1000)), *cm_s,
                                                 int(round(math.degrees(ned[2]) % 360.0 * 100)) % 36000)


def gt_sigma(sample):
    return M.MAVLink_named_value_float_message(int(round(sample.t_sample * 1000)), b"GT_SIGMA",
                                               float(sample.sigma_s))


GT_LAYOUT = ("GT_POS", "GT_VEL", "GT_ATT", "GT_DATT", "GT_DPOS")     # 3 floats each, in this order


def ground_truth(v) -> list:
    """One DEBUG_FLOAT_ARRAY "GT": position, velocity, attitude, d1..d3, d4..d6,
    all NED/FRD (docs/link.md).  One message, not five: it is sent every quantum."""
    d = v.disturbance()
    s = v.s                                            # truth, not the estimate
    data = [*flip3(s[6:12:2]), *flip3(s[7:12:2]), *flip3(s[0:6:2]), *flip3(d[:3]), *flip3(d[3:6])]
    return [M.MAVLink_debug_float_array_message(v.t_us, b"GT", 0, data + _GT_PAD)]


_GT_PAD = [0.0] * 43


def autopilot_version(v):
    return M.MAVLink_autopilot_version_message(CAPABILITIES, PX4_VERSION, PX4_VERSION, 0, 0,
                                               [0] * 8, [0] * 8, [0] * 8, 0, 0, 1, [0] * 18)


def statustext(severity: int, text: str):
    return M.MAVLink_statustext_message(severity, text.encode("ascii", "replace")[:50], 0, 0)


_text_ids = iter(range(1, 1 << 62))


def statustexts(severity: int, text: str) -> list:
    """A STATUSTEXT, or for a text longer than 50 characters the chunks of one
    (MAVLink 2: one id, chunk_seq 0, 1, ...), as PX4 sends "Arming denied:
    Resolve system health failures first"."""
    raw = text.encode("ascii", "replace")
    if len(raw) <= 50:
        return [statustext(severity, text)]
    tid = next(_text_ids) % 65535 + 1
    return [M.MAVLink_statustext_message(severity, raw[i:i + 50], tid, k)
            for k, i in enumerate(range(0, len(raw), 50))]


def build(msg_id: int, v, ctx) -> list:
    """Messages of a periodic or requested stream (ctx: the bridge, for
    the wall-clock origin, the noise and the generator)."""
    if msg_id == HEARTBEAT:
        return [heartbeat(v)]
    if msg_id == SYS_STATUS:
        return [sys_status(v)]
    if msg_id == SYSTEM_TIME:
        return [system_time(v, ctx.unix0_us)]
    if msg_id == ATTITUDE:
        return [attitude(v)]
    if msg_id == ATTITUDE_QUATERNION:
        return [attitude_quaternion(v)]
    if msg_id == HIGHRES_IMU:
        return [highres_imu(v)]
    if msg_id == TIMESYNC:
        return [timesync_request(v)]
    if msg_id == EXTENDED_SYS_STATE:
        return [extended_sys_state(v)]
    if msg_id == HOME_POSITION:
        return [home_position(v)]
    if msg_id == ODOMETRY:
        return [odometry(v, math.hypot(v.p["SIM_VEL_NOISE"], v.p["SIM_VEL_BIAS"]))]
    if msg_id == GLOBAL_POSITION_INT:
        return [global_position_int(v)]
    if msg_id == LOCAL_POSITION_NED:            # periodic only in the px4 estimator mode
        return [local_position_estimate(v)] if _estimator_px4(v) else []
    if msg_id == AUTOPILOT_VERSION:
        return [autopilot_version(v)]
    if msg_id == MISSION_CURRENT:
        return [mission_current(v)]
    return []


REQUESTABLE = set(DEFAULT_RATES_HZ) | ON_REQUEST


def mode_name(custom_mode: int) -> str:
    for m in Mode:
        if m.custom_mode == custom_mode:
            return m.label
    return f"custom_mode {custom_mode}"
