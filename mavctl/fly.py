"""`mavctl fly`: the paper's controller flown over MAVLink.

The session steps (MAVSDK's order): heartbeat, our heartbeat, TIMESYNC,
message rates, then, with setpoints streaming at every control step: a
health and position check, at least --prestream seconds of setpoints,
OFFBOARD, arm, a climb to the trajectory's first point, the trajectory, and
the ending: Hold, Land, disarm.

The control loop runs on the vehicle's clock.  Each step reads until the
ATTITUDE whose time is at or after the step's scheduled time, takes every
message that came with it, computes, and sends exactly one setpoint.  Against
a lockstep simulator that setpoint is what advances time; in real time the
vehicle streams ATTITUDE at --rate and the same code paces itself on it.
Commands are sent without blocking the loop; their answers arrive as messages.

A stop request (Ctrl-C, SIGTERM), a controller fault, a refused command or a
lost link ends the flight: Hold, then Land and disarm where the link allows,
and the reason is reported.
"""

from __future__ import annotations

import csv
import enum
import logging
import math
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from .control.guard import Breach, Guard, tilt_of
from .control.reference import BUILTIN, RefPoint, Reference, Table, make as make_reference
from .control_step import AUTOPILOT, ControlStep, SetpointKind, controller_kind
from .flight_log import LOG_FILES, FlightLogger, nan3
from .mavlink import codec, connstr, keyfile
from .mavlink.errors import ControllerFault, LinkLost, SessionError
from .mavlink.session import Command, Session
from .mavlink.tlog import TlogWriter
from .mavlink.truth import TruthLink
from .params import Params, load as load_params
from .running import RunningStats, TrackingErrors
from .telemetry import POSITION_SOURCES, Telemetry, VelocityTrack

__all__ = ["Flight", "FlightConfig", "FlightConfigError", "FlightResult", "Phase", "SetpointKind",
           "VelocityTrack", "fly"]

log = logging.getLogger("mavctl.fly")

MSG_ATTITUDE = 30
MSG_ODOMETRY = 331
MSG_GPS_GLOBAL_ORIGIN = 49
MSG_AUTOPILOT_VERSION = 148
LANDED_ON_GROUND = 1
FAILSAFE_STATUS = 5            # MAV_STATE_CRITICAL: PX4 in a failsafe
LEAD_REQUEST_EVERY = 10         # control steps between two lead (TIMESYNC) requests
TEMPORARILY_REJECTED = 1        # MAV_RESULT: try again later (PX4 before EKF2 has converged)
ATT_OVERSAMPLE = 2.5            # a free-running vehicle's ATTITUDE rate over the control rate (_rates)
CAP_SET_ACTUATOR_TARGET = 1024  # MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET: torque setpoints taken


class Phase(enum.IntEnum):          # the "phase" column of flight.csv
    PRESTREAM = 0
    OFFBOARD = 1
    ARM = 2
    CLIMB = 3
    FLY = 4
    HOLD = 5
    LAND = 6
    DISARM = 7
    DONE = 8


class FlightConfigError(ValueError):
    """A flight argument that cannot be used; str() names it."""


@dataclass(frozen=True)
class FlightConfig:
    connect: str
    params_path: str = "params/paper.toml"
    trajectory: str = "infinity"          # a built-in name or a CSV of t, x, y, z, psi (paper frame)
    controller: str = "c4"
    duration_s: float = 60.0
    rate_hz: float = 100.0
    setpoint: SetpointKind = SetpointKind.ATTITUDE
    delay_observer: bool = True
    out: str | None = None
    timeout_s: float = 10.0               # wall: first heartbeat
    target: tuple | None = None           # (system, component) or from the heartbeat
    link_timeout_s: float = 3.0           # wall: no heartbeat for this long = link lost
    prestream_s: float = 1.0              # vehicle time of setpoints before OFFBOARD
    climb_speed_m_s: float = 1.0
    climb_accel_m_s2: float = 0.5         # peak acceleration of each leg of the climb
    hover_s: float = 3.0                  # at the first point before the trajectory starts
    hold_s: float = 1.0                   # in Hold before Land
    land_timeout_s: float = 60.0          # vehicle time
    position_timeout_s: float = 10.0      # vehicle time without a position sample before giving up
    attitude_timeout_s: float = 5.0       # wall: no new ATTITUDE for this long (heartbeats or not) = stale
    position_gap_s: float = 1.0           # flying on the observer alone beyond the delay bound, then Hold/Land
    land_repeat_s: float = 1.0            # wall: Land is asked again at this period until landed and disarmed
    failsafe_wait_s: float = 60.0         # wall: how long the client keeps commanding Land after a failure
    silent_wait_s: float = 10.0           # wall: ... and how long it does so while the vehicle says nothing
    kick_s: float = 0.25                  # wall: resend the last setpoint when nothing came back (lockstep)
    spin_s: float = 0.0                   # wall: poll for the vehicle's answer this long before sleeping
                                          # (a lockstep simulator the client started itself; Session.recv)
    telemetry_gap_s: float = 0.5          # vehicle time between two ATTITUDEs beyond which the flight ends
    settle_s: float | None = None         # default: the params file's scenario.settle
    seed: int | None = None               # the simulator's seed, recorded only
    report: bool = True
    force: bool = False                   # write into an --out that already holds a flight
    signing_key: str | None = None        # file of a 32-byte MAVLink 2 signing key: sign everything we send
    param_link: str | None = None         # a link of its own where the client serves its PARAM table
    save_params: str | None = None        # write the final values as a params file extending the one flown
    position_source: str = "local"        # where the late positions come from: telemetry.POSITION_SOURCES
    param_timeout_s: float = 1.5          # wall: how long the vehicle has to answer a PARAM_REQUEST_READ
    ready_timeout_s: float = 60.0         # vehicle time: how long a TEMPORARILY_REJECTED mode change or
                                          # arming is retried (PX4 refuses both until EKF2 has converged)
    ready_retry_s: float = 0.5            # vehicle time between two tries
    truth: str | None = None              # a ground-truth link (PX4 SIH: udpin:127.0.0.1:19410)


class LoopStats:
    """The control loop's timing, in constant memory (running.RunningStats):
    a flight of any length keeps the same few kilobytes."""

    def __init__(self):
        self.steps = 0
        self.overruns = 0                 # scheduled steps that had no step of their own
        self.late = RunningStats(-0.05, 0.1, 3000)       # ATTITUDE time - scheduled time (s, vehicle)
        self.compute = RunningStats(0.0, 0.1, 10000)     # wall s from the ATTITUDE to our setpoint
        self.interval = RunningStats(0.0, 0.2, 4000)     # wall s between two setpoints
        self.kicks = 0                    # setpoints resent because nothing came back
        self._t_send = None

    def sent(self, wall: float, compute_s: float) -> None:
        self.steps += 1
        self.compute.add(compute_s)
        if self._t_send is not None:
            self.interval.add(wall - self._t_send)
        self._t_send = wall

    def summary(self, rate_hz: float) -> dict:
        period = 1.0 / rate_hz
        w = self.interval
        late_ms = (-5, -2, -1, 0, 1, 2, 5, 7.5, 10, 20, 100)
        return {
            "rate_hz": rate_hz, "steps": self.steps,
            "overruns": self.overruns,
            "overrun_pct": 100.0 * self.overruns / max(1, self.steps + self.overruns),
            "late_s": self.late.summary((50, 99, 99.9)),
            "late_hist_ms": {"edges": list(late_ms),
                             "counts": self.late.histogram([e * 1e-3 for e in late_ms])},
            "compute_s": self.compute.summary((50, 99, 99.9)),
            "compute_over_period": self.compute.count_above(period),
            "wall_interval_s": {**w.summary((50, 99)), "std": w.std},
            "wall_rate_hz": float(1.0 / w.mean) if w.n and w.mean > 0 else math.nan,
            "kicks": self.kicks,
        }


