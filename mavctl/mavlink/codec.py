"""MAVLink messages <-> paper-frame numbers, as pure functions.

Encoders return pymavlink message objects (not yet packed); decoders take a
received message and return frozen dataclasses in the paper's frame
(x north, y west, z up; body forward-left-up) and seconds.  Frames are
converted only through mavctl.frames.  A decoder raises DecodeError naming the
message and field when a value is unusable; an encoder raises ControllerFault
when asked to send a non-finite number.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mav

from .. import frames
from .errors import ControllerFault, DecodeError

# identity (docs/link.md)
CLIENT_SYSID = 245
CLIENT_COMPID = mav.MAV_COMP_ID_ONBOARD_COMPUTER      # 191

# PX4 custom modes (SPEC.md section 3)
MAIN_MANUAL, MAIN_ALTCTL, MAIN_POSCTL, MAIN_AUTO, MAIN_ACRO, MAIN_OFFBOARD, MAIN_STABILIZED = 1, 2, 3, 4, 5, 6, 7
SUB_TAKEOFF, SUB_LOITER, SUB_MISSION, SUB_RTL, SUB_LAND = 2, 3, 4, 5, 6
MODE_NAMES = {(1, 0): "MANUAL", (2, 0): "ALTCTL", (3, 0): "POSCTL", (5, 0): "ACRO", (6, 0): "OFFBOARD",
              (7, 0): "STABILIZED", (4, 2): "AUTO.TAKEOFF", (4, 3): "AUTO.LOITER (Hold)",
              (4, 4): "AUTO.MISSION", (4, 5): "AUTO.RTL", (4, 6): "AUTO.LAND"}
MODES = {"offboard": (MAIN_OFFBOARD, 0), "hold": (MAIN_AUTO, SUB_LOITER), "land": (MAIN_AUTO, SUB_LAND)}

ACK_RESULTS = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
               5: "IN_PROGRESS", 6: "CANCELLED"}
COMMAND_NAMES = {176: "DO_SET_MODE", 400: "COMPONENT_ARM_DISARM", 511: "SET_MESSAGE_INTERVAL",
                 512: "REQUEST_MESSAGE", 21: "NAV_LAND"}

# SET_ATTITUDE_TARGET type_mask: ignore the three body rates, use attitude and thrust
ATT_IGNORE_RATES = 1 | 2 | 4
FORCE_ARM_MAGIC = 21196


def flip3(v) -> tuple:
    """frames.flip of a 3-vector as a tuple of floats: the same products
    (x 1, y -1, z -1, NaN bits too), without an array.  For the paths that
    run every step on both edges of the link, where numpy's per-call cost
    on three numbers was most of theirs."""
    x, y, z = v.tolist() if type(v) is np.ndarray else v
    return float(x) * 1.0, float(y) * -1.0, float(z) * -1.0


def _finite(name: str, values) -> np.ndarray:
    a = np.asarray(values, dtype=float)
    if not np.isfinite(a).all():
        raise ControllerFault(f"{name} is not finite: {a.tolist()}")
    return a


def _field(msg, name: str) -> float:
    v = float(getattr(msg, name))
    if not math.isfinite(v):
        raise DecodeError(f"{msg.get_type()}.{name} is not finite ({v})")
    return v


# ---------------------------------------------------------------- setpoints

@dataclass(frozen=True)
class AttitudeSetpoint:
    msg: object
    q_wxyz: tuple           # NED -> FRD
    thrust_norm: float      # 0..1 of thrust_max_n
    thrust_n: float         # what that thrust is in newtons (commit this)


def attitude_target(attitude_paper_rad, thrust_n: float, thrust_max_n: float, time_boot_ms: int,
                    target_system: int, target_component: int) -> AttitudeSetpoint:
    """SET_ATTITUDE_TARGET for eq. 4's attitude (phi_d, theta_d, psi_d in the
    paper's frame) and thrust U4 (N), normalised by the vehicle's thrust_max_n."""
    # on floats (every control step): _finite's check, frames.flip's products
    a = attitude_paper_rad.tolist() if type(attitude_paper_rad) is np.ndarray else \
        [float(x) for x in attitude_paper_rad]
    if not all(map(math.isfinite, a)):
        _finite("attitude setpoint", a)                      # raises ControllerFault
    if len(a) != 3:
        raise ValueError(f"an attitude setpoint has 3 angles, not {len(a)}")
    thrust = float(thrust_n)
    if not math.isfinite(thrust):
        _finite("thrust setpoint", [thrust])
    q = frames.euler_to_quat(*flip3(a))                      # paper -> NED/FRD angles
    norm = min(max(thrust / thrust_max_n, 0.0), 1.0)
    msg = mav.MAVLink_set_attitude_target_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, ATT_IGNORE_RATES,
        list(q), 0.0, 0.0, 0.0, norm)
    return AttitudeSetpoint(msg, q, norm, norm * thrust_max_n)


@dataclass(frozen=True)
class TorqueSetpoint:
    msg: object
    controls: tuple         # roll, pitch, yaw torque (FRD, -1..1), thrust (0..1)
    torque_nm: np.ndarray   # paper frame torques that were sent (commit these)
    thrust_n: float


def actuator_target(torque_paper_nm, thrust_n: float, torque_max_nm, thrust_max_n: float, time_usec: int,
                    target_system: int, target_component: int) -> TorqueSetpoint:
    """SET_ACTUATOR_CONTROL_TARGET group 0 for torques U1..U3 (paper frame, N m)
    and thrust U4 (N), normalised by the vehicle's torque_max_nm and thrust_max_n."""
    tq = _finite("torque setpoint", torque_paper_nm)
    thrust = float(_finite("thrust setpoint", [thrust_n])[0])
    tmax = np.asarray(torque_max_nm, dtype=float)
    norm = np.clip(frames.flip(tq) / tmax, -1.0, 1.0)        # paper body FLU -> FRD
    tn = min(max(thrust / thrust_max_n, 0.0), 1.0)
    controls = [float(norm[0]), float(norm[1]), float(norm[2]), tn, 0.0, 0.0, 0.0, 0.0]
    msg = mav.MAVLink_set_actuator_control_target_message(
        int(time_usec), 0, target_system, target_component, controls)
    return TorqueSetpoint(msg, tuple(controls[:4]), frames.flip(norm * tmax), tn * thrust_max_n)


