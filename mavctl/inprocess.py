"""In-process flights: the world (mavctl.sim.world: plant, disturbances,
sensors, GPS delay) and a controller in one loop, on one simulated clock,
with no network: the controller sits on the vehicle, so the [link] section
does not apply here (sim-bridge applies it).

This is the reference the MAVLink flights are compared against: the same
scenario (section 4), the same world and the same random draws for the same
seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .control.cascade import Cascade, kind as controller_kind
from .control.reference import Reference, make as make_reference
from .params import Params
from .sim.world import World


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


def make_world(params: Params, seed: int, ground: bool = False) -> World:
    scn = params.scenario
    return World(params.plant, params.vehicle, params.sensors, seed, scn.physics_rate,
                 scn.dist_att, scn.dist_pos, ground=ground)


TRUTHS = ("position", "velocity")


def fly(params: Params, controller: str = "c4", trajectory: str | Reference | None = None,
        duration: float | None = None, seed: int = 1, delay_observer: bool = True,
        current_velocity: bool = True, truth=()) -> FlightLog:
    """One flight.  delay_observer=False feeds the raw delayed positions to the
    law; current_velocity=False leaves the controller with the delayed
    positions alone (no IMU-aided velocity: the position disturbance observer,
    which needs it, is then bypassed; SPEC.md section 5).  truth: some of
    TRUTHS, which the position law then gets from the plant instead of the
    estimates (a diagnostic: what a perfect estimate of each would buy;
    study.oracle_study)."""
    bad = set(truth) - set(TRUTHS)
    if bad:
        raise ValueError(f"truth {sorted(bad)}: choose from {', '.join(TRUTHS)}")
    scn = params.scenario
    ref = trajectory if isinstance(trajectory, Reference) else \
        make_reference(trajectory or scn.trajectory, scn.yaw)
    duration = scn.duration if duration is None else duration
    kd = controller_kind(controller)
    if not delay_observer:
        from dataclasses import replace
        kd = replace(kd, delay_observer=False)

    world = make_world(params, seed)
    r0 = ref.at(0.0)
    world.place(r0.pos, yaw=0.0, hover=True)          # at rest at the first reference point
    ctl = Cascade(params.controller, params.vehicle, kd)
    att, rates = world.attitude_estimate()
    ctl.reset(0.0, r0.pos, att, vel=world.velocity_estimate() if current_velocity else None, rates=rates)

    n_sub = max(1, int(round(scn.physics_rate / scn.control_rate)))
    n_ctrl = int(round(duration * scn.control_rate))
    meas = (math.nan,) * 3
    sig_true = math.nan
    released: list = []
    rows = []
    s = world.s
    for k in range(n_ctrl + 1):
        t = world.t
        for smp in released:
            if ctl.outer.add_position_sample(smp.t_sample, smp.pos):
                meas, sig_true = smp.pos, smp.sigma_s
        released = []
        att, rates = world.attitude_estimate()
        vel = world.velocity_estimate() if current_velocity else None
        rp = ref.at(t)
        tr = None if not truth else (
            (s[6], s[8], s[10]) if "position" in truth else None, (s[7], s[9], s[11]) if "velocity" in truth else None)
        U, o, i = ctl.update(t, rp, att, rates, velocity=vel, truth=tr)
        d = world.disturbance()
        sig_now = o.observer.sigma_s if kd.delay_observer else math.nan
        # the vectors as lists of floats: unpacking them element by element
        # (numpy scalars) costs more than the rest of the row; floats() reads
        # the controller's outputs without making arrays of them
        ob = o.observer
        rows.append((
            t, s[6], s[8], s[10], s[0], s[2], s[4], s[7], s[9], s[11],
            *rp.pos.tolist(), rp.yaw, *o.floats("attitude_sp"), o.thrust_n,
            *meas, sig_now, sig_true,
            *ob.pos.tolist(), *ob.vel.tolist(),
            *d, *i.floats("d_hat"), *o.floats("d_hat"),
            *i.law.floats("S"), *o.law.floats("S_hat"), *U.tolist()))
        if k == n_ctrl:
            break
        world.command(U)
        released = world.advance(n_sub)           # = n_sub calls of world.step()
        s = world.s
        if not all(map(math.isfinite, s)):
            raise FloatingPointError(f"{controller}: the simulation diverged at t = {t:.2f} s")
    return FlightLog.from_rows(rows, controller=controller, trajectory=getattr(ref, "name", "table"),
                               seed=seed)