@dataclass
class Ending:
    reason: str = ""               # completed / interrupted / terminated / link lost / refused / fault / ...
    detail: str = ""
    actions: list = field(default_factory=list)      # what we did about it
    refused: list = field(default_factory=list)      # {"command", "result", "reason"}
    final_mode: str = ""
    t_hold: float | None = None    # vehicle time the heartbeat first showed Hold after we asked

    @property
    def ok(self) -> bool:
        return self.reason == "completed"


@dataclass
class FlightResult:
    out: Path | None
    ending: Ending
    loop: dict
    wall_s: float
    fly_wall_s: float
    exit_code: int


def load_trajectory(spec: str, yaw: float) -> Reference:
    if spec in BUILTIN:
        return make_reference(spec, yaw)
    path = Path(spec)
    if not path.exists():
        raise FlightConfigError(f"--trajectory {spec!r}: not one of {', '.join(BUILTIN)} and no such file")
    rows = []
    try:
        with open(path, newline="") as f:
            for n, row in enumerate(csv.reader(f), 1):
                if not row or row[0].lstrip().startswith("#"):
                    continue
                try:
                    vals = [float(v) for v in row]
                except ValueError:
                    if not rows and n == 1:
                        continue              # a header line
                    raise FlightConfigError(f"--trajectory {spec}: line {n}: not numbers: {row}") from None
                if len(vals) != 5 or not all(math.isfinite(v) for v in vals):
                    raise FlightConfigError(f"--trajectory {spec}: line {n}: need 5 finite numbers "
                                            f"(t, x, y, z, psi), got {row}")
                rows.append(vals)
    except OSError as e:
        raise FlightConfigError(f"--trajectory {spec}: cannot read: {e.strerror}") from None
    a = np.asarray(rows)
    if len(a) < 2:
        raise FlightConfigError(f"--trajectory {spec}: need at least two rows of t, x, y, z, psi")
    try:
        return Table(a[:, 0], a[:, 1:4], a[:, 4])
    except ValueError as e:
        raise FlightConfigError(f"--trajectory {spec}: {e}") from None


class Climb(Reference):
    """From where the vehicle is to the trajectory's first point, then a hover
    there; yaw held at the start yaw, so the trajectory begins from rest with
    the paper's yaw step, as the in-process flight does.  Like PX4's takeoff,
    it climbs straight up first and moves across in the air (a descent goes
    across first): a reference that moved across while the vehicle still sat
    on the ground left it behind at lift-off, and the catching up diverged
    (sitl.toml over MAVLink, circle, seeds 2 and 8 of 10, in both the earlier
    and the present tuning).  Each leg is a minimum-jerk path within the
    speed and the acceleration given (its peaks are 1.875 and 5.77 times
    distance / T and distance / T^2): a 1 s leg of 0.5 m asked for 2.9 m/s^2,
    the tilt limit, and its overshoot diverged too."""
    name = "climb"

    def __init__(self, start, end, yaw: float, speed: float, hover_s: float, t0: float, accel: float = 0.5):
        super().__init__(yaw)
        a, b = np.asarray(start, float), np.asarray(end, float)
        corner = np.array([a[0], a[1], b[2]]) if b[2] > a[2] else np.array([b[0], b[1], a[2]])
        self.legs = []                                  # (t start, T, from, to)
        t = t0
        for p, q in ((a, corner), (corner, b)):
            dist = float(np.linalg.norm(q - p))
            if dist > 0.0 or not self.legs:
                T = max(1.0, 1.875 * dist / speed, math.sqrt(5.7735 * dist / accel))
                self.legs.append((t, T, p, q))
                t += T
        self.T = t - t0
        self.t0, self.end_t = t0, t + hover_s

    def at(self, t: float) -> RefPoint:
        t_leg, T, a, b = next((leg for leg in self.legs if t < leg[0] + leg[1]), self.legs[-1])
        s = min(max((t - t_leg) / T, 0.0), 1.0)
        d = b - a
        p = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
        dp = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / T
        ddp = (60 * s - 180 * s ** 2 + 120 * s ** 3) / T ** 2
        return RefPoint(a + p * d, dp * d, ddp * d, self.yaw)