@dataclass(frozen=True)
class PositionTargetSetpoint:
    msg: object
    thrust_n: float = math.nan     # the vehicle's own controller chooses it


POS_TARGET_USE_PVA_YAW = 2048     # type_mask: only yaw_rate ignored (bit 11); position, velocity,
                                  # acceleration (not force) and yaw given


def position_target(pos_paper_m, vel_paper_m_s, acc_paper_m_s2, yaw_paper_rad: float, time_boot_ms: int,
                    target_system: int, target_component: int) -> PositionTargetSetpoint:
    """SET_POSITION_TARGET_LOCAL_NED (MAV_FRAME_LOCAL_NED) with position,
    velocity, acceleration and yaw, from the paper frame: a setpoint for the
    vehicle's own position controller (mavctl fly --controller autopilot)."""
    p = frames.flip(_finite("position setpoint", pos_paper_m))
    v = frames.flip(_finite("velocity setpoint", vel_paper_m_s))
    a = frames.flip(_finite("acceleration setpoint", acc_paper_m_s2))
    yaw = -float(_finite("yaw setpoint", [yaw_paper_rad])[0])             # paper -> NED: yaw changes sign
    msg = mav.MAVLink_set_position_target_local_ned_message(
        int(time_boot_ms) & 0xFFFFFFFF, target_system, target_component, mav.MAV_FRAME_LOCAL_NED,
        POS_TARGET_USE_PVA_YAW, *p.tolist(), *v.tolist(), *a.tolist(), yaw, 0.0)
    return PositionTargetSetpoint(msg)


