"""The world a flight happens in: the plant (eq. 1 with the plant's own
constants, eq. 2 with rotor limits and motor lag), the disturbances, ground
contact and every sensor, on one simulated clock.

The plant's constants come from the params file's [plant] section and may
differ from [vehicle], which is what the controller (and the vehicle's
firmware mixer) believe.  Demands U1..U4 are turned into rotor commands by
the firmware's mixer (nominal constants, prioritised allocation); the
rotors then give what the *plant's* constants make of them.

Pure: time is an integer number of microseconds advanced by step(); every
random draw comes from generators spawned from one seed, one per sensor, so
that turning one sensor off does not change the draws of another.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..control.mixer import Mixer
from ..control.vehicle import VehicleParams
from .model import DZ, PSI, X, Y, Z, Quadrotor, Rotors, initial_state, no_disturbance, paper_disturbance
from .sensors import AttitudeSensor, DelayedGps, DelayKind, DelayModel, VelocitySensor


@dataclass(frozen=True)
class SensorConfig:
    """[sensors] and the delay of [scenario] (SI units)."""
    gps_rate: float = 30.0             # Hz
    gps_noise: float = 0.0             # m, std per axis
    gps_dropout: float = 0.0           # probability a sample is lost
    delay_kind: DelayKind = DelayKind.UNIFORM
    delay_min: float = 0.0             # s
    delay_max: float = 1.0             # s
    vel_noise: float = 0.0             # m/s, white
    vel_bias: float = 0.0              # m/s, stationary std of the wandering bias
    vel_bias_tau: float = 30.0         # s, its correlation time
    att_noise: float = 0.0             # rad
    rate_noise: float = 0.0            # rad/s


@dataclass(frozen=True)
class PlantConfig:
    """[plant]: the true vehicle, and its motor time constant."""
    vehicle: VehicleParams
    motor_tau: float = 0.0             # s


def _world_rngs(seed: int) -> dict:
    names = ("gps", "velocity", "attitude", "spare")
    return dict(zip(names, (np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(len(names)))))


class World:
    def __init__(self, plant: PlantConfig, firmware: VehicleParams, sensors: SensorConfig, seed: int,
                 physics_rate_hz: float, dist_att: float = 0.0, dist_pos: float = 0.0, ground: bool = False):
        self.h_us = int(round(1e6 / physics_rate_hz))
        if abs(self.h_us - 1e6 / physics_rate_hz) > 1e-6:
            raise ValueError(f"physics_rate {physics_rate_hz:g} Hz must give a whole number of microseconds per step")
        self.h = self.h_us * 1e-6
        self.t_us = 0
        self.plant = plant
        self.quad = Quadrotor(plant.vehicle)
        self.set_disturbance(dist_att, dist_pos)
        self.rotors = Rotors(plant.vehicle, plant.motor_tau)
        self.firmware_mixer = Mixer(firmware)
        self.rng = _world_rngs(seed)
        self.sensors = sensors
        self.gps = DelayedGps(sensors.gps_rate, DelayModel(sensors.delay_kind, sensors.delay_min, sensors.delay_max),
                              self.rng["gps"], sensors.gps_noise, sensors.gps_dropout)
        self.gps.reset(0.0)
        self.vel_sensor = VelocitySensor(self.rng["velocity"], sensors.vel_noise, sensors.vel_bias,
                                         sensors.vel_bias_tau)
        self.att_sensor = AttitudeSensor(self.rng["attitude"], sensors.att_noise, sensors.rate_noise)
        self.ground = ground
        self.contact = ground
        self.s = initial_state((0.0, 0.0, 0.0))
        self.w2_cmd = [0.0] * 4
        self.U = (0.0, 0.0, 0.0, 0.0)          # applied U1..U4 (eq. 1 inputs)
        self.m, self.g = plant.vehicle.mass_kg, plant.vehicle.gravity_m_s2

    # ------------------------------------------------------------ set-up
    def set_disturbance(self, att_amp: float, pos_amp: float) -> None:
        self.dist_pos_amp = pos_amp
        self.quad.disturbance = paper_disturbance(att_amp, pos_amp) if (att_amp or pos_amp) else no_disturbance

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
        t = self.t_us * 1e-6
        gps = self.gps
        if gps.sample_due(t):
            s = self.s
            gps.take(t, (s[X], s[Y], s[Z]), (s[7], s[9], s[11]))
        U = self.U = self.rotors.step(self.w2_cmd, self.h)
        if self.ground or self.contact:
            self._integrate(t)
        else:
            self.s = self.quad.step(t, self.s, U, self.h)          # eq. 1, RK4 (_integrate in the air)
        self.t_us += self.h_us
        return gps.release(self.t_us * 1e-6) if gps._queue else []

    def _integrate(self, t: float) -> None:
        """Eq. 1 by RK4, plus ground contact (if the world has a ground): it
        carries the vehicle while eq. 1 would accelerate it downward, and a
        touchdown stops it level."""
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
        return np.array((self.s[0], self.s[2], self.s[4]))

    @property
    def euler_rates(self) -> np.ndarray:
        return np.array((self.s[1], self.s[3], self.s[5]))

    @property
    def pos(self) -> np.ndarray:
        return np.array((self.s[6], self.s[8], self.s[10]))

    @property
    def vel(self) -> np.ndarray:
        return np.array((self.s[7], self.s[9], self.s[11]))

    def disturbance(self) -> tuple:
        return self.quad.disturbance(self.t)

    def accel(self) -> list:
        """Acceleration of eq. 1 (paper frame); zero while resting on the ground."""
        if self.contact:
            return [0.0, 0.0, 0.0]
        return self.quad.accel(self.t, self.s, self.U)

    def attitude_estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """What the estimator says of the attitude now: (angles, Euler rates)."""
        return self.att_sensor.measure(self.t, self.angles, self.euler_rates)

    def velocity_estimate(self) -> np.ndarray:
        """What the estimator says of the velocity now (paper frame)."""
        return self.vel_sensor.measure(self.t, self.vel)