class Flight:
    """The session phases of one flight (module docstring).  Its rooms:
    Telemetry (the store), ControlStep (the laws and the setpoint),
    FlightLogger (the logs, as they go) and Guard (the bounds)."""

    def __init__(self, cfg: FlightConfig, params: Params | None = None):
        if not cfg.rate_hz > 0 or cfg.rate_hz > 1000:
            raise FlightConfigError(f"--rate {cfg.rate_hz}: must be in (0, 1000] Hz")
        if not cfg.duration_s > 0:
            raise FlightConfigError(f"--duration {cfg.duration_s}: must be positive")
        self.cfg = cfg
        self.endpoint = connstr.parse(cfg.connect)          # ConnectionStringError: exit 2
        self.params = params or load_params(cfg.params_path)
        self.veh = self.params.vehicle
        try:
            kd = controller_kind(cfg.controller)
        except ValueError as e:
            raise FlightConfigError(f"--controller: {e}") from None
        if not cfg.delay_observer:
            kd = replace(kd, delay_observer=False)
        if kd.outer == AUTOPILOT.outer and cfg.setpoint is SetpointKind.TORQUE:
            raise FlightConfigError("--controller autopilot flies on the vehicle's own controller: it takes "
                                    "position setpoints, not --setpoint torque")
        self.kind = kd
        self.traj = load_trajectory(cfg.trajectory, self.params.scenario.yaw)
        self.settle = self.params.scenario.settle if cfg.settle_s is None else cfg.settle_s
        self.period = 1.0 / cfg.rate_hz
        self.out = _out_dir(cfg.out, cfg.force) if cfg.out else None
        self._signing_key = read_signing_key(cfg.signing_key) if cfg.signing_key else None
        self._stop: str | None = None
        if cfg.position_source not in POSITION_SOURCES:
            raise FlightConfigError(f"--position-source {cfg.position_source!r}: use one of "
                                    f"{', '.join(POSITION_SOURCES)}")
        self.tel = Telemetry(lambda: self.session.target, cfg.position_source)
        self.gps_delay_ms: float | None = None   # gps_raw: the vehicle's EKF2_GPS_DELAY
        self._sigma_fly = RunningStats(0.0, 10.0, 1000)       # sigma(t) the observer compensated, trajectory steps
        self._sigma_true_fly = RunningStats(0.0, 10.0, 1000)  # the true delay of the sample in use (simulator)
        self.ctl = ControlStep(self.params, kd, cfg.setpoint)
        self.guard = Guard.from_config(self.params.guard)
        self.logger: FlightLogger | None = None
        self.pserver = None
        self.stats = LoopStats()
        self.ending = Ending()
        self.rows = 0
        self.true_settled_max = 0.0         # from the simulator's ground truth, when it sends it
        self.track = TrackingErrors()       # against a truth link: true and estimated errors, settled
        self.ekf_track = TrackingErrors()   # ... and the vehicle's own estimate's (LOCAL_POSITION_NED)
        self._last_sp = None
        self._t_att_wall = math.inf
        self._land_now = False
        self.phase = Phase.PRESTREAM
        self.free_running = False           # the vehicle's time goes on without our setpoints
        self.truth_link: TruthLink | None = None
        self.ready_retries = 0              # TEMPORARILY_REJECTED answers tried again (_not_ready_yet)
        self._waiting_for = None
        self._retry_at = math.inf

    @property
    def att(self):
        return self.tel.att

    # ------------------------------------------------------------ control
    def request_stop(self, reason: str) -> None:
        """Ask the flight to end safely at its next step (signal-safe)."""
        if self._stop is None:
            self._stop = reason

    def request_land_now(self) -> None:
        """A second request: skip the Hold, Land at once (signal-safe)."""
        self._land_now = True

    def _control(self, t: float, ref_at):
        return self.ctl.step(t, ref_at, self.tel, self.session.target)

    def _neutral(self, t: float, thrust_norm: float = 0.0):
        smp = self.tel.latest_sample
        return self.ctl.neutral(t, self.tel.att, self.session.target, thrust_norm,
                                smp.pos if smp is not None else None)

    def _request_lead(self) -> None:
        """A TIMESYNC stamped with the telemetry this setpoint answers."""
        if self.stats.steps % LEAD_REQUEST_EVERY == 0 and self.tel.att is not None:
            self.session.send(codec.timesync(*self.tel.lead.request(int(round(self.tel.att.t_s * 1e9)))))

    # ------------------------------------------------------------ messages
    def _handle(self, m) -> bool:
        return self.tel.handle(m)

    def _wait_attitude(self, t_next: float | None) -> None:
        """Read until an ATTITUDE at or after t_next (vehicle time), then take
        whatever else is already waiting.  Raises LinkLost."""
        s = self.session
        eps = 0.25 * self.period
        kick_at = s.wall() + self.cfg.kick_s
        while True:
            got = False
            for m in s.recv(0.02):
                if self._handle(m) and (t_next is None or self.att.t_s >= t_next - eps):
                    got = True
            s.service()
            if got:
                self._t_att_wall = s.wall()
                while True:                          # drain what is already queued
                    msgs = s.recv(0.0)
                    if not msgs:
                        break
                    for m in msgs:
                        self._handle(m)
                return
            if s.link_age_s() > self.cfg.link_timeout_s:
                raise LinkLost(f"no HEARTBEAT from the vehicle for {s.link_age_s():.1f} s")
            if self.tel.att is not None and s.wall() - self._t_att_wall > self.cfg.attitude_timeout_s:
                raise LinkLost(f"stale telemetry: no new ATTITUDE for {s.wall() - self._t_att_wall:.1f} s"
                               + (" (heartbeats still arrive)" if s.link_age_s() < 1.5 else ""))
            if s.wall() >= kick_at:
                kick_at = s.wall() + self.cfg.kick_s
                if self._last_sp is None and self.phase is Phase.PRESTREAM:
                    self._last_sp = self._neutral(0.0)  # disarmed: a level, zero-thrust first tick
                if self._last_sp is not None:        # a lockstep vehicle waits for a tick
                    self.stats.kicks += 1
                    s.send(self._last_sp.msg)
                if self._stop is not None and self.phase in (Phase.PRESTREAM, Phase.OFFBOARD, Phase.ARM):
                    return

    # ------------------------------------------------------------ flight
    def _warm(self) -> None:
        """Load the laws' numba kernels before the vehicle is waiting: the
        first step otherwise takes them from the disk cache in the air
        (0.26 s wall, a whole second of a 4x-real-time PX4)."""
        if not self.ctl.autopilot:
            from . import inprocess
            inprocess.fly(self.params, self.kind.name, "hover", duration=0.05)

    def run(self) -> FlightResult:
        wall0 = time.monotonic()
        self._warm()
        self.session = Session(self.endpoint, self.cfg.target, None, signing_key=self._signing_key,
                               spin_s=self.cfg.spin_s)
        fly_wall = [math.nan, math.nan]
        try:
            self.session.open()
            tgt = self.session.wait_heartbeat(self.cfg.timeout_s)    # NoHeartbeat: exit 2
            log.info("connected to system %d component %d (%s)", tgt[0], tgt[1],
                     self.session.state.status.mode_name)
            if self.cfg.setpoint is SetpointKind.TORQUE:
                self._check_torque_path()      # FlightConfigError: exit 2, before anything flies
            if self.cfg.position_source == "gps_raw":
                self._read_gps_delay()         # FlightConfigError: exit 2, before anything flies
            self.free_running = self._vehicle_clock_runs()
            if self.cfg.truth:
                self._open_truth()
            self._open_logs()                  # only now that the link is up
            if self.cfg.param_link:
                from .param_server import ParamServer
                self.pserver = ParamServer(self.cfg.param_link, self.params).open()
                log.info("serving the client's parameters on %s", self.cfg.param_link)
            self._rates()
            self._loop(fly_wall)
        except LinkLost as e:
            self._end("stale telemetry" if "stale" in str(e) else "link lost", str(e))
            self._land_until_down()
        except KeyboardInterrupt:
            self._end("interrupted", "a third signal: Land sent, not waiting")
            self._blind_land()
        except SessionError as e:
            self._end("vehicle not ready", str(e))
            self._abort_before_flight()
        finally:
            self.session.close()
            if self.session.tlog is not None:
                self.session.tlog.close()
            if self.logger is not None:
                self.logger.close()
            if self.truth_link is not None:
                self.truth_link.close()
            if self.pserver is not None:
                self.pserver.close()
                if self.cfg.save_params:
                    self.pserver.save(self.cfg.save_params)
        self._check_truth()
        wall = time.monotonic() - wall0
        loop = self.stats.summary(self.cfg.rate_hz)
        code = 0 if self.ending.ok else 1
        res = FlightResult(self.out, self.ending, loop, wall, fly_wall[1] - fly_wall[0], code)
        if self.logger is not None:
            self.logger.info(self._info(res))
        return res

    def _open_logs(self) -> None:
        if self.out is None:
            return
        if str(self.out) != str(self.cfg.out):
            log.warning("--out %s already holds a flight: this one goes to %s (--force overwrites)",
                        self.cfg.out, self.out)
        try:
            self.out.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise FlightConfigError(f"--out {self.cfg.out}: cannot create it: {e.strerror}") from None
        self.session.tlog = TlogWriter(self.out / "flight.tlog")
        self.logger = FlightLogger(self.out)
        self.logger.info(self._info(None))

    def _check_truth(self) -> None:
        """A flight whose true settled error (the simulator's ground truth)
        exceeded the guard's bound did not complete, whatever the estimate said.
        Against a truth link (a real autopilot's simulator), the estimator's
        mean offset is taken out first (running.TrackingErrors): EKF2 sits
        0.3-0.5 m off in height on the ground, and that is not the controller's;
        what remains is judged against twice the bound."""
        bound = self.params.guard.max_error
        if self.truth_link is not None and self.track.n:
            self.true_settled_max = max(self.track.summary()["true"]["max"])
            # the vehicle's own estimator is not the client's: its error may come on top of the
            # bound, up to the bound again (PX4 SIH's EKF2 height wanders by a metre in 10 minutes)
            bound *= 2.0
        if self.ending.ok and self.true_settled_max > bound:
            self.ending.reason = "diverged"
            self.ending.detail = (f"true tracking error {self.true_settled_max:.3f} m after {self.settle:g} s "
                                  f"exceeds {bound:g} m (guard.max_error"
                                  f"{' x 2 against a truth link' if self.truth_link is not None else ''})")
            log.warning("ending the flight: %s (%s)", self.ending.reason, self.ending.detail)

    def _await(self, request, match, timeout_s: float, tries: int = 3):
        """Send `request` (a message) and read until a message for which
        match(m) is true; the request is sent `tries` times within timeout_s.
        Returns the message, or None.  Before the flight: a lockstep vehicle
        whose link has latency takes the request only as its time goes on,
        so the level, zero-thrust tick of _wait_attitude goes out every
        kick_s (a vehicle that answers at once never gets one)."""
        s = self.session
        kick_at = s.wall() + self.cfg.kick_s
        for _ in range(tries):
            s.send(request)
            t_end = s.wall() + timeout_s / tries
            while s.wall() < t_end:
                if s.wall() >= kick_at:
                    kick_at = s.wall() + self.cfg.kick_s
                    self.stats.kicks += 1
                    s.send(self._neutral(0.0).msg)
                for m in s.recv(0.05):
                    self._handle(m)
                    if (m.get_srcSystem(), m.get_srcComponent()) == tuple(s.target) and match(m):
                        return m
                s.service()
        return None

    def _read_param(self, name: str):
        """A vehicle parameter (PARAM_REQUEST_READ by name, answered by
        PARAM_VALUE) as a float, or None if the vehicle has none.  PX4 sends
        an INT32 parameter's bytes in the float field (MAV_PARAM_TYPE 6):
        those are read back as the integer."""
        def match(m):
            if m.get_type() != "PARAM_VALUE":
                return False
            pid = m.param_id.decode("ascii", "replace") if isinstance(m.param_id, bytes) else m.param_id
            return pid.rstrip("\x00") == name
        m = self._await(codec.param_request_read(*self.session.target, name), match, self.cfg.param_timeout_s)
        if m is None:
            return None
        return codec.param_number(float(m.param_value), int(m.param_type))

    def _read_gps_delay(self) -> None:
        """--position-source gps_raw: what turns a GPS_RAW_INT into a late
        position sample in the vehicle's local frame (Telemetry._with_local_height):
        - EKF2_GPS_DELAY (ms), read here: GPS_RAW_INT is stamped when the fix
          arrived, so the fix's own time is the stamp minus it;
        - HOME_POSITION (asked for in _rates): home geodetic and in the local
          frame, so that a fix lands in the frame of LOCAL_POSITION_NED;
        - the height: EKF2's local z follows its height reference
          (EKF2_HGT_REF), not the fix's altitude, so a sample's z is the
          vehicle's own local z at the fix's time (LOCAL_POSITION_NED,
          interpolated): the late channel is north and east.
        A vehicle without EKF2_GPS_DELAY is no PX4: a FlightConfigError (exit 2)."""
        name = "EKF2_GPS_DELAY"
        v = self._read_param(name)
        if v is None:
            raise FlightConfigError(f"--position-source gps_raw: the vehicle has no parameter {name} "
                                    f"(no PARAM_VALUE within {self.cfg.param_timeout_s:g} s)")
        if not (math.isfinite(v) and 0.0 <= v <= 5000.0):
            raise FlightConfigError(f"--position-source gps_raw: the vehicle's {name} is {v:g} ms (need 0..5000)")
        self.gps_delay_ms = v
        self.tel.gps_delay_s = v * 1e-3
        log.info("%s = %g ms: GPS_RAW_INT fixes are that old when stamped", name, v)

    def _vehicle_clock_runs(self, wait_s: float = 0.15) -> bool:
        """Does the vehicle's time go on without our setpoints?  A real PX4
        (and sim-bridge in real time) yes; a lockstep simulator waits for
        them and stays where it is.  A free-running vehicle stamps its
        messages on its own schedule (PX4 SIH: multiples of its 4 ms step,
        so ATTITUDE asked for at 100 Hz comes 4 to 16 ms apart), and the
        loop asks it for ATTITUDE faster than it steps (_rates)."""
        s = self.session
        t_end = s.wall() + wait_s
        first = self.att.t_s if self.att is not None else None
        while s.wall() < t_end:
            for m in s.recv(0.02):
                if self._handle(m):
                    if first is None:
                        first = self.att.t_s
                    elif self.att.t_s > first:
                        return True
            s.service()
        return False

    def _open_truth(self) -> None:
        """--truth: the simulator's true state, in the frame of the vehicle's
        LOCAL_POSITION_NED: about its GPS_GLOBAL_ORIGIN (asked for here)."""
        self.truth_link = TruthLink(self.cfg.truth).open()       # LinkError: exit 2
        if self.tel.origin is None and not self._request_origin():
            raise FlightConfigError(f"--truth {self.cfg.truth}: the vehicle sends no GPS_GLOBAL_ORIGIN, "
                                    "so its truth cannot be put in its local frame")

    def _request_origin(self) -> bool:
        """The vehicle's GPS_GLOBAL_ORIGIN (MAV_CMD_REQUEST_MESSAGE) into the telemetry; False if none came."""
        m = self._await(codec.command_long(*self.session.target, 512, (MSG_GPS_GLOBAL_ORIGIN,)),
                        lambda m: m.get_type() == "GPS_GLOBAL_ORIGIN", 1.0)
        if m is not None:
            self.tel.set_origin(codec.decode_gps_global_origin(m))
        return m is not None

    def _take_truth(self, tv: float) -> None:
        """The truth link's newest state, carried to this step (telemetry's GT_*)."""
        self.truth_link.poll(tv, self.tel.origin)
        st = self.truth_link.at(tv)
        if st is not None:
            tr = self.tel.truth
            tr["GT_POS"], tr["GT_VEL"], tr["GT_ATT"] = (tuple(v.tolist()) for v in st)

    def _check_torque_path(self) -> None:
        """--setpoint torque needs a vehicle that takes SET_ACTUATOR_CONTROL_TARGET
        in offboard: PX4 did up to v1.13; since v1.14 it has no MAVLink path for
        torque setpoints (and advertises no MAV_PROTOCOL_CAPABILITY_SET_ACTUATOR_TARGET).
        Refused here, before anything arms (FlightConfigError, exit 2)."""
        m = self._await(codec.command_long(*self.session.target, 512, (MSG_AUTOPILOT_VERSION,)),
                        lambda m: m.get_type() == "AUTOPILOT_VERSION", 1.5)
        if m is None:
            log.warning("no AUTOPILOT_VERSION from the vehicle: cannot tell whether it takes torque setpoints")
            return
        if not m.capabilities & CAP_SET_ACTUATOR_TARGET:
            ver = codec.version_name(m.flight_sw_version)
            raise FlightConfigError(
                f"--setpoint torque: the vehicle ({ver}) takes no SET_ACTUATOR_CONTROL_TARGET (no "
                f"SET_ACTUATOR_TARGET capability; PX4 has had no MAVLink path for torque setpoints since "
                f"v1.14): fly --setpoint attitude")

    def _rates(self) -> None:
        """ATTITUDE and ODOMETRY at the control rate (ATTITUDE faster from a
        free-running vehicle: _vehicle_clock_runs); streams the client does not
        use (ATTITUDE_QUATERNION, HIGHRES_IMU, GPS_RAW_INT: the same samples as
        LOCAL_POSITION_NED) off, so each step has less to decode.  Sent without
        waiting: setpoints flow meanwhile (a lockstep vehicle with link latency
        needs them to advance), and the answers are checked before OFFBOARD."""
        s = self.session
        att_hz = self.cfg.rate_hz * (ATT_OVERSAMPLE if self.free_running else 1.0)
        wanted = ((MSG_ATTITUDE, "ATTITUDE", 1e6 / att_hz), (MSG_ODOMETRY, "ODOMETRY", 1e6 / self.cfg.rate_hz),
                  (31, "ATTITUDE_QUATERNION", -1), (105, "HIGHRES_IMU", -1))
        # the position message of the other sources off: one of them carries the late positions
        src = self.cfg.position_source
        if src != "gps_raw":
            wanted += ((24, "GPS_RAW_INT", -1),)
        if src == "external":                 # (gps_raw takes its height from it)
            wanted += ((32, "LOCAL_POSITION_NED", -1),)
        self._rate_cmds = []
        if src == "gps_raw":                  # the origin of the fixes' lat/lon, at once
            self._rate_cmds.append(s.start_command(512, (242,), "REQUEST_MESSAGE HOME_POSITION"))
        for mid, name, interval_us in wanted:
            what = "off" if interval_us < 0 else f"{1e6 / interval_us:g} Hz"
            self._rate_cmds.append(s.start_command(511, (mid, interval_us), f"SET_MESSAGE_INTERVAL {name} {what}"))

    def _rates_answered(self) -> bool:
        """All rate requests answered; the refused ones noted (the vehicle's default rate stays)."""
        if any(not c.done for c in self._rate_cmds):
            return False
        for c in self._rate_cmds:
            if not c.accepted:
                r = c.refusal()
                self.ending.refused.append({"command": c.label, "result": r.result, "reason": r.reason})
                log.warning("%s; continuing with the vehicle's default rate", r)
        self._rate_cmds = []
        return True

    def _end(self, reason: str, detail: str) -> None:
        if not self.ending.reason:
            self.ending.reason, self.ending.detail = reason, detail
            (log.info if reason == "completed" else log.warning)("ending the flight: %s%s", reason,
                                                                  f" ({detail})" if detail else "")

    def _not_ready_yet(self, c: Command, tv: float, t_stream0: float) -> bool:
        """A TEMPORARILY_REJECTED mode change or arming (PX4 for its first
        seconds: "Arming denied: Resolve system health failures first", until
        EKF2 has converged) is tried again every ready_retry_s of vehicle
        time, until ready_timeout_s after the setpoints began; what the
        vehicle said is logged once."""
        if c.result != TEMPORARILY_REJECTED or tv - t_stream0 > self.cfg.ready_timeout_s:
            return False
        why = c.reason or self.session.recent_statustext(2.0) or "no reason given"
        if why != self._waiting_for:
            log.info("%s: the vehicle is not ready (%s); trying again every %g s for up to %g s",
                     c.label, why, self.cfg.ready_retry_s, self.cfg.ready_timeout_s)
            self._waiting_for = why
        self.ready_retries += 1
        self._retry_at = tv + self.cfg.ready_retry_s
        return True

    def _refused(self, c: Command) -> None:
        r = self.session.refusal(c)
        self.ending.refused.append({"command": r.command, "result": r.result, "reason": r.reason})
        self._end("refused", str(r))

    def _blind_land(self) -> None:
        """Last words: ask for Land, without waiting for answers."""
        s = self.session
        if s.conn is None or s.target is None:
            return
        main, sub = codec.MODES["land"]
        s.send(codec.set_mode(*s.target, main, sub))
        self.ending.actions.append("sent Land (not waiting for an answer)")

    def _operator_took_over(self, st) -> bool:
        """A mode change we did not ask for, with no failsafe behind it."""
        ours = {codec.MODES["hold"], codec.MODES["land"], codec.MODES["offboard"]}
        return (st.main_mode, st.sub_mode) not in ours and st.system_status != FAILSAFE_STATUS \
            and "failsafe" not in self.session.recent_statustext(5.0).lower()

    def _land_until_down(self) -> None:
        """After a failure in the air: ask for Land every land_repeat_s until
        the vehicle is landed and disarmed, or the operator takes over, or the
        vehicle has not been heard of for failsafe_wait_s."""
        s = self.session
        if s.conn is None or s.target is None:
            return
        st = s.state.status
        if st is not None and not st.armed:
            self.ending.actions.append("the vehicle was disarmed: nothing to land")
            return
        main, sub = codec.MODES["land"]
        t_end = s.wall() + self.cfg.failsafe_wait_s
        next_land = next_disarm = 0.0
        asked = 0
        while s.wall() < t_end:
            for m in s.recv(0.05):
                self._handle(m)
            s.service()
            if self._last_sp is not None:
                s.send(self._last_sp.msg)            # keep a lockstep vehicle's time going
            st = s.state.status
            now = s.wall()
            if st is not None and not st.armed:
                self.ending.actions.append(f"landed and disarmed (Land asked {asked} times)")
                break
            if st is not None and self._operator_took_over(st):
                self.ending.actions.append(f"operator took over ({st.mode_name}): stopped commanding")
                break
            if s.link_age_s() > self.cfg.silent_wait_s:
                self.ending.actions.append(f"vehicle silent for {s.link_age_s():.0f} s: gave up "
                                           f"(Land asked {asked} times)")
                break
            on_ground = s.state.landed_state == LANDED_ON_GROUND
            if st is not None and on_ground and now >= next_disarm:
                s.send(codec.command_long(*s.target, 400, (0.0, 0.0)))   # PX4 also auto-disarms
                next_disarm = now + self.cfg.land_repeat_s
            elif (st is None or (st.main_mode, st.sub_mode) != (main, sub)) and now >= next_land:
                s.send(codec.set_mode(*s.target, main, sub, confirmation=asked))
                asked += 1
                next_land = now + self.cfg.land_repeat_s
        else:
            self.ending.actions.append(f"vehicle not down after {self.cfg.failsafe_wait_s:g} s "
                                       f"(Land asked {asked} times)")
        self.ending.final_mode = s.state.status.mode_name if s.state.status else ""

    def _loop(self, fly_wall) -> None:
        cfg = self.cfg
        s = self.session
        t_sched = None
        t_stream0 = t_phase = None
        t0 = None
        cmd: Command | None = None
        climb = hold_ref = None
        offboard_seen = False
        wall_loop = time.monotonic()
        while self.phase is not Phase.DONE:
            self._wait_attitude(None if t_sched is None else t_sched + self.period)
            if self.att is None:                 # stopped before the vehicle said anything
                self._end(*self._stop_reason())
                return
            wall_att = s.wall()
            tv = self.att.t_s
            if self.truth_link is not None:
                self._take_truth(tv)
            # schedule: one step per period of vehicle time
            gap = tv - t_sched if t_sched is not None else 0.0
            if t_sched is None:
                t_sched = tv
            else:
                t_sched += self.period
                late = tv - t_sched
                if late >= self.period * 0.75:
                    missed = int((late + 0.25 * self.period) // self.period)
                    self.stats.overruns += missed
                    t_sched += missed * self.period
                self.stats.late.add(tv - t_sched)
            if t_stream0 is None:
                t_stream0 = tv

            st = s.state.status
            if self._stop is not None and self.phase < Phase.HOLD:
                self._end(*self._stop_reason())
                if self.phase <= Phase.ARM:
                    self._abort_before_flight()
                    return
                self.phase, t_phase, cmd = Phase.HOLD, tv, s.set_mode_command("hold")
                self.ending.actions.append("asked for Hold")
                hold_ref = self.ctl.hold_ref(self.att)

            if self._land_now and Phase.CLIMB <= self.phase < Phase.LAND:
                self._end(*self._stop_reason())
                self.phase, t_phase, cmd = Phase.LAND, tv, s.set_mode_command("land")
                self.ending.actions.append("asked for Land (second signal)")
                hold_ref = hold_ref or self.ctl.hold_ref(self.att)
            # a gap in the telemetry while flying: the estimates are stale and the
            # vehicle may be in its offboard-loss failsafe already; bring it down
            if gap > cfg.telemetry_gap_s and self.phase in (Phase.CLIMB, Phase.FLY):
                self._end("link gap", f"{gap:.2f} s without telemetry (more than {cfg.telemetry_gap_s:g} s)")
                self.phase, t_phase, cmd = Phase.LAND, tv, s.set_mode_command("land")
                self.ending.actions.append("asked for Land (link gap)")
                hold_ref = None
            # the vehicle left OFFBOARD on its own (failsafe, pilot): seen before the
            # laws run, whose estimates a failsafe's gap has made worthless
            if st is not None and self.phase in (Phase.CLIMB, Phase.FLY):
                if st.offboard:
                    offboard_seen = True
                elif offboard_seen:
                    if self._operator_took_over(st):
                        self._end("operator took over", f"the vehicle is in {st.mode_name}, not asked by us")
                        self.ending.actions.append("left the vehicle to the operator")
                        self.phase = Phase.DONE
                    else:
                        why = self.session.recent_statustext(5.0) or f"now in {st.mode_name}"
                        self._end("vehicle left OFFBOARD", f"failsafe: {why}")
                        self.phase, t_phase, cmd = Phase.LAND, tv, s.set_mode_command("land")
                        self.ending.actions.append("asked for Land (vehicle failsafe)")
                        hold_ref = None
            sp = o = i = None
            ph = self.phase
            try:
                if ph is Phase.PRESTREAM:
                    sp = self._neutral(tv)
                    if self._ready(tv, t_stream0):
                        cmd = s.set_mode_command("offboard")
                        self.phase = Phase.OFFBOARD
                elif ph in (Phase.OFFBOARD, Phase.ARM):          # waiting for the answer
                    sp = self._neutral(tv)
                    if cmd is not None and cmd.done and not cmd.accepted:
                        if self._not_ready_yet(cmd, tv, t_stream0):
                            cmd = None                    # asked again at the next try (_retry)
                        else:
                            self._refused(cmd)
                            self._abort_before_flight()
                            return
                    if cmd is None:
                        if tv >= self._retry_at:
                            cmd = s.set_mode_command("offboard") if ph is Phase.OFFBOARD else s.arm_command(True)
                    elif cmd.done and ph is Phase.OFFBOARD:
                        cmd = s.arm_command(True)
                        self.phase = Phase.ARM
                    elif cmd.done:
                        self.ctl.reset(tv, self.tel)
                        r0 = self.traj.at(0.0)
                        climb = Climb(self.tel.latest_sample.pos, r0.pos, float(self.att.euler[2]),
                                      cfg.climb_speed_m_s, cfg.hover_s, tv, cfg.climb_accel_m_s2)
                        log.info("armed; climbing to (%.2f, %.2f, %.2f) m in %.1f s", *r0.pos, climb.T)
                        self._climb = climb
                        self.guard.start(tv)
                        self.phase = Phase.CLIMB
                        sp, o, i = self._control(tv, climb.at)
                elif ph is Phase.CLIMB:
                    sp, o, i = self._control(tv, climb.at)
                    breach = self._watch(tv, o, climb.at)
                    if breach is not None:
                        self._diverged(breach)
                        self.phase, t_phase, cmd = Phase.HOLD, tv, s.set_mode_command("hold")
                        hold_ref = None
                    elif tv >= climb.end_t - 1e-9:
                        t0 = tv
                        fly_wall[0] = time.monotonic()
                        log.info("flying %s with %s (%s setpoints) for %g s", self.traj.name,
                                 self.kind.name, cfg.setpoint.value, cfg.duration_s)
                        self.phase = Phase.FLY
                elif ph is Phase.FLY:
                    sp, o, i = self._control(tv, lambda t: self.traj.at(t - t0))
                    breach = self._watch(tv, o, lambda t: self.traj.at(t - t0))
                    if breach is not None:
                        fly_wall[1] = time.monotonic()
                        self._diverged(breach)
                        self.phase, t_phase, cmd = Phase.HOLD, tv, s.set_mode_command("hold")
                        hold_ref = None
                    elif tv - t0 >= cfg.duration_s - 1e-9:
                        fly_wall[1] = time.monotonic()
                        self._end("completed", f"{cfg.duration_s:g} s of {self.traj.name}")
                        self.phase, t_phase, cmd = Phase.HOLD, tv, s.set_mode_command("hold")
                        self.ending.actions.append("asked for Hold")
                        hold_ref = self.ctl.hold_ref(self.att)
                elif ph is Phase.HOLD:
                    sp, o, i = self._control_or_hover(tv, hold_ref)
                    if self.ending.t_hold is None and st is not None and \
                            (st.main_mode, st.sub_mode) == codec.MODES["hold"]:
                        self.ending.t_hold = tv
                    if cmd.done and tv - t_phase >= cfg.hold_s:
                        if not cmd.accepted:
                            self._note_refusal(cmd)
                        cmd = s.set_mode_command("land")
                        self.ending.actions.append("asked for Land")
                        self.phase, t_phase = Phase.LAND, tv
                elif ph is Phase.LAND:
                    sp, o, i = self._control_or_hover(tv, hold_ref)
                    if cmd.done and st is not None and (st.main_mode, st.sub_mode) != codec.MODES["land"] \
                            and not self._landed() and s.wall() - cmd.t_sent >= cfg.land_repeat_s:
                        cmd = s.set_mode_command("land")             # again, at a steady rate
                    if cmd.done and not cmd.accepted:
                        self._note_refusal(cmd)
                        self.ending.actions.append("Land refused: leaving the vehicle to its own failsafe")
                        self.phase = Phase.DONE
                    elif self._landed():
                        self.ending.actions.append("landed")
                        if st is not None and st.armed:
                            cmd = s.arm_command(False)
                            self.phase = Phase.DISARM
                        else:
                            self.phase = Phase.DONE
                    elif tv - t_phase > cfg.land_timeout_s:
                        self.ending.actions.append(f"not landed after {cfg.land_timeout_s:g} s; left in Land")
                        self.phase = Phase.DONE
                elif ph is Phase.DISARM:
                    sp, o, i = self._control_or_hover(tv, hold_ref)
                    if cmd.done or (st is not None and not st.armed):
                        if cmd.done and not cmd.accepted and st is not None and st.armed:
                            self._note_refusal(cmd)
                        else:
                            self.ending.actions.append("disarmed")
                        self.phase = Phase.DONE
            except ControllerFault as e:
                self._end("controller fault", str(e))
                sp = self._neutral(tv, self.veh.hover_thrust_norm)
                if self.phase < Phase.HOLD:
                    self.phase, t_phase, cmd = Phase.HOLD, tv, s.set_mode_command("hold")
                    self.ending.actions.append("asked for Hold")
                    hold_ref = None
            if sp is None:
                sp = self._neutral(tv)
            with s.batch():                           # the setpoint and its TIMESYNC: one datagram
                s.send(sp.msg)
                self._request_lead()
            self._last_sp = sp
            if self.pserver is not None:
                new = self.pserver.poll(tv)
                if new is not None:                   # a live change: from the next step on
                    self.params = new
                    self.ctl.apply(new)
                    g = new.guard
                    self.guard.max_error, self.guard.max_tilt = g.max_error, g.max_tilt
                    self.guard.max_innovation, self.guard.persist = g.max_innovation, g.persist
            now = s.wall()
            self.stats.sent(now, now - wall_att)
            if o is not None:
                self._row(tv, tv - t0 if t0 is not None else tv - climb.end_t, ph, sp, o, i, now - wall_att)
        self.ending.final_mode = s.state.status.mode_name if s.state.status else ""
        log.info("flight loop done after %.1f s wall", time.monotonic() - wall_loop)

    def position_report(self) -> dict:
        """Where the late positions came from and the delay sigma(t) the
        observer compensated over the trajectory (the age of the sample in
        use at each step), beside the simulator's true delay of that sample."""
        def st(a: RunningStats):
            return {"mean": a.mean, "max": a.max if a.n else math.nan, "steps": a.n}
        src = self.cfg.position_source
        return {"source": src, "message": POSITION_SOURCES[src],
                "ekf2_gps_delay_ms": self.gps_delay_ms,
                "samples": self.tel.counts["position_samples"],
                "sigma_s": st(self._sigma_fly), "true_sigma_s": st(self._sigma_true_fly)}

    def truth_summary(self) -> dict | None:
        """Against a truth link: running.TrackingErrors' summary of the settled
        trajectory, and under "vehicle_estimator" the vehicle's own estimate's
        error (truth - LOCAL_POSITION_NED): EKF2's, whatever the client flew on."""
        if self.truth_link is None:
            return None
        return {**self.track.summary(), "vehicle_estimator": self.ekf_track.summary()["estimator"]}

    def _stop_reason(self):
        r = self._stop or "stopped"
        return ("interrupted" if "SIGINT" in r or "Ctrl-C" in r else
                "terminated" if "SIGTERM" in r else "stopped"), r

    def _abort_before_flight(self) -> None:
        """Not flying yet: make sure the vehicle is not left in OFFBOARD, armed."""
        s = self.session
        st = s.state.status
        if st is not None and st.armed:
            s.start_command(400, (0.0, 0.0), "disarm")
            self.ending.actions.append("asked to disarm")
        hold = s.set_mode_command("hold")
        self.ending.actions.append("asked for Hold")

        def settled() -> bool:               # answered, and the heartbeat shows the result
            st = s.state.status
            if any(not c.done for c in s.commands):
                return False
            return not hold.accepted or (st is not None and (st.main_mode, st.sub_mode) == codec.MODES["hold"])

        t_end = s.wall() + 2.0               # PX4 heartbeats come at 1 Hz
        while s.wall() < t_end and not settled():
            s.recv(0.02)
            s.service()
            if self._last_sp is not None:
                s.send(self._last_sp.msg)           # keep a lockstep vehicle answering
        self.ending.final_mode = s.state.status.mode_name if s.state.status else ""

    def _note_refusal(self, c: Command) -> None:
        r = self.session.refusal(c)
        self.ending.refused.append({"command": r.command, "result": r.result, "reason": r.reason})

    def _diverged(self, breach) -> None:
        self._end("diverged", str(breach))
        self.ending.actions.append("asked for Hold (guard)")

    def _watch(self, tv: float, o, ref_at):
        """The guard's look at this step: estimated error against the
        reference, measured tilt, the delay observer's innovation; and the
        position's age: through a gap the observer flies on its own estimate,
        beyond the delay bound plus position_gap_s the flight ends."""
        age = tv - self.ctl.newest_sample_t
        bound = self.params.controller.delay_history_s - 0.5 + self.cfg.position_gap_s
        if age > bound and math.isfinite(self.ctl.newest_sample_t):
            return Breach("stale position", f"newest position sample {age:.2f} s old > {bound:.2f} s", tv)
        err = self.ctl.position_estimate() - ref_at(tv).pos
        if self.ctl.autopilot and self.phase is Phase.CLIMB:
            # the vehicle's own controller lifts off in its own time (PX4: the
            # spool-up after arming, its takeoff ramp): judged from the hover on
            err = np.zeros(3)
        phi, theta = float(self.att.euler[0]), float(self.att.euler[1])
        innov = o.observer.innovation if self.kind.delay_observer else None
        return self.guard.update(tv, err, tilt_of(phi, theta), innov)

    def _control_or_hover(self, tv, ref):
        if ref is None:
            return self._neutral(tv, self.veh.hover_thrust_norm), None, None
        return self._control(tv, lambda t: ref)

    def _landed(self) -> bool:
        st = self.session.state
        if st.status is not None and not st.status.armed:
            return True
        if st.landed_state is not None:
            return st.landed_state == LANDED_ON_GROUND
        gt = self.tel.truth.get("GT_POS")
        z = gt[2] if gt is not None else (self.tel.latest_sample.pos[2] if self.tel.latest_sample else math.nan)
        return z < 0.05 and (self.tel.vel is None or abs(self.tel.vel[2]) < 0.1)

    def _ready(self, tv: float, t_stream0: float) -> bool:
        """Health and position check, and enough setpoints streamed."""
        if tv - t_stream0 < self.cfg.prestream_s or not self._rates_answered():
            return False
        st = self.session.state
        missing = []
        if self.tel.latest_sample is None:
            what = POSITION_SOURCES[self.cfg.position_source].split(" (")[0]
            if self.cfg.position_source == "gps_raw" and self.tel.home is None and self.tel.origin is None:
                what += " and HOME_POSITION"
            missing.append(f"a position ({what})")
        if st.sensors_present is not None and st.sensors_health is not None:
            bad = st.sensors_present & ~st.sensors_health & (1 | 2 | 32)   # gyro, accel, GPS
            if bad:
                missing.append(f"healthy sensors (SYS_STATUS health bits 0x{bad:x} clear)")
        if not missing:
            return True
        if tv - t_stream0 > self.cfg.position_timeout_s:
            raise SessionError(f"the vehicle has no {' and no '.join(missing)} after "
                               f"{self.cfg.position_timeout_s:g} s")
        return False

    # ------------------------------------------------------------ logs
    def _row(self, tv, t, ph, sp, o, i, compute_s) -> None:
        tel, ctl = self.tel, self.ctl
        g = tel.truth3
        att = self.att
        vel = tuple(tel.vel) if tel.vel is not None else nan3()
        if self.kind.delay_observer:
            sig = o.observer.sigma_s
        else:
            sig = tv - ctl.meas_t if math.isfinite(ctl.meas_t) else math.nan
        if i is not None:
            d_att, S_att = tuple(i.d_hat), tuple(i.law.S)
            U = (*sp.torque_nm, sp.thrust_n)
        else:
            d_att, S_att = nan3(), nan3()
            U = (math.nan, math.nan, math.nan, sp.thrust_n)
        ref = self.traj.at(t) if ph is Phase.FLY else (self._climb.at(tv) if ph is Phase.CLIMB else None)
        rp = (*ref.pos, ref.yaw) if ref is not None else (math.nan,) * 4
        gt_pos = g("GT_POS")
        if ph is Phase.FLY and math.isfinite(sig):
            self._sigma_fly.add(sig)
            self._sigma_true_fly.add(ctl.sig_true)
        if ref is not None and t >= self.settle and all(map(math.isfinite, gt_pos)):
            if self.truth_link is not None:         # judged with the estimator's offset taken out
                self.track.add(gt_pos, o.observer.pos, ref.pos)
                ekf = self.tel.local_at(tv)
                if ekf is not None:
                    self.ekf_track.add(gt_pos, ekf, ref.pos)
            else:
                self.true_settled_max = float(max(self.true_settled_max,
                                                  *(abs(g - r) for g, r in zip(gt_pos, ref.pos))))
        if self.logger is None:
            self.rows += 1
            return
        self.logger.row((
            t, *gt_pos, *g("GT_ATT"), *g("GT_VEL"),
            *rp, *o.attitude_sp, o.thrust_n,
            *ctl.meas, sig, ctl.sig_true,
            *o.observer.pos, *o.observer.vel,
            *g("GT_DATT"), *g("GT_DPOS"), *d_att, *o.d_hat,
            *S_att, *o.law.S_hat, *U,
            tv, int(ph), *att.euler, *vel, self.stats.late.last if self.stats.late.n else 0.0, compute_s,
            ctl.lead_s))
        self.rows += 1

    def _info(self, res: FlightResult | None) -> dict:
        s = self.session
        info = {
            "config": {k: (v.value if isinstance(v, enum.Enum) else v) for k, v in asdict(self.cfg).items()},
            "controller": self.kind.name, "delay_observer": self.kind.delay_observer,
            "trajectory": self.traj.name, "settle_s": self.settle,
            "vehicle": {"system": s.target[0] if s.target else None,
                        "component": s.target[1] if s.target else None},
            "ending": asdict(self.ending),
            "guard": {"bounds": asdict(self.params.guard), "worst": self.guard.worst,
                      "true_settled_max_m": self.true_settled_max},
            "truth_link": ({"connect": self.cfg.truth, "samples": self.truth_link.samples,
                            "settled": self.truth_summary()} if self.truth_link is not None else None),
            "free_running": self.free_running, "ready_retries": self.ready_retries,
            "lead": {"lead_s": self.tel.lead.lead_s, "samples": self.tel.lead.samples,
                     "about": "TIMESYNC tc1 - ts1 with ts1 the stamp of the telemetry a setpoint answers"},
            "position_source": self.position_report(),
            "param_changes": self.pserver.changes if self.pserver else [],
            "param_refused": self.pserver.refused if self.pserver else [],
            "messages": {"rx": s.rx, "tx": s.tx, "bad": s.bad, "foreign_datagrams": s.foreign,
                         "unsigned_rejected": s.unsigned_rejected, **self.tel.counts},
        }
        if res is None:
            info["ending"]["reason"] = info["ending"]["reason"] or "in flight (or killed)"
        else:
            info.update({"loop": res.loop, "wall_s": res.wall_s, "fly_wall_s": res.fly_wall_s,
                         "exit_code": res.exit_code})
        return info


def read_signing_key(path: str) -> bytes:
    try:
        return keyfile.read_signing_key(path)
    except keyfile.SigningKeyError as e:
        raise FlightConfigError(str(e)) from None


def _holds_flight(p: Path) -> bool:
    return p.is_dir() and any((p / f).exists() for f in LOG_FILES)


def _out_dir(out: str, force: bool) -> Path:
    """--out: a directory that holds no flight yet.  One that does is never
    overwritten unless --force: the flight goes to the next free numbered
    directory beside it (out/fly.2, out/fly.3, ...).  A file or an unwritable
    place is refused before anything is opened."""
    p = Path(out)
    if p.exists() and not p.is_dir():
        raise FlightConfigError(f"--out {out}: exists and is not a directory")
    if _holds_flight(p) and not force:
        n = 2
        while _holds_flight(Path(f"{out}.{n}")) or Path(f"{out}.{n}").is_file():
            n += 1
        p = Path(f"{out}.{n}")
    parent = p if p.exists() else next((q for q in p.parents if q.exists()), Path("."))
    if not os.access(parent, os.W_OK):
        raise FlightConfigError(f"--out {out}: {parent} is not writable")
    return p


def fly(cfg: FlightConfig) -> FlightResult:
    """Fly, then (if cfg.report and there is an output directory) write the report."""
    flight = Flight(cfg)
    res = flight.run()
    if cfg.report and res.out is not None and flight.rows:
        from . import report
        report.build(res.out)
    return res