# ---------------------------------------------------------------- commands

def command_long(target_system: int, target_component: int, command: int, params=(), confirmation: int = 0):
    p = [float(v) for v in params] + [0.0] * (7 - len(params))
    return mav.MAVLink_command_long_message(target_system, target_component, command, confirmation, *p)


def set_mode(target_system: int, target_component: int, main_mode: int, sub_mode: int = 0, confirmation=0):
    base = mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    return command_long(target_system, target_component, mav.MAV_CMD_DO_SET_MODE,
                        (base, main_mode, sub_mode), confirmation)


def arm(target_system: int, target_component: int, armed: bool, force: bool = False, confirmation=0):
    return command_long(target_system, target_component, mav.MAV_CMD_COMPONENT_ARM_DISARM,
                        (1.0 if armed else 0.0, FORCE_ARM_MAGIC if force else 0.0), confirmation)


def message_interval(target_system: int, target_component: int, message_id: int, rate_hz: float,
                     confirmation=0):
    interval_us = -1.0 if rate_hz <= 0 else 1e6 / rate_hz
    return command_long(target_system, target_component, mav.MAV_CMD_SET_MESSAGE_INTERVAL,
                        (message_id, interval_us), confirmation)


def heartbeat_onboard():
    """Our HEARTBEAT: an onboard controller, no autopilot (docs/link.md)."""
    return mav.MAVLink_heartbeat_message(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID,
                                         0, 0, mav.MAV_STATE_ACTIVE, 3)


def timesync(tc1: int, ts1: int):
    return mav.MAVLink_timesync_message(int(tc1), int(ts1))


def command_name(command: int) -> str:
    return COMMAND_NAMES.get(int(command), f"command {int(command)}")


def ack_result_name(result: int) -> str:
    return ACK_RESULTS.get(int(result), f"result {int(result)}")


# ---------------------------------------------------------------- telemetry

@dataclass(frozen=True)
class VehicleStatus:
    armed: bool
    main_mode: int
    sub_mode: int
    system_status: int
    autopilot: int
    vtype: int

    @property
    def mode_name(self) -> str:
        return mode_name(self.main_mode, self.sub_mode)

    @property
    def offboard(self) -> bool:
        return self.main_mode == MAIN_OFFBOARD


def mode_name(main_mode: int, sub_mode: int) -> str:
    return MODE_NAMES.get((main_mode, sub_mode if main_mode == MAIN_AUTO else 0),
                          f"mode {main_mode}.{sub_mode}")


def custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    return (main_mode << 16) | (sub_mode << 24)


def is_autopilot_heartbeat(msg) -> bool:
    return (msg.get_type() == "HEARTBEAT" and msg.autopilot != mav.MAV_AUTOPILOT_INVALID
            and msg.type not in (mav.MAV_TYPE_GCS, mav.MAV_TYPE_ONBOARD_CONTROLLER))


def decode_heartbeat(msg) -> VehicleStatus:
    cm = int(msg.custom_mode)
    return VehicleStatus(bool(msg.base_mode & mav.MAV_MODE_FLAG_SAFETY_ARMED), (cm >> 16) & 0xFF,
                         (cm >> 24) & 0xFF, int(msg.system_status), int(msg.autopilot), int(msg.type))


@dataclass(frozen=True)
class Attitude:
    t_s: float                 # vehicle time
    euler: np.ndarray          # phi, theta, psi, paper frame (rad)
    euler_rates: np.ndarray    # their derivatives (rad/s)


def decode_attitude(msg) -> Attitude:
    """ATTITUDE (NED/FRD, body rates) -> paper-frame angles and Euler-angle rates."""
    r, p, y = _field(msg, "roll"), _field(msg, "pitch"), _field(msg, "yaw")
    body = [_field(msg, "rollspeed"), _field(msg, "pitchspeed"), _field(msg, "yawspeed")]
    rates_ned = frames.body_to_euler_rates(r, p, body)
    return Attitude(msg.time_boot_ms * 1e-3, np.array(flip3((r, p, y))), np.array(flip3(rates_ned)))


