"""In-process flights: the vehicle model, the delayed GPS and a controller in
one loop, on one simulated clock, with no network.

This is the reference the MAVLink flights are compared against: the same
scenario (section 4), the same random draws for the same seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.gps import DelayedGps, DelayKind, DelayModel
from sim_bridge.model import Quadrotor, initial_state, paper_disturbance

from .control.cascade import Cascade, kind as controller_kind
from .control.reference import Reference, make as make_reference
from .params import Params


# Columns of a flight log (one row per control step).  The same names are
# written by `mavctl fly`, so metrics and figures are computed by one code path.
COLUMNS = (
    "t",
    "x", "y", "z", "phi", "theta", "psi",                       # truth (paper frame)
    "vx", "vy", "vz",
    "x_ref", "y_ref", "z_ref", "psi_ref",
    "phi_sp", "theta_sp", "psi_sp", "thrust_sp",
    "x_meas", "y_meas", "z_meas", "sigma_meas", "sigma_true",   # newest sample in use
    "x_hat", "y_hat", "z_hat", "vx_hat", "vy_hat", "vz_hat",
    "d1", "d2", "d3", "d4", "d5", "d6",                         # true disturbances
    "d1_hat", "d2_hat", "d3_hat", "d4_hat", "d5_hat", "d6_hat",
    "S_phi", "S_theta", "S_psi", "S_x", "S_y", "S_z",
    "U1", "U2", "U3", "U4",                                     # applied inputs
)


@dataclass
class FlightLog:
    """Columns of a flight, as numpy arrays keyed by COLUMNS."""
    data: dict
    controller: str
    trajectory: str
    seed: int
    truth: bool = True          # errors are against ground truth

    def __getitem__(self, k):
        return self.data[k]

    @classmethod
    def from_rows(cls, rows, **kw):
        arr = np.asarray(rows, dtype=float)
        return cls({c: arr[:, i] for i, c in enumerate(COLUMNS)}, **kw)


def fly(params: Params, controller: str = "c4", trajectory: str | Reference | None = None,
        duration: float | None = None, seed: int = 1, delay_observer: bool = True,
        current_velocity: bool = True) -> FlightLog:
    """One flight.  delay_observer=False feeds the raw delayed positions to the
    law; current_velocity=False leaves the controller with the delayed
    positions alone (no IMU-aided velocity: the position disturbance observer,
    which needs it, is then bypassed; SPEC.md section 5)."""
    scn = params.scenario
    veh = params.vehicle
    ref = trajectory if isinstance(trajectory, Reference) else \
        make_reference(trajectory or scn.trajectory, scn.yaw)
    duration = scn.duration if duration is None else duration
    kd = controller_kind(controller)
    if not delay_observer:
        from dataclasses import replace
        kd = replace(kd, delay_observer=False)

    rng = np.random.default_rng(seed)
    dist = paper_disturbance(scn.dist_att, scn.dist_pos)
    quad = Quadrotor(veh, dist)
    gps = DelayedGps(scn.gps_rate, DelayModel(DelayKind.from_label(scn.delay_model), scn.delay_min, scn.delay_max),
                     rng, scn.gps_noise)

    r0 = ref.at(0.0)
    s = initial_state(r0.pos, yaw=0.0)                 # at rest at the first reference point
    ctl = Cascade(params.controller, veh, kd)
    ctl.reset(0.0, r0.pos, (s[0], s[2], s[4]))
    gps.reset(0.0)

    n_sub = max(1, int(round(scn.physics_rate / scn.control_rate)))
    h = 1.0 / scn.physics_rate
    n_ctrl = int(round(duration * scn.control_rate))
    meas = (math.nan,) * 3
    sig_true = math.nan
    rows = []
    t = 0.0
    for k in range(n_ctrl + 1):
        t = k * n_sub * h
        for smp in gps.release(t):
            if ctl.outer.add_position_sample(smp.t_sample, smp.pos):
                meas, sig_true = smp.pos, smp.sigma_s
        vel = np.array([s[7], s[9], s[11]]) if current_velocity else None
        if current_velocity and scn.vel_noise > 0:
            vel = vel + rng.normal(0.0, scn.vel_noise, 3)
        rp = ref.at(t)
        U, o, i = ctl.update(t, rp, (s[0], s[2], s[4]), (s[1], s[3], s[5]), velocity=vel)
        d = dist(t)
        sig_now = o.observer.sigma_s if kd.delay_observer else math.nan
        rows.append((
            t, s[6], s[8], s[10], s[0], s[2], s[4], s[7], s[9], s[11],
            *rp.pos, rp.yaw, *o.attitude_sp, o.thrust_n,
            *meas, sig_now, sig_true,
            *o.observer.pos, *o.observer.vel,
            *d, *i.d_hat, *o.d_hat,
            *i.law.S, *o.law.S_hat, *U))
        if k == n_ctrl:
            break
        U = tuple(float(u) for u in U)
        for j in range(n_sub):
            tj = t + j * h
            if gps.sample_due(tj):
                gps.take(tj, (s[6], s[8], s[10]))
            s = quad.step(tj, s, U, h)
        if not all(math.isfinite(v) for v in s):
            raise FloatingPointError(f"{controller}: the simulation diverged at t = {t:.2f} s")
    return FlightLog.from_rows(rows, controller=controller, trajectory=getattr(ref, "name", "table"),
                               seed=seed)
