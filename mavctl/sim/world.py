"""The world a flight happens in: the plant (eq. 1 with the plant's own
constants, eq. 2 with rotor limits and motor lag), the disturbances, ground
contact and every sensor, on one simulated clock.

The plant's constants come from the params file's [plant] section and may
differ from [vehicle], which is what the controller (and the vehicle's
firmware mixer) believe.  Demands U1..U4 are turned into rotor commands by
the firmware's mixer (nominal constants, prioritised allocation); the
rotors then give what the *plant's* constants make of them.

The plant's state, the rotor speeds, U and the clipped rotor commands live
in one float buffer that the world_steps kernel advances (a numpy array when
the kernel is compiled, a list when it runs as plain Python); `s`, `U` and
`w2_cmd` read and write it.  advance(n) runs n steps in as few kernel calls
as the GPS allows (it stops the kernel at each step where the GPS samples or
plans), and is the same as n calls of step().

Pure: time is an integer number of microseconds advanced by step(); every
random draw comes from generators spawned from one seed, one per sensor, so
that turning one sensor off does not change the draws of another.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .. import frames, jit
from ..control.mixer import Mixer
from ..control.vehicle import VehicleParams
from .model import (B_CMD, B_LEN, B_STATE, B_U, B_W2, DZ, K_A, K_ATT, K_DIST, K_LEN, K_POS, PHI, PSI, THETA, X, Y, Z,
                    Quadrotor, Rotors, initial_state, no_disturbance, paper_disturbance, world_steps)
from .sensors import Accelerometer, AttitudeSensor, DelayedGps, DelayKind, DelayModel, VelocitySensor


@dataclass(frozen=True)
class SensorConfig:
    """[sensors] and the delay of [scenario] (SI units)."""
    gps_rate: float = 30.0             # Hz
    gps_noise: float = 0.0             # m, std per axis
    gps_dropout: float = 0.0           # probability a sample is lost
    gps_vel_noise: float = 0.0         # m/s, std per axis of a sample's velocity
    delay_kind: DelayKind = DelayKind.UNIFORM
    delay_min: float = 0.0             # s
    delay_max: float = 1.0             # s
    vel_noise: float = 0.0             # m/s, white
    vel_bias: float = 0.0              # m/s, stationary std of the wandering bias
    vel_bias_tau: float = 30.0         # s, its correlation time
    vel_bias_z: float = 1.0            # the bias's std on z as a multiple of vel_bias
    att_noise: float = 0.0             # rad
    rate_noise: float = 0.0            # rad/s
    acc_noise: float = 0.0             # m/s^2, the accelerometer's white noise


@dataclass(frozen=True)
class PlantConfig:
    """[plant]: the true vehicle, and its motor time constant."""
    vehicle: VehicleParams
    motor_tau: float = 0.0             # s


def _world_rngs(seed: int) -> dict:
    names = ("gps", "velocity", "attitude", "gps_vel", "imu")     # (a new name goes last: the others keep their draws)
    return dict(zip(names, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(names)))))


_NOSTOP = (0.0, 0.0, math.inf, 0.0, 0.0, math.inf)


class World:
    def __init__(self, plant: PlantConfig, firmware: VehicleParams, sensors: SensorConfig, seed: int,
                 physics_rate_hz: float, dist_att: float = 0.0, dist_pos: float = 0.0, ground: bool = False):
        self.h_us = int(round(1e6 / physics_rate_hz))
        if abs(self.h_us - 1e6 / physics_rate_hz) > 1e-6:
            raise ValueError(f"physics_rate {physics_rate_hz:g} Hz must give a whole number of microseconds per step")
        self.h = self.h_us * 1e-6
        self.t_us = 0
        self.plant = plant
        self._buf = np.zeros(B_LEN) if jit.ENABLED else [0.0] * B_LEN
        self.quad = Quadrotor(plant.vehicle)
        self.rotors = Rotors(plant.vehicle, plant.motor_tau)
        self.rotors.bind(self._buf, B_W2)
        k = [0.0] * K_LEN
        k[:K_ATT] = self.quad.constants()
        k[K_A:] = [float(a) for row in self.rotors._A for a in row]
        self._k = np.array(k) if jit.ENABLED else k
        self.set_disturbance(dist_att, dist_pos)
        self.firmware_mixer = Mixer(firmware)
        self.rng = _world_rngs(seed)
        self.sensors = sensors
        self.gps = DelayedGps(sensors.gps_rate, DelayModel(sensors.delay_kind, sensors.delay_min, sensors.delay_max),
                              self.rng["gps"], sensors.gps_noise, sensors.gps_dropout,
                              sensors.gps_vel_noise, self.rng["gps_vel"])
        self.gps.reset(0.0)
        self.vel_sensor = VelocitySensor(self.rng["velocity"], sensors.vel_noise, sensors.vel_bias,
                                         sensors.vel_bias_tau, sensors.vel_bias_z)
        self.att_sensor = AttitudeSensor(self.rng["attitude"], sensors.att_noise, sensors.rate_noise)
        self.accelerometer = Accelerometer(self.rng["imu"], sensors.acc_noise)
        self.ground = bool(ground)
        self.contact = self.ground
        self.s = initial_state((0.0, 0.0, 0.0))
        self.w2_cmd = [0.0] * 4
        self.U = (0.0, 0.0, 0.0, 0.0)          # applied U1..U4 (eq. 1 inputs)
        self.m, self.g = plant.vehicle.mass_kg, plant.vehicle.gravity_m_s2

    # ------------------------------------------------------------ set-up
    def set_disturbance(self, att_amp: float, pos_amp: float) -> None:
        self.dist_pos_amp = pos_amp
        self.quad.disturbance = paper_disturbance(att_amp, pos_amp) if (att_amp or pos_amp) else no_disturbance
        self._dist = self.quad.disturbance          # what world_steps computes (another one: the generic step)
        on = self._dist is not no_disturbance
        k = self._k
        k[K_ATT], k[K_POS], k[K_DIST] = (float(att_amp), float(pos_amp), 1.0) if on else (0.0, float(pos_amp), 0.0)

    # ------------------------------------------------------------ the buffer
    @property
    def s(self) -> list:
        """The plant's state (a list; assign to change it)."""
        b = self._buf
        return b[:12].tolist() if type(b) is not list else b[:12]

    @s.setter
    def s(self, s) -> None:
        s = [float(v) for v in s]
        if len(s) != 12:
            raise ValueError("a state has 12 components")
        self._buf[B_STATE:B_STATE + 12] = s

    @property
    def U(self) -> tuple:
        b = self._buf
        return tuple(b[B_U:B_U + 4].tolist() if type(b) is not list else b[B_U:B_U + 4])

    @U.setter
    def U(self, U) -> None:
        self._buf[B_U:B_U + 4] = [float(u) for u in U]

    @property
    def w2_cmd(self) -> list:
        """The rotor commands (speeds squared) held until the next command."""
        return self._w2_cmd

    @w2_cmd.setter
    def w2_cmd(self, w2) -> None:
        self._w2_cmd = w2
        self._buf[B_CMD:B_CMD + 4] = self.rotors.clip(w2)

    def place(self, pos, yaw: float = 0.0, hover: bool = False) -> None:
        """Put the vehicle at rest at pos (in the air: contact off), with the
        rotors at hover speed if asked."""
        self.s = initial_state(pos, yaw)
        self.contact = self.ground and pos[2] <= 0.0
        if hover:
            w = self.m * self.g / (4.0 * self.plant.vehicle.k_thrust)
            self.rotors.reset([w] * 4)
            self.w2_cmd = [w] * 4
            self.U = (0.0, 0.0, 0.0, self.m * self.g)

    # ------------------------------------------------------------ inputs
    def command(self, U_demand) -> np.ndarray:
        """Demand U1..U4: the firmware's mixer makes rotor commands of it.
        Returns the U the firmware believes it commanded (nominal eq. 2)."""
        mixer = self.firmware_mixer
        w2 = mixer.allocate_floats(U_demand.tolist() if type(U_demand) is np.ndarray
                                   else [float(u) for u in U_demand])
        self.w2_cmd = w2
        return np.array(mixer.forward_floats(w2))

    def idle(self) -> None:
        self.w2_cmd = [0.0] * 4

    # ------------------------------------------------------------ time
    @property
    def t(self) -> float:
        return self.t_us * 1e-6

    def step(self) -> list:
        """One physics step: sample the GPS if due, move the rotors and the
        plant.  Returns the GPS samples released by the end of the step."""
        self._sense()
        self._physics(1, _NOSTOP)
        gps = self.gps
        return gps.release(self.t_us * 1e-6) if gps._queue else []

    def advance(self, n: int) -> list:
        """n physics steps; returns the GPS samples released by the end of
        the last (those of n calls of step(), in the same order)."""
        gps = self.gps
        left = n
        while left > 0:
            q = gps.quiet()
            if q is not None:
                left -= self._physics(left, q)         # up to the next step at which the GPS acts
                if left == 0:
                    break
            self._sense()
            left -= self._physics(1, _NOSTOP)
        return gps.release(self.t_us * 1e-6) if gps._queue else []

    def _sense(self) -> None:
        """The sensors' part of a step, before the physics: sample the GPS if due."""
        t = self.t_us * 1e-6
        gps = self.gps
        if gps.sample_due(t):
            b = self._buf
            gps.take(t, (float(b[6]), float(b[8]), float(b[10])), (float(b[7]), float(b[9]), float(b[11])))

    def _physics(self, n: int, stop) -> int:
        """Up to n steps of rotors, eq. 1 and the ground (world_steps), stopping
        before a step at which `stop` (DelayedGps.quiet) says the GPS acts.
        Returns the steps done."""
        if self.quad.disturbance is not self._dist:
            if stop is not _NOSTOP:
                return 0
            self._step_generic()
            return 1
        done, contact = world_steps(self._buf, self._k, self.rotors.lag(self.h), self.t_us, self.h_us, n,
                                    self.ground, self.contact, *stop)
        self.t_us += done * self.h_us
        self.contact = bool(contact)
        return done

    def _step_generic(self) -> None:
        """A step with a disturbance other than section 4's (set on quad):
        Rotors.step and Quadrotor.step, with the disturbance function."""
        t = self.t_us * 1e-6
        U = self.U = self.rotors.step(self.w2_cmd, self.h)
        if self.ground or self.contact:
            self._integrate(t)
        else:
            self.s = self.quad.step(t, self.s, U, self.h)          # eq. 1, RK4 (_integrate in the air)
        self.t_us += self.h_us

    def _integrate(self, t: float) -> None:
        """Eq. 1 by RK4, plus ground contact (if the world has a ground): it
        carries the vehicle while eq. 1 would accelerate it downward, and a
        touchdown stops it level (world_steps does the same)."""
        U = self.U
        if self.contact:
            if U[3] == 0.0 and self.dist_pos_amp < self.g:
                return
            if self.quad.derivative(t, self.s, U)[DZ] <= 0.0:
                return
            self.contact = False
        s = self.quad.step(t, self.s, U, self.h)                    # eq. 1, RK4
        if self.ground and s[Z] < 0.0:
            s = initial_state((s[X], s[Y], 0.0), yaw=s[PSI])
            self.contact = True
        self.s = s

    # ------------------------------------------------------------ truth and sensors
    @property
    def angles(self) -> np.ndarray:
        return np.array(self._buf[0:6:2])

    @property
    def euler_rates(self) -> np.ndarray:
        return np.array(self._buf[1:6:2])

    @property
    def pos(self) -> np.ndarray:
        return np.array(self._buf[6:12:2])

    @property
    def vel(self) -> np.ndarray:
        return np.array(self._buf[7:12:2])

    def disturbance(self) -> tuple:
        return self.quad.disturbance(self.t)

    def accel(self) -> list:
        """Acceleration of eq. 1 (paper frame); zero while resting on the ground."""
        if self.contact:
            return [0.0, 0.0, 0.0]
        return self.quad.accel(self.t, self.s, self.U)

    def attitude_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """What the estimator says of the attitude now: (angles, Euler rates)."""
        b = self._buf
        return self.att_sensor.measure(self.t, b[0:6:2], b[1:6:2])     # (the sensor copies)

    def velocity_estimate(self) -> np.ndarray:
        """What the estimator says of the velocity now (paper frame)."""
        return self.vel_sensor.measure(self.t, self._buf[7:12:2])        # (the sensor copies)

    def specific_force_estimate(self) -> tuple:
        """What the accelerometer reads now, body frame (paper: forward, left,
        up; m/s^2): the specific force, eq. 1's acceleration less gravity
        (thrust, drag and d4..d6 over the plant's mass; on the ground the
        ground's reaction), turned into the body frame by the true attitude."""
        ax, ay, az = self.accel()
        b = self._buf
        R = frames.rotation_zyx(b[B_STATE + PHI], b[B_STATE + THETA], b[B_STATE + PSI])
        return self.accelerometer.measure(self.t, R.T @ (ax, ay, az + self.g))