@dataclass(frozen=True)
class PositionSample:
    t_s: float                 # when the position was true (vehicle time)
    pos: np.ndarray            # paper frame (m)
    vel: np.ndarray            # paper frame (m/s)


def decode_local_position(msg) -> PositionSample:
    pos = [_field(msg, f) for f in ("x", "y", "z")]
    vel = [float(getattr(msg, f)) for f in ("vx", "vy", "vz")]
    return PositionSample(msg.time_boot_ms * 1e-3, frames.flip(pos), frames.flip(vel))


@dataclass(frozen=True)
class Home:
    """HOME_POSITION: where home is, geodetic and in the local frame."""
    lat_deg: float
    lon_deg: float
    alt_m: float               # AMSL
    ned: np.ndarray            # home in the local NED frame (m)


def decode_home_position(msg) -> Home:
    return Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3,
                np.array([_field(msg, f) for f in ("x", "y", "z")]))


GPS_FIX_3D = 3


def decode_gps_raw(msg, home: Home, delay_s: float) -> PositionSample | None:
    """GPS_RAW_INT as PX4 sends it: a raw fix stamped (time_usec) when the
    autopilot received it, EKF2_GPS_DELAY (delay_s) after it was true, so the
    fix's own time is time_usec - delay_s.  Latitude and longitude are turned
    into the local frame about home (frames.geodetic_to_ned, plus home's own
    local position), then into the paper frame.  None without a 3D fix.
    Velocity: NaN (the fix's ground speed and course give no vertical)."""
    if msg.fix_type < GPS_FIX_3D:
        return None
    ned = frames.geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                 home.lat_deg, home.lon_deg, home.alt_m) + home.ned
    if not np.all(np.isfinite(ned)):
        raise DecodeError("GPS_RAW_INT: position not finite")
    return PositionSample(msg.time_usec * 1e-6 - delay_s, frames.flip(ned), np.full(3, math.nan))


def decode_external_position(msg) -> PositionSample | None:
    """An external position source's sample, stamped with its own time
    (vehicle boot time): VISION_POSITION_ESTIMATE (usec, x, y, z) or
    ODOMETRY with a position in MAV_FRAME_LOCAL_NED; None for an ODOMETRY
    without a position.  Both in the vehicle's local NED frame."""
    if msg.get_type() == "VISION_POSITION_ESTIMATE":
        ned = [_field(msg, f) for f in ("x", "y", "z")]
        return PositionSample(msg.usec * 1e-6, frames.flip(ned), np.full(3, math.nan))
    if msg.frame_id != mav.MAV_FRAME_LOCAL_NED:
        raise DecodeError(f"external ODOMETRY.frame_id is {msg.frame_id}, expected MAV_FRAME_LOCAL_NED (1)")
    ned = [float(msg.x), float(msg.y), float(msg.z)]
    if not all(math.isfinite(v) for v in ned):
        return None
    return PositionSample(msg.time_usec * 1e-6, frames.flip(ned), np.full(3, math.nan))


MAV_PARAM_TYPE_INT32 = 6


def param_number(value: float, param_type: int) -> float:
    """A PARAM_VALUE's or PARAM_SET's number.  An INT32 parameter comes either
    C-cast (the value itself) or, as PX4 sends it and MAVSDK sets it, as the
    integer's bytes in the float field: recognised by the float not being an
    integer while its bytes are a small one."""
    if param_type == MAV_PARAM_TYPE_INT32 and math.isfinite(value) and value != round(value):
        as_int = struct.unpack("<i", struct.pack("<f", value))[0]
        if abs(as_int) < 1 << 20:
            return float(as_int)
    return float(value)


def version_name(flight_sw_version: int) -> str:
    """AUTOPILOT_VERSION.flight_sw_version (major << 24 | minor << 16 | patch << 8 | type)."""
    v = int(flight_sw_version)
    major, minor, patch = v >> 24 & 0xFF, v >> 16 & 0xFF, v >> 8 & 0xFF
    if (major, minor, patch) == (0, 0, 0):
        return "PX4 0.0.0, an untagged development build"
    return f"v{major}.{minor}.{patch}"


def decode_gps_global_origin(msg) -> Home:
    """GPS_GLOBAL_ORIGIN: the geodetic point of the local frame's origin."""
    return Home(msg.latitude * 1e-7, msg.longitude * 1e-7, msg.altitude * 1e-3, np.zeros(3))


def param_request_read(target_system: int, target_component: int, name: str):
    return mav.MAVLink_param_request_read_message(target_system, target_component, name.encode("ascii"), -1)


@dataclass(frozen=True)
class Velocity:
    t_s: float
    vel: np.ndarray            # paper frame (m/s)


def decode_odometry(msg) -> Velocity:
    """ODOMETRY in MAV_FRAME_LOCAL_NED: the current velocity (docs/link.md)."""
    if msg.frame_id != mav.MAV_FRAME_LOCAL_NED:
        raise DecodeError(f"ODOMETRY.frame_id is {msg.frame_id}, expected MAV_FRAME_LOCAL_NED (1)")
    if msg.child_frame_id not in (mav.MAV_FRAME_LOCAL_NED, mav.MAV_FRAME_BODY_FRD):
        raise DecodeError(f"ODOMETRY.child_frame_id is {msg.child_frame_id}, expected 1 (LOCAL_NED)")
    if msg.child_frame_id == mav.MAV_FRAME_BODY_FRD:
        raise DecodeError("ODOMETRY velocity in MAV_FRAME_BODY_FRD is not supported; expected LOCAL_NED")
    vel = (_field(msg, "vx"), _field(msg, "vy"), _field(msg, "vz"))
    return Velocity(msg.time_usec * 1e-6, np.array(flip3(vel)))


GT_VECTORS = ("GT_POS", "GT_VEL", "GT_ATT", "GT_DATT", "GT_DPOS")


@dataclass(frozen=True)
class Truth:
    name: str                  # one of GT_VECTORS, or GT_SIGMA
    t_s: float
    value: np.ndarray          # paper frame (GT_*), or the delay (s) as a 1-vector


def _name(msg) -> str:
    n = msg.name
    if isinstance(n, bytes):
        n = n.decode("ascii", "replace")
    return n.rstrip("\x00")


def truth_floats(msg) -> list[tuple]:
    """decode_truth as (name, t_s, value as a tuple of floats): what the
    client's telemetry keeps every step, without the arrays."""
    name = _name(msg)
    if msg.get_type() == "DEBUG_FLOAT_ARRAY" and name == "GT":
        data = msg.data
        if len(data) < 3 * len(GT_VECTORS) or not all(math.isfinite(x) for x in data[:15]):
            raise DecodeError("DEBUG_FLOAT_ARRAY GT: data must hold 15 finite values")
        t = msg.time_usec * 1e-6
        # every GT_* vector is NED/FRD (GT_DATT already flipped by the vehicle)
        return [(n, t, flip3(data[3 * k:3 * k + 3])) for k, n in enumerate(GT_VECTORS)]
    if msg.get_type() == "NAMED_VALUE_FLOAT" and name == "GT_SIGMA":
        return [(name, msg.time_boot_ms * 1e-3, (_field(msg, "value"),))]
    return []


def decode_truth(msg) -> list[Truth]:
    """DEBUG_FLOAT_ARRAY "GT" (the GT_VECTORS, three floats each, in order) and
    NAMED_VALUE_FLOAT GT_SIGMA -> paper frame; [] for other names."""
    return [Truth(n, t, np.array(v)) for n, t, v in truth_floats(msg)]


@dataclass(frozen=True)
class TrueState:
    """A simulator's true state (PX4 SIH's HIL_STATE_QUATERNION), paper frame."""
    pos: np.ndarray            # m, about the local frame's origin
    vel: np.ndarray            # m/s
    euler: np.ndarray          # rad (roll, pitch, yaw)


def decode_hil_state(msg, origin: Home) -> TrueState:
    """HIL_STATE_QUATERNION: latitude and longitude (1e-7 deg), altitude
    (mm AMSL), velocity (cm/s, NED) and the attitude quaternion (w, x, y, z)
    about `origin` (the vehicle's GPS_GLOBAL_ORIGIN, so that the truth is in
    the frame of its LOCAL_POSITION_NED).  Its time_usec is 0 on PX4 SIH:
    the caller stamps it."""
    ned = frames.geodetic_to_ned(msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3,
                                 origin.lat_deg, origin.lon_deg, origin.alt_m) + origin.ned
    vel = np.array([msg.vx, msg.vy, msg.vz], dtype=float) * 0.01
    try:
        eul = frames.quat_to_euler(msg.attitude_quaternion)
    except ValueError as e:
        raise DecodeError(f"HIL_STATE_QUATERNION: {e}") from None
    if not (np.all(np.isfinite(ned)) and np.all(np.isfinite(vel))):
        raise DecodeError("HIL_STATE_QUATERNION: state not finite")
    return TrueState(frames.flip(ned), frames.flip(vel), frames.flip(eul))


def statustext(msg) -> str:
    t = msg.text
    if isinstance(t, bytes):
        t = t.decode("utf-8", "replace")
    return t.rstrip("\x00")


def reset_parser(parser) -> None:
    """Forget any partial packet: each UDP datagram is parsed on its own, so a
    truncated one cannot swallow the packets of the next."""
    parser.buf = bytearray()
    parser.buf_index = 0
    parser.expected_length = mav.HEADER_LEN_V1 + 2
    parser.have_prefix_error = False


# MAVLink FTP (opcodes and errors of the FTP microservice): every file is missing,
# so a ground station falls back to the PARAM protocol at once
FTP_ACK, FTP_NAK = 128, 129
FTP_TERMINATE, FTP_RESET = 1, 2
FTP_ERR_FAIL, FTP_ERR_INVALID_SESSION, FTP_ERR_NOT_FOUND = 1, 4, 10


def ftp_reply(payload) -> list[int] | None:
    """The reply to a MAVLink FTP request: every file is missing."""
    p = list(payload)
    if len(p) < 12:
        return None
    seq = (p[0] | p[1] << 8) + 1
    session, opcode = p[2], p[3]
    if opcode in (FTP_TERMINATE, FTP_RESET):
        op, data = FTP_ACK, []
    elif opcode in (5, 15):               # ReadFile / BurstReadFile: no session was ever opened
        op, data = FTP_NAK, [FTP_ERR_INVALID_SESSION]
    elif opcode in (3, 4, 6, 11, 14):      # list, open, create, open write-only, CRC: not found
        op, data = FTP_NAK, [FTP_ERR_NOT_FOUND]
    else:
        op, data = FTP_NAK, [FTP_ERR_FAIL]
    out = [seq & 0xFF, seq >> 8 & 0xFF, session, op, len(data), opcode, 0, 0, 0, 0, 0, 0] + data
    return out + [0] * (251 - len(out))


# ---------------------------------------------------------------- fast datagram parsing
# pymavlink's parser walks a datagram byte buffer one packet at a time
# (parse_char, its state machine, then decode); at the lockstep rate that is
# most of a client's receive time.  parse_datagram_fast does what decode does,
# with the per-message work (field order, arrays, lengths) worked out once per
# message type, for the common case only: whole, unsigned MAVLink 2 packets
# of known ids with good checksums.  Anything else returns None and the
# caller takes pymavlink's parser, so every odd case is handled as before.
_H2 = struct.Struct("<BBBBBBBHB")
_CRC = struct.Struct("<H")
_PLANS: dict = {}
try:
    _mcrf4xx = mav.mcrf4xx
except AttributeError:                  # pragma: no cover - pymavlink without fastcrc
    _mcrf4xx = None


def _maker(cls):
    """A function (fields, header attributes) -> a message of cls with the
    __dict__ cls(*fields) and decode give it (same keys, same order), built
    without cls.__init__; None where __init__ does more than store its
    arguments (char fields: it decodes them), so such types keep cls(*fields).
    Checked once per type by constructing one with placeholders."""
    names = list(cls.fieldnames)
    probe = [object() for _ in names]
    try:
        d = vars(cls(*probe))
    except Exception:                  # __init__ works on its arguments (char fields)
        return None
    keys = list(d)
    if keys[len(keys) - len(names):] != names or any(d[n] is not v for n, v in zip(names, probe)):
        return None
    template = {k: v for k, v in d.items() if k not in names}
    if set(template) != {"_header", "_payload", "_msgbuf", "_crc", "_fieldnames", "_type", "_signed", "_link_id",
                         "_instances", "_instance_field", "_instance_offset"}:
        return None
    template["_signed"] = False
    new, names = object.__new__, tuple(names)

    def make(tlist, header, msgbuf, crc):
        d = template.copy()
        d["_header"], d["_payload"], d["_msgbuf"], d["_crc"] = header, msgbuf[6:-2], msgbuf, crc
        d.update(zip(names, tlist))
        m = new(cls)
        m.__dict__ = d
        return m
    return make


def _plan(msg_id: int):
    cls = mav.mavlink_map.get(msg_id)
    if cls is None:
        return None
    orders, lengths = cls.orders, cls.lengths
    if sum(lengths) == len(lengths):
        arrays = None
    else:
        arrays = [(sum(lengths[:o]), lengths[o]) for o in orders]
    fmt = cls.unpacker.format
    fmt = fmt.decode() if isinstance(fmt, bytes) else fmt
    strings = "s" in fmt or "c" in fmt
    p = (cls, cls.unpacker, cls.unpacker.size, bytes([cls.crc_extra]), tuple(orders), arrays, strings, _maker(cls))
    _PLANS[msg_id] = p
    return p


def parse_datagram_fast(parser, data) -> list | None:
    """The messages of one UDP datagram as pymavlink's parser would give them
    (the same objects: fields, header, _msgbuf, _payload, _crc), or None if
    the datagram is not entirely unsigned MAVLink 2 packets of known message
    ids with good checksums (the caller then parses it with pymavlink), or
    if the parser signs or checks signatures."""
    if _mcrf4xx is None or parser.signing.secret_key is not None or not data:
        return None
    out = []
    n = len(data)
    i = 0
    plans = _PLANS
    view = memoryview(data)
    header = mav.MAVLink_header
    while i < n:
        if n - i < 12 or data[i] != 0xFD or data[i + 2] != 0:
            return None
        plen = data[i + 1]
        end = i + 12 + plen
        if end > n:
            return None
        _, mlen, iflags, cflags, seq, src_sys, src_comp, id_lo, id_hi = _H2.unpack_from(data, i)
        msg_id = id_lo | id_hi << 16
        p = plans.get(msg_id) or _plan(msg_id)
        if p is None:
            return None
        cls, unpacker, csize, crc_extra, orders, arrays, strings, make = p
        crc = _CRC.unpack_from(data, end - 2)[0]
        if _mcrf4xx(crc_extra, _mcrf4xx(view[i + 1:end - 2], 0xFFFF)) != crc:
            return None
        msgbuf = bytearray(view[i:end])
        if plen >= csize:                  # (longer: extension fields this dialect has not)
            t = unpacker.unpack_from(data, i + 10)
        else:                              # MAVLink 2 trims trailing zeros: pad them back
            t = unpacker.unpack(bytes(view[i + 10:end - 2]) + bytes(csize - plen))
        if arrays is None:
            tlist = [t[o] for o in orders]
        else:
            tlist = []
            for tip, L in arrays:
                f = t[tip]
                tlist.append(f if L == 1 or isinstance(f, bytes) else list(t[tip:tip + L]))
        if strings:
            tlist = [e.rstrip(b"\x00") if isinstance(e, bytes) else e for e in tlist]
        hdr = header(msg_id, iflags, cflags, mlen, seq, src_sys, src_comp)
        if make is not None:
            m = make(tlist, hdr, msgbuf, crc)
        else:
            m = cls(*tlist)
            m._signed = False
            m._msgbuf = msgbuf
            m._payload = msgbuf[6:-2]
            m._crc = crc
            m._header = hdr
        out.append(m)
        i = end
    parser.total_bytes_received += n
    parser.total_packets_received += len(out)
    return out


# ---------------------------------------------------------------- fast packing
# pymavlink's _pack strips a payload's trailing zeros one byte at a time in
# Python and builds its header and checksum through objects; FastMAVLink.send
# packs unsigned MAVLink 2 messages to the same bytes (and leaves the same
# _header, _payload, _msgbuf, _crc on the message) with a plan per type.
# Signed or MAVLink 1 sends go through pymavlink.
_PACK_PLANS: dict = {}


def _raw(m, name: str):
    """A char field as pymavlink packs it: its raw bytes (_<name>_raw) where kept."""
    return m.__dict__.get(f"_{name}_raw", getattr(m, name))


def _pack_plan(cls):
    # the payload's values in wire order, as pymavlink's generated pack()
    # reads them (an array's first L entries, char arrays raw), compiled once
    parts = []
    for name, L, ftype in zip(cls.ordered_fieldnames, cls.array_lengths,
                              [cls.fieldtypes[cls.fieldnames.index(n)] for n in cls.ordered_fieldnames]):
        if ftype == "char":
            parts.append(f"raw(m, {name!r})")
        elif L > 0:
            parts.append(f"*m.{name}[:{L}]")          # its first L entries, as m.name[0], ..., m.name[L - 1]
        else:
            parts.append(f"m.{name}")
    values = eval(f"lambda m, raw: ({', '.join(parts)},)")    # noqa: S307 - built from the dialect's names
    p = (cls.id, bytes([cls.crc_extra]), cls.unpacker.pack, values)
    _PACK_PLANS[cls] = p
    return p


def pack_fast(m, mav_obj) -> bytes:
    """The bytes pymavlink's m.pack(mav_obj) gives for an unsigned MAVLink 2 message."""
    cls = type(m)
    msg_id, crc_extra, pack, values = _PACK_PLANS.get(cls) or _pack_plan(cls)
    payload = pack(*values(m, _raw))
    body = payload.rstrip(b"\x00") or payload[:1]
    seq, src_sys, src_comp = mav_obj.seq, mav_obj.srcSystem, mav_obj.srcComponent
    buf = bytearray(_H2.pack(253, len(body), 0, 0, seq, src_sys, src_comp, msg_id & 0xFFFF, msg_id >> 16))
    buf += body
    crc = _mcrf4xx(crc_extra, _mcrf4xx(memoryview(buf)[1:], 0xFFFF))
    buf += _CRC.pack(crc)
    m._payload = body
    m._header = mav.MAVLink_header(msg_id, 0, 0, len(body), seq, src_sys, src_comp)
    m._msgbuf = buf
    m._crc = crc
    return bytes(buf)


class FastMAVLink(mav.MAVLink):
    """pymavlink's codec with unsigned MAVLink 2 messages packed by pack_fast."""

    def send(self, mavmsg, force_mavlink1: bool = False) -> None:
        if force_mavlink1 or self.signing.sign_outgoing or _mcrf4xx is None or self.send_callback is not None:
            return super().send(mavmsg, force_mavlink1=force_mavlink1)
        buf = pack_fast(mavmsg, self)
        self.file.write(buf)
        self.seq = (self.seq + 1) % 256
        self.total_packets_sent += 1
        self.total_bytes_sent += len(buf)
