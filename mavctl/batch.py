"""Batched in-process flights: N vehicles stepped together on numpy arrays.

The same world and the same laws as `mavctl.inprocess.fly` (torque/cascade
path, no link), for N vehicles at once, each with its own seed, its own
parameter file (gains, vehicle model, plant errors, disturbances, sensors,
delay kind), so that a sweep of many flights costs about as much as a few
single flights.  Only the trajectory, its yaw, the duration, the physics and
control rates and the controller (c1-c4) must be common to the batch
(`mavctl.sweep` groups its flights by them).

Arrays are component-major inside: a quantity with three axes is (3, N), the
plant state (12, N), so that the laws written for one vehicle apply to the
batch as they are (e[2] is the yaw row of every vehicle).  What fly_batch
returns is vehicle-major: `BatchLog.state` is (N, steps, 12).

Which equations are shared and which are written here again (and then held
to the single path by tests/test_batch.py, to 1e-9; in practice they agree
to 1e-13 over 10 s):

- shared (the same code runs on arrays): the disturbances
  (`paper_disturbance`), the attitude law and its surfaces (eq. 26-31,
  `AttitudeLaw`, `surface`), both disturbance observers (eq. 7, 8,
  `DisturbanceObserver`), the command filter's update (`CommandFilter.update`,
  each vehicle's matrices from its own `CommandFilter`), the GPS with its
  delay kinds, noise and dropouts (`DelayedGps`, run per vehicle ahead of the
  flight: what it draws does not depend on the flight), the reference, the
  random generators (`_world_rngs`) and the params;
- written again for arrays, term by term in the same order: the RK4 of eq. 1
  (`Quadrotor.step`/`_acc`, on (3, N) blocks; numpy's sin and cos for math's),
  the rotors' lag and eq. 2 (`Rotors.step`), eq. 2's prioritised allocation
  (`Mixer.allocate`), the position law with eq. 3/4 and its limits
  (`PositionLaw`) and its gains' schedule on the thrust effectiveness
  (`position.thrust_effectiveness`, `light_share`, `blend_gains`; no lead in
  process), the delay observer of eq. 17/18 with its history
  (`DelayObserver`), the outer and inner loops' sequencing
  (`OuterLoop.update`, `InnerLoop.update`, `Cascade.update`), the low-pass on
  eq. 8 (`LowPass`), and the velocity and attitude sensors (their normals come
  from the same generators, in the same order, drawn in blocks).

Cost (2 cores, 20 s flights): about 600-1200 vehicle-seconds per second per
core for batches of 100-500 vehicles, against 13 for one flight in process;
a batch of fewer than about 8 vehicles is slower than flying them one by
one.  Half the time is the RK4 (numpy calls on (3, N) arrays), which is what
a compiled kernel would remove.

Pure: no sockets, clocks or files.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .control.attitude import AttitudeGains, AttitudeLaw
from .control.cascade import kind as controller_kind
from .control.filters import BandwidthSchedule, CommandFilter
from .control.mixer import Mixer
from .control.observers import DisturbanceObserver, RampDisturbanceObserver
from .control.reference import Reference, make as make_reference
from .control.util import check_dt, wrap_pi
from .params import Params
from .sim.model import paper_disturbance
from .sim.sensors import DelayedGps, DelayKind, DelayModel
from .sim.world import _world_rngs

# the plant state's rows (eq. 5/6 order), as in mavctl.sim.model
STATE = ("phi", "dphi", "theta", "dtheta", "psi", "dpsi", "x", "vx", "y", "vy", "z", "vz")


def _col(values) -> np.ndarray:
    """Per-vehicle scalars -> (N,)."""
    return np.array([float(v) for v in values])


def _axes(values) -> np.ndarray:
    """Per-vehicle 3-vectors (or scalars) -> (3, N)."""
    return np.stack([np.asarray(v, dtype=float) * np.ones(3) for v in values], axis=1)


def _matvec(A, x):
    """Per-vehicle A (4, 4, N) times x (4, N)."""
    return np.einsum("ijn,jn->in", A, x)


# ---------------------------------------------------------------- the plant
class BatchQuadrotor:
    """Eq. 1 for N vehicles, by the RK4 of Quadrotor.step written on (3, N)
    blocks (angles, Euler rates, position, velocity): the same stages and the
    same arithmetic, term by term, as Quadrotor.step and _acc (numpy's sin
    and cos in place of math's)."""

    def __init__(self, plants, att_amp, pos_amp):
        I = _axes([v.inertia_kg_m2 for v in plants])
        arm = _col([v.arm_m for v in plants])
        m = _col([v.mass_kg for v in plants])
        self.b = 1.0 / I                                           # Quadrotor._b
        self.cr = _axes([v.drag_rot for v in plants]) * arm / I    # Quadrotor._cr: k l / I
        self.cl = _axes([v.drag_lin for v in plants]) / m          # Quadrotor._cl: k / m
        self.m = m
        g = _col([v.gravity_m_s2 for v in plants])
        self.gz = np.stack([np.zeros_like(g), np.zeros_like(g), g])
        self.disturbance = paper_disturbance(np.asarray(att_amp, float), np.asarray(pos_amp, float))

    def _d(self, t):
        """d1..d3 and d4..d6 at t: (3, N), or (N,) when the three are one
        array (paper_disturbance), which broadcasts over the axes."""
        d = self.disturbance(t)
        da = d[0] if d[0] is d[1] is d[2] else np.stack(d[:3])
        dp = d[3] if d[3] is d[4] is d[5] else np.stack(d[3:])
        return da, dp

    def _acc(self, a, A, V, d_pos):
        """Translational part of eq. 1 (Quadrotor._acc): (x'', y'', z'')."""
        sf, st, sp = np.sin(A)
        cf, ct, cp = np.cos(A)
        cfst = cf * st
        rot = np.empty_like(A)
        rot[0] = cfst * cp + sf * sp
        rot[1] = cfst * sp - sf * cp
        rot[2] = cf * ct
        return a * rot - self.gz - self.cl * V + d_pos        # eq. 1, x y z (gz: 0, 0, g)

    def step(self, t: float, A, W, P, V, U, dt: float):
        """One RK4 step with U (4, N) held; returns the new (A, W, P, V)."""
        a = U[3] / self.m
        Ub = U[:3] * self.b                                 # eq. 1, attitude channels
        h2, h6 = dt / 2, dt / 6
        da1, dp1 = self._d(t)
        dam, dpm = self._d(t + h2)
        da4, dp4 = self._d(t + dt)
        acc, cr = self._acc, self.cr
        # stage 1
        ac1 = acc(a, A, V, dp1)
        af1 = Ub - cr * W + da1
        # stage 2
        A2, W2, V2 = A + h2 * W, W + h2 * af1, V + h2 * ac1
        ac2 = acc(a, A2, V2, dpm)
        af2 = Ub - cr * W2 + dam
        # stage 3
        A3, W3, V3 = A + h2 * W2, W + h2 * af2, V + h2 * ac2
        ac3 = acc(a, A3, V3, dpm)
        af3 = Ub - cr * W3 + dam
        # stage 4
        A4, W4, V4 = A + dt * W3, W + dt * af3, V + dt * ac3
        ac4 = acc(a, A4, V4, dp4)
        af4 = Ub - cr * W4 + da4
        return (A + h6 * (W + 2 * W2 + 2 * W3 + W4), W + h6 * (af1 + 2 * af2 + 2 * af3 + af4),
                P + h6 * (V + 2 * V2 + 2 * V3 + V4), V + h6 * (ac1 + 2 * ac2 + 2 * ac3 + ac4))


class BatchRotors:
    """Rotors.step for N vehicles: first-order lag toward the commanded speeds
    squared within [0, omega_max^2], then eq. 2 of the plant's constants."""

    def __init__(self, plants, taus, h: float):
        self.A = np.stack([Mixer(v).A for v in plants], axis=2)          # (4, 4, N)
        self.hi = _col([v.omega2_max for v in plants])
        # the exact step for a held command, as Rotors computes it (math.exp)
        self.a = _col([1.0 - math.exp(-h / tau) if tau > 0.0 else 1.0 for tau in taus])
        self.w = np.zeros((4, len(plants)))

    def step(self, w2_cmd) -> np.ndarray:
        """Advance one physics step toward w2_cmd (4, N); returns U1..U4 (4, N)."""
        c = np.minimum(np.maximum(w2_cmd, 0.0), self.hi)
        w = self.w
        w += self.a * (c - w)                     # exact first-order step for a held command
        A = self.A
        return A[:, 0] * w[0] + A[:, 1] * w[1] + A[:, 2] * w[2] + A[:, 3] * w[3]     # eq. 2, row by row


class BatchMixer:
    """Mixer.allocate / forward for N vehicles (eq. 2 and its prioritised inverse)."""

    def __init__(self, vehicles):
        mixers = [Mixer(v) for v in vehicles]
        self.A = np.stack([m.A for m in mixers], axis=2)
        self.A_inv = np.stack([m.A_inv for m in mixers], axis=2)
        self.hi = _col([m.w2_max for m in mixers])

    def forward(self, w2):
        return _matvec(self.A, w2)

    def allocate(self, U):
        """As Mixer.allocate: yaw torque is given up first, then roll and
        pitch together; thrust is kept while feasible; the rest is clipped."""
        hi = self.hi
        U = np.asarray(U, dtype=float)
        w2 = _matvec(self.A_inv, U)
        bad = ~np.all((w2 >= 0.0) & (w2 <= hi), axis=0)
        if not bad.any():
            return w2
        idx = np.nonzero(bad)[0]
        out = w2.copy()
        out[:, idx] = self._limited(self.A_inv[:, :, idx], U[:, idx], w2[:, idx], hi[idx])
        return out

    @staticmethod
    def _limited(A_inv, U, w2, hi):
        """Mixer.allocate's infeasible branch, for the vehicles that need it."""
        U = U.copy()
        out = np.empty_like(w2)
        todo = np.ones(U.shape[1], dtype=bool)
        for axes in ((2,), (0, 1)):
            base = U.copy()
            base[list(axes)] = 0.0
            w_base = _matvec(A_inv, base)
            w_dir = w2 - w_base
            sel = todo & np.all((w_base >= 0.0) & (w_base <= hi), axis=0)
            if sel.any():
                # largest k in [0, 1] keeping w_base + k w_dir feasible
                k = np.ones_like(hi)
                with np.errstate(divide="ignore", invalid="ignore"):
                    for wb, wd in zip(w_base, w_dir):
                        k = np.where(wd > 0.0, np.minimum(k, (hi - wb) / wd),
                                     np.where(wd < 0.0, np.minimum(k, -wb / wd), k))
                res = np.clip(w_base + np.maximum(k, 0.0) * w_dir, 0.0, hi)
                out[:, sel] = res[:, sel]
                todo = todo & ~sel
            U = np.where(todo, base, U)
            w2 = np.where(todo, w_base, w2)
        if todo.any():
            out[:, todo] = np.clip(w2, 0.0, hi)[:, todo]
        return out

    def feasible(self, U):
        return self.forward(self.allocate(U))


# ---------------------------------------------------------------- sensors
class _NormalBlocks:
    """Standard normals of N vehicles' generators, `counts[v]` per reading,
    drawn `block` readings at a time: the same numbers, in the same order,
    as the sensors' calls rng.normal(0, s, 3) (numpy's normal is
    loc + scale * standard_normal, one after the other)."""

    def __init__(self, rngs, counts, block: int = 200):
        self.rngs, self.counts, self.block = rngs, [int(c) for c in counts], block
        self.width = max(self.counts, default=0)
        self.buf = np.zeros((0, self.width, len(rngs)))
        self.i = 0

    def next(self) -> np.ndarray:
        """(width, N): the normals of each vehicle's next reading, zero-padded."""
        if self.i >= len(self.buf):
            buf = np.zeros((self.block, self.width, len(self.rngs)))
            for v, (rng, c) in enumerate(zip(self.rngs, self.counts)):
                if c:
                    buf[:, :c, v] = rng.standard_normal(self.block * c).reshape(self.block, c)
            self.buf, self.i = buf, 0
        z = self.buf[self.i]
        self.i += 1
        return z


class BatchAttitudeSensor:
    """AttitudeSensor for N vehicles: angles and Euler rates with white noise."""

    def __init__(self, rngs, angle_noise, rate_noise):
        self.an, self.rn = _col(angle_noise), _col(rate_noise)
        self.has_a, self.has_r = self.an > 0.0, self.rn > 0.0
        self.z = _NormalBlocks(rngs, 3 * self.has_a + 3 * self.has_r)
        self._memo = (None, None, None)

    def measure(self, t, angles, rates):
        if self._memo[0] == t:
            return self._memo[1], self._memo[2]
        z = self.z.next()
        if z.shape[0] == 0:
            a, r = np.array(angles, dtype=float), np.array(rates, dtype=float)
        else:
            za = z[0:3]
            zr = np.where(self.has_a, z[3:6] if z.shape[0] == 6 else z[0:3], z[0:3])
            a = np.where(self.has_a, angles + (0.0 + self.an * za), angles)
            r = np.where(self.has_r, rates + (0.0 + self.rn * zr), rates)
        self._memo = (t, a, r)
        return a, r


class BatchVelocitySensor:
    """VelocitySensor for N vehicles: white noise plus a first-order
    Gauss-Markov bias; the bias's initial draw is made here, as the sensor
    makes it when the world is built."""

    def __init__(self, rngs, noise, bias, bias_tau, bias_z=None):
        self.noise, self.bias_std = _col(noise), _col(bias)
        # the bias's std per axis: bias_z times it on z (VelocitySensor)
        zs = _col([1.0] * len(rngs) if bias_z is None else bias_z)
        self.axis_scale = np.vstack([np.ones_like(zs), np.ones_like(zs), zs])
        self.has_n, self.has_b = self.noise > 0.0, self.bias_std > 0.0
        self.tau = _col(bias_tau)
        N = len(rngs)
        self.b = np.zeros((3, N))
        for v, rng in enumerate(rngs):
            if self.has_b[v]:
                self.b[:, v] = rng.normal(0.0, self.bias_std[v], 3) * self.axis_scale[:, v]
        self._first = _NormalBlocks(rngs, 3 * self.has_n, block=1)          # the first reading: no bias step
        self.z = _NormalBlocks(rngs, 3 * self.has_b + 3 * self.has_n)
        self._taus, self._tau_idx = np.unique(self.tau, return_inverse=True)
        self.t = None
        self._last = None

    def measure(self, t, vel):
        if self.t == t and self._last is not None:
            return self._last
        upd = self.t is not None and t > self.t
        if self.t is None:
            z = self._first.next()
            zb, zn = np.zeros_like(self.b), (z[0:3] if z.shape[0] else np.zeros_like(self.b))
        else:
            z = self.z.next()
            if z.shape[0] == 0:
                zb = zn = np.zeros_like(self.b)
            else:
                zb = z[0:3]
                zn = np.where(self.has_b, z[3:6] if z.shape[0] == 6 else z[0:3], z[0:3])
        if upd:
            # a and sqrt(1 - a^2) with math, per distinct time constant, as the sensor computes them
            a_u = [math.exp(-(t - self.t) / tau) for tau in self._taus]
            a = np.array(a_u)[self._tau_idx]
            q = np.array([math.sqrt(1.0 - x * x) for x in a_u])[self._tau_idx]
            self.b = np.where(self.has_b, a * self.b + (q * self.bias_std) * zb * self.axis_scale, self.b)
        self.t = t
        v = np.where(self.has_n, vel + self.b + (0.0 + self.noise * zn), vel + self.b)
        self._last = v
        return v


@dataclass
class GpsPlan:
    """What one vehicle's GPS does over a flight, worked out ahead of it:
    what DelayedGps draws (delays, noise, dropouts) does not depend on where
    the vehicle is, so the same object is run alone over the physics steps,
    with the truth left out (0 + noise is the noise exactly)."""
    take_step: list          # physics step of each kept sample
    noise: np.ndarray        # (n, 3) measured - true
    t_sample: np.ndarray     # (n,)
    arrive: np.ndarray       # (n,) control step at which the sample is given to the controller


def plan_gps(gps: DelayedGps, h_us: int, n_phys: int, n_sub: int) -> GpsPlan:
    """Run `gps` (fresh, reset at 0) over the physics steps 0..n_phys-1 as
    World.step calls it, visiting only the steps where a sample can fall due
    (sample_due is a pure check apart from the paper kind's planning, whose
    draws come in the same order whenever it is called before the take)."""
    paper = gps.delay.kind is DelayKind.PAPER
    j = 0
    steps, samples = [], []
    while j < n_phys:
        t = (j * h_us) * 1e-6                  # World.t: integer microseconds times 1e-6
        if gps.sample_due(t):
            gps.take(t, (0.0, 0.0, 0.0))
            for smp in gps.release(math.inf):  # the one just taken, unless it was dropped
                steps.append(j)
                samples.append(smp)
            nxt = j + 1
        else:
            nxt = j + 1
        if not paper:
            due = gps._next
        elif gps._plan:
            due = gps._plan[0][0]
        elif gps._paper is not None:
            due = gps._release_next - gps.delay.max_s - 1e-6     # (just before) the next release gets planned
        else:
            due = None
        if due is not None:
            k = max(nxt, int(math.floor((due - 1e-9) * 1e6 / h_us)) - 1)
            while (k * h_us) * 1e-6 + 1e-9 < due:
                k += 1
            nxt = max(nxt, k)
        j = nxt
    n = len(samples)
    noise = np.array([s.pos for s in samples], dtype=float).reshape(n, 3)
    t_sample = np.array([s.t_sample for s in samples], dtype=float)
    t_release = np.array([s.t_release for s in samples], dtype=float)
    # released at the end of the first physics step whose end reaches t_release
    # (and not before the step that took it); given to the controller at the
    # control step after that physics step's control interval
    rel = np.empty(n, dtype=np.int64)
    for i, (j0, tr) in enumerate(zip(steps, t_release)):
        jr = max(j0, int(math.floor((tr - 1e-9) * 1e6 / h_us)) - 2)
        while ((jr + 1) * h_us) * 1e-6 + 1e-9 < tr:
            jr += 1
        rel[i] = jr
    order = np.lexsort((np.arange(n), t_release, rel))   # heap order within a step
    return GpsPlan([steps[i] for i in order], noise[order], t_sample[order], rel[order] // n_sub + 1)


# ---------------------------------------------------------------- the laws
class BatchCommandFilter(CommandFilter):
    """CommandFilter.update on (3, N) arrays, with each vehicle's exact
    discretisation from its own CommandFilter (one per distinct bandwidth:
    a BandwidthSchedule moves each vehicle's roll/pitch bandwidth on a grid)."""

    def __init__(self, omegas, zetas):
        self._filters = {}
        self.w = np.stack([np.asarray(w, float) * np.ones(3) for w in omegas], axis=1)    # (3, N)
        self._zeta = np.array([float(z) for z in zetas])
        N = self.w.shape[1]
        self.r, self.rd = np.zeros((3, N)), np.zeros((3, N))
        self._key = None
        self._phi = None

    def set_roll_pitch_omega(self, w, where) -> None:
        """Roll and pitch bandwidths w (N,) for the vehicles where `where` (N,) holds."""
        self.w = np.vstack([np.where(where, w, self.w[0]), np.where(where, w, self.w[1]), self.w[2]])

    def reset(self, value, rate=None) -> None:
        self.r = np.array(value, dtype=float)
        self.rd = np.zeros_like(self.r) if rate is None else np.array(rate, dtype=float)

    def _matrices(self, dt: float):
        dt = round(dt, 9)
        cols = np.vstack([self.w, self._zeta])                      # (4, N): a vehicle's filter
        key = (dt, cols.tobytes())
        if self._key != key:
            uniq, inv = np.unique(cols, axis=1, return_inverse=True)
            per = []
            for w0, w1, w2, z in uniq.T:
                f = self._filters.get((w0, w1, w2, z))
                if f is None:
                    f = self._filters[(w0, w1, w2, z)] = CommandFilter(np.array([w0, w1, w2]), z)
                per.append(f._matrices(dt))
            self._phi = tuple(np.stack([m[i] for m in per], axis=1)[:, inv.ravel()] for i in range(6))
            self._key = key
        return self._phi


class BatchDelayObserver:
    """Eq. 17/18 (DelayObserver) for N vehicles, with the current-velocity
    and bias departures.  The history of the position estimate is common in
    time (every vehicle records at the control steps) and each vehicle sees
    as much of it as its own DelayObserver would hold."""

    def __init__(self, k1, k2, drag_over_mass, gravity_vec, history_s, kv, kb, n_records: int,
                 max_rate_hz: float = 1000.0, compensate=None):
        self.k1, self.k2, self.c, self.g = k1, k2, drag_over_mass, gravity_vec
        self.kv, self.kb = kv, kb
        N = len(history_s)
        self.compensate = np.zeros(N, dtype=bool) if compensate is None else np.asarray(compensate, dtype=bool)
        self.history_s = np.asarray(history_s, float)
        self.n_hist = np.array([int(math.ceil(h * max_rate_hz)) + 8 for h in self.history_s])
        self.ring = int(min(self.n_hist.max(), n_records))
        self._p = np.zeros((self.ring, 9, N))     # p_hat, C, integral of b_hat (DelayObserver._p)
        self._times = np.empty(n_records)
        self._R = 0
        self._cols = np.arange(N)
        self.pos, self.vel, self.bias = np.zeros((3, N)), np.zeros((3, N)), np.zeros((3, N))
        self.t = 0.0
        self.y_t = np.full(N, -np.inf)
        self.y = np.zeros((3, N))
        self.has_y = np.zeros(N, dtype=bool)

    def reset(self, t: float, pos, vel) -> None:
        self.t = float(t)
        self.pos = np.array(pos, dtype=float)
        self.vel = np.array(vel, dtype=float)
        self.bias = np.zeros_like(self.pos)
        self.corr = np.zeros_like(self.pos)
        self.bias_int = np.zeros_like(self.pos)
        self._R = 0
        self.has_y[:] = False
        self.y_t[:] = -np.inf
        self._record()

    def _record(self) -> None:
        self._times[self._R] = self.t
        slot = self._p[self._R % self.ring]
        slot[:3], slot[3:6], slot[6:] = self.pos, self.corr, self.bias_int
        self._R += 1

    def add_samples(self, vs, t_samples, pos) -> None:
        """add_sample for distinct vehicles vs (one sample each) at once."""
        t = self.t
        fresh = ~(self.has_y[vs] & (t_samples <= self.y_t[vs]))
        ok = fresh & ~((t_samples < t - self.history_s[vs]) | (t_samples > t + 1e-6))
        vs = vs[ok]
        self.y_t[vs] = t_samples[ok]
        self.y[:, vs] = pos[:, ok]
        self.has_y[vs] = True

    def _estimate_at(self, tq):
        """DelayObserver._record_at for every vehicle (tq (N,)); returns
        (records (9, N), valid (N,))."""
        R = self._R
        T = self._times[:R]
        lo = np.maximum(0, R - self.n_hist)
        valid = self.has_y & (tq >= T[lo]) & (tq <= T[R - 1] + 1e-9)
        tq_s = np.where(valid, tq, T[R - 1])
        k = np.searchsorted(T, tq_s)
        k1 = np.clip(k, lo + 1, R - 1) if R > 1 else np.zeros_like(k)
        k0 = np.maximum(k1 - 1, 0)
        cols, ring = self._cols, self.ring
        p0 = self._p[k0 % ring, :, cols].T
        p1 = self._p[k1 % ring, :, cols].T
        t0, t1 = T[k0], T[k1]
        with np.errstate(divide="ignore", invalid="ignore"):
            w = np.where(t1 <= t0, 0.0, (tq_s - t0) / (t1 - t0))
        p = (1.0 - w) * p0 + w * p1
        first = self._p[lo % ring, :, cols].T
        last = self._p[(R - 1) % ring, :, cols].T
        p = np.where(k == lo, first, np.where(k >= R, last, p))
        return p, valid

    def update(self, dt: float, u_prev, d_hat, v_meas):
        check_dt(dt)
        then, valid = self._estimate_at(self.y_t)
        innov = np.where(valid, self.y - then[:3], 0.0)
        sigma = np.where(valid, self.t - self.y_t, np.nan)
        # departure: the innovation carried to the present (DelayObserver)
        carried = innov - (self.corr - then[3:6]) + (self.bias_int - then[6:]) - self.bias * np.where(valid, sigma, 0.0)
        corr = np.where(self.compensate & valid, carried, innov)
        chi = u_prev - self.g - self.c * self.vel                       # eq. 6 model
        pos_dot = self.vel + self.k1 * corr                             # eq. 18, first row
        vel_dot = chi + self.k2 * corr + d_hat                          # eq. 18, second row
        vel_dot = vel_dot + self.kv * (v_meas - self.bias - self.vel)   # departure: current velocity
        self.bias = self.bias - dt * self.kb * corr
        self.corr = self.corr + dt * self.k1 * corr
        self.bias_int = self.bias_int + dt * self.bias
        self.pos = self.pos + dt * pos_dot
        self.vel = self.vel + dt * vel_dot
        self.t += dt
        self.innovation = innov
        self.sigma = sigma
        self._record()


def attitude_to_virtual(phi, theta, psi, u4, m):
    """Eq. 3 (mavctl.control.position.attitude_to_virtual) on (N,) arrays."""
    cf, sf = np.cos(phi), np.sin(phi)
    ct, st = np.cos(theta), np.sin(theta)
    cp, sp = np.cos(psi), np.sin(psi)
    a = u4 / m
    return np.stack([a * (cf * st * cp + sf * sp), a * (cf * st * sp - sf * cp), a * (cf * ct)])


def virtual_to_attitude(ux, uy, uz, psi, m):
    """Eq. 4 (mavctl.control.position.virtual_to_attitude) on (N,) arrays."""
    c, s = np.cos(psi), np.sin(psi)
    theta = np.arctan((ux * c + uy * s) / uz)
    phi = np.arctan(np.cos(theta) * (ux * s - uy * c) / uz)
    u4 = uz * m / (np.cos(theta) * np.cos(phi))
    return phi, theta, u4


class BatchPositionLaw:
    """PositionLaw (eq. 41 with its limits) for N vehicles."""

    def __init__(self, lam, K, m, g, drag_lin, thrust_max, max_tilt, uz_min, max_error):
        self.lam, self.K, self.m = lam, K, m
        self.e_max = np.where(max_error > 0.0, max_error, np.inf)
        self.gvec = np.stack([np.zeros_like(g), np.zeros_like(g), g])
        self.c = drag_lin / m
        self.thrust_max, self.max_tilt, self.uz_min = thrust_max, max_tilt, uz_min
        self._tan_max = np.tan(max_tilt)

    def update(self, pos_hat, vel_hat, p_d, v_d, a_d, d_hat, psi):
        e = pos_hat - p_d[:, None]
        e_dot = vel_hat - v_d[:, None]
        inside = ~(np.abs(e) > self.e_max)                                     # (position._eq41)
        S = e_dot + self.lam * np.where(inside, e, np.copysign(self.e_max, e))   # eq. 39
        f = -self.c * vel_hat
        u = a_d[:, None] - f - np.where(inside, self.lam * e_dot, 0.0) + self.gvec - d_hat - self.K * S   # eq. 41
        uz = np.maximum(u[2], self.uz_min)
        uz = np.where(np.isnan(u[2]), u[2], uz)          # max(nan, uz_min) is nan in Python
        phi, theta, u4 = virtual_to_attitude(u[0], u[1], uz, psi, self.m)
        tilt = np.arccos(np.minimum(1.0, np.cos(phi) * np.cos(theta)))
        over = tilt > self.max_tilt
        if over.any():
            with np.errstate(divide="ignore", invalid="ignore"):
                k = self._tan_max / np.tan(tilt)
            p2, t2, u42 = virtual_to_attitude(u[0] * k, u[1] * k, uz, psi, self.m)
            phi, theta, u4 = np.where(over, p2, phi), np.where(over, t2, theta), np.where(over, u42, u4)
        u4 = np.minimum(u4, self.thrust_max)
        return phi, theta, u4, S


# ---------------------------------------------------------------- the flight
@dataclass
class BatchLog:
    """The flights of a batch.  t: (steps,); ref: (steps, 4) x, y, z, psi of
    the reference; state: (N, steps, 12) truth (STATE order) or None;
    pos: (N, steps, 3) true position; U: (N, steps, 4) applied inputs or None;
    pos_hat, vel_hat: (N, steps, 3) the delay observer's estimates or None;
    diverged: (N,) time at which the simulation of each vehicle stopped being
    finite (nan: it did not)."""
    t: np.ndarray
    ref: np.ndarray
    pos: np.ndarray
    state: np.ndarray | None
    U: np.ndarray | None
    pos_hat: np.ndarray | None
    vel_hat: np.ndarray | None
    diverged: np.ndarray
    controller: str
    trajectory: str
    seeds: list

    def __len__(self) -> int:
        return self.pos.shape[0]

    def flight(self, i: int) -> dict:
        """Vehicle i's log as columns named like mavctl.inprocess.COLUMNS
        (those the batch keeps), for mavctl.study.summarize and the metrics."""
        d = {"t": self.t, "x_ref": self.ref[:, 0], "y_ref": self.ref[:, 1], "z_ref": self.ref[:, 2],
             "psi_ref": self.ref[:, 3], "x": self.pos[i, :, 0], "y": self.pos[i, :, 1], "z": self.pos[i, :, 2]}
        if self.state is not None:
            for name, k in (("phi", 0), ("theta", 2), ("psi", 4), ("vx", 7), ("vy", 9), ("vz", 11)):
                d[name] = self.state[i, :, k]
        if self.U is not None:
            for k in range(4):
                d[f"U{k + 1}"] = self.U[i, :, k]
        if self.pos_hat is not None:
            for k, a in enumerate("xyz"):
                d[f"{a}_hat"] = self.pos_hat[i, :, k]
                d[f"v{a}_hat"] = self.vel_hat[i, :, k]
        return d


def batch_key(p: Params, trajectory=None, duration=None) -> tuple:
    """What vehicles flown in one batch must share: the trajectory and its
    yaw, the duration, the physics and control rates (those of the params
    file where fly_batch is not given them)."""
    s = p.scenario
    return (s.trajectory if trajectory is None else None, s.yaw, s.duration if duration is None else None,
            s.physics_rate, s.control_rate, p.controller.max_dt_s)


def fly_batch(params_list, seeds, controller: str = "c4", trajectory: str | Reference | None = None,
              duration: float | None = None, record: str = "full") -> BatchLog:
    """N flights of mavctl.inprocess.fly(params_list[i], controller,
    trajectory, duration, seeds[i]) stepped together.  record: "full"
    (state, inputs, estimates) or "position" (the true position only, for
    sweeps: 24 bytes per vehicle and step)."""
    params_list = list(params_list)
    seeds = [int(s) for s in seeds]
    N = len(params_list)
    if N == 0 or len(seeds) != N:
        raise ValueError("fly_batch needs one seed per params")
    if record not in ("full", "position"):
        raise ValueError(f"record must be 'full' or 'position', got {record!r}")
    kd = controller_kind(controller)
    if kd.outer != "smc":
        raise ValueError(f"the batch flies c1-c4 (eq. 39-41 outer loop), not {controller!r}")
    if len({batch_key(p, trajectory, duration) for p in params_list}) > 1:
        raise ValueError("a batch's vehicles must share scenario.trajectory, yaw, duration, physics_rate "
                         "and control_rate; fly the others in another batch")
    scn = params_list[0].scenario
    ref = trajectory if isinstance(trajectory, Reference) else make_reference(trajectory or scn.trajectory, scn.yaw)
    duration = scn.duration if duration is None else float(duration)

    # ---- the world (World + make_world of mavctl.inprocess)
    h_us = int(round(1e6 / scn.physics_rate))
    if abs(h_us - 1e6 / scn.physics_rate) > 1e-6:
        raise ValueError(f"physics_rate {scn.physics_rate:g} Hz must give a whole number of microseconds per step")
    h = h_us * 1e-6
    n_sub = max(1, int(round(scn.physics_rate / scn.control_rate)))
    n_ctrl = int(round(duration * scn.control_rate))
    n_phys = n_ctrl * n_sub
    plants = [p.plant.vehicle for p in params_list]
    quad = BatchQuadrotor(plants, [p.scenario.dist_att for p in params_list],
                          [p.scenario.dist_pos for p in params_list])
    rotors = BatchRotors(plants, [p.plant.motor_tau for p in params_list], h)
    vehicles = [p.vehicle for p in params_list]
    mixer = BatchMixer(vehicles)                  # the firmware's and the controller's (both [vehicle])
    rngs = [_world_rngs(s) for s in seeds]
    sens = [p.sensors for p in params_list]
    plans = []
    for p_s, r in zip(sens, rngs):
        gps = DelayedGps(p_s.gps_rate, DelayModel(p_s.delay_kind, p_s.delay_min, p_s.delay_max), r["gps"],
                         p_s.gps_noise, p_s.gps_dropout, p_s.gps_vel_noise, r["gps_vel"])
        gps.reset(0.0)
        plans.append(plan_gps(gps, h_us, n_phys, n_sub))
    vel_sensor = BatchVelocitySensor([r["velocity"] for r in rngs], [s.vel_noise for s in sens],
                                     [s.vel_bias for s in sens], [s.vel_bias_tau for s in sens],
                                     [s.vel_bias_z for s in sens])
    att_sensor = BatchAttitudeSensor([r["attitude"] for r in rngs], [s.att_noise for s in sens],
                                     [s.rate_noise for s in sens])

    # GPS events: takes by physics step, arrivals by control step
    take_v = np.concatenate([np.full(len(pl.take_step), v) for v, pl in enumerate(plans)]).astype(np.int64)
    take_j = np.concatenate([np.asarray(pl.take_step, dtype=np.int64) for pl in plans])
    noise = np.concatenate([pl.noise for pl in plans]).reshape(-1, 3).T          # (3, n)
    t_smp = np.concatenate([pl.t_sample for pl in plans])
    arrive = np.concatenate([pl.arrive for pl in plans]).astype(np.int64)
    n_smp = len(take_j)
    rank = np.zeros(n_smp, dtype=np.int64)          # order among one vehicle's arrivals at one control step
    start = 0
    for pl in plans:
        a = pl.arrive
        for i in range(1, len(a)):
            rank[start + i] = rank[start + i - 1] + 1 if a[i] == a[i - 1] else 0
        start += len(a)
    by_take = np.argsort(take_j, kind="stable")
    take_steps = take_j[by_take].tolist()
    by_arr = np.lexsort((rank, arrive))
    arr_k = arrive[by_arr].tolist()
    smp_pos = np.zeros((3, n_smp))

    # place: at rest at the first reference point, rotors at hover (World.place)
    r0 = ref.at(0.0)
    A, W, V = np.zeros((3, N)), np.zeros((3, N)), np.zeros((3, N))     # angles, Euler rates, velocity
    P = np.tile(np.asarray(r0.pos, float)[:, None], (1, N))            # position
    m_p = _col([v.mass_kg for v in plants])
    g_p = _col([v.gravity_m_s2 for v in plants])
    w_hover = m_p * g_p / (4.0 * _col([v.k_thrust for v in plants]))
    rotors.w[:] = w_hover
    w2_cmd = np.tile(w_hover, (4, 1))

    # ---- the controller (Cascade: OuterLoop, InnerLoop, Mixer)
    cfgs = [p.controller for p in params_list]
    max_dt = cfgs[0].max_dt_s
    n_records = (n_ctrl + 1) * (math.ceil(1.0 / scn.control_rate / max_dt) + 1) + 2
    m = _col([v.mass_kg for v in vehicles])
    g = _col([v.gravity_m_s2 for v in vehicles])
    drag_lin = _axes([v.drag_lin for v in vehicles])
    c_lin = drag_lin / m
    gvec = np.stack([np.zeros(N), np.zeros(N), g])
    law = BatchPositionLaw(_axes([c.position.lam for c in cfgs]), _axes([c.position.K for c in cfgs]), m, g,
                           drag_lin, _col([v.thrust_max_n for v in vehicles]), _col([c.max_tilt_rad for c in cfgs]),
                           _col([c.uz_min for c in cfgs]), _col([c.position.max_error for c in cfgs]))
    pdob = DisturbanceObserver(_axes([c.pos_dob_L for c in cfgs]))
    ramp_w = _axes([c.pos_dob_omega for c in cfgs])
    ramp = ramp_w[0] > 0.0                        # the vehicles with the ramp observer instead of eq. 8
    rdob = RampDisturbanceObserver(ramp_w) if np.any(ramp) else None
    all_ramp = bool(np.all(ramp))                 # then eq. 8 is not stepped at all
    lpf_w = _col([c.pos_dob_lpf for c in cfgs])
    obs = BatchDelayObserver(_axes([c.delay_k1 for c in cfgs]), _axes([c.delay_k2 for c in cfgs]), c_lin, gvec,
                             _col([c.delay_history_s for c in cfgs]), _axes([c.delay_kv for c in cfgs]),
                             _axes([c.delay_kb for c in cfgs]), n_records,
                             compensate=[c.delay_compensate for c in cfgs])
    I = _axes([v.inertia_kg_m2 for v in vehicles])
    arm = _col([v.arm_m for v in vehicles])
    drag_rot = _axes([v.drag_rot for v in vehicles])
    gains = AttitudeGains(_axes([c.attitude.lam for c in cfgs]), _axes([c.attitude.K for c in cfgs]),
                          _axes([c.attitude.eta for c in cfgs]), np.array([c.attitude.p for c in cfgs]),
                          np.array([c.attitude.q for c in cfgs]), _col([c.attitude.varsigma for c in cfgs]),
                          _col([c.attitude.delta for c in cfgs]))
    att_law = AttitudeLaw(kd.surface, gains, I, drag_rot, arm, np.stack([v.torque_max_nm for v in vehicles], axis=1))
    b_in, c_in = 1.0 / I, drag_rot * arm / I
    cfilter = BatchCommandFilter([c.filter_omega for c in cfgs], [c.filter_zeta for c in cfgs])
    budget = _col([c.filter_budget for c in cfgs])
    schedule = BandwidthSchedule(budget, _col([c.filter_omega_min for c in cfgs]),
                                 np.max(cfilter.w[:2], axis=0)) if np.any(budget > 0.0) else None
    adob = DisturbanceObserver(_axes([c.att_dob_L for c in cfgs]))
    dobs = kd.disturbance_observers

    # ---- reset (mavctl.inprocess.fly, Cascade.reset)
    t = 0.0
    att, rates = att_sensor.measure(t, A, W)
    vel = vel_sensor.measure(t, V)
    obs.reset(t, np.tile(np.asarray(r0.pos, float)[:, None], (1, N)), vel)
    pdob.reset(vel, np.zeros((3, N)))
    if rdob is not None:
        rdob.reset(vel)
    lpf_y = np.zeros((3, N))
    # the outer poles for a lighter plant (position.LightPlantGains), where a vehicle has them
    lights = [c.light for c in cfgs]
    has_light = np.array([lt is not None for lt in lights]) & dobs
    if np.any(has_light):
        lam_hi, K_hi = law.lam, law.K
        lam_lo = _axes([c.light.lam if c.light else c.position.lam for c in cfgs])
        K_lo = _axes([c.light.K if c.light else c.position.K for c in cfgs])
        margin = np.array([c.light.margin if c.light else 1.0 for c in cfgs])
        light_w = np.array([c.light.omega if c.light else 0.0 for c in cfgs])
        eff = np.where(has_light, 1.0 + margin, 1.0)               # OuterLoop.reset: on the light gains
    v_prev = vel.copy()
    att_prev = att.copy()
    thrust_prev = m * g                               # OuterLoop.reset: as if hovering
    t_outer = t
    cfilter.reset(att)
    if schedule is not None:
        w0 = schedule.reset(att[0], att[1])
        cfilter.set_roll_pitch_omega(w0, budget > 0.0)
    adob.reset(rates, np.zeros((3, N)))
    u_prev_in = np.zeros((3, N))
    rates_prev = rates.copy()
    ref_in = (att.copy(), np.zeros((3, N)), np.zeros((3, N)))
    t_inner = t

    steps = n_ctrl + 1
    full = record == "full"
    rec_pos = np.empty((steps, 3, N))
    rec_state = np.empty((steps, 12, N)) if full else None
    rec_U = np.empty((steps, 4, N)) if full else None
    rec_ph = np.empty((steps, 3, N)) if full else None
    rec_vh = np.empty((steps, 3, N)) if full else None
    rec_t = np.empty(steps)
    rec_ref = np.empty((steps, 4))
    died = np.full(N, np.nan)
    alive = np.ones(N, dtype=bool)
    t_us = 0
    p_take = 0
    p_arr = 0
    zeros3 = np.zeros((3, N))
    err = np.seterr(all="ignore")          # a diverged vehicle's NaNs must not stop the others
    try:
        for k in range(steps):
            t = t_us * 1e-6
            # position samples that arrived since the last step, in order (add_position_sample)
            while p_arr < n_smp and arr_k[p_arr] == k:
                q = p_arr
                while q < n_smp and arr_k[q] == k:
                    q += 1
                sel = by_arr[p_arr:q]
                for r in np.unique(rank[sel]):
                    sr = sel[rank[sel] == r]
                    obs.add_samples(take_v[sr], t_smp[sr], smp_pos[:, sr])
                p_arr = q
            while p_arr < n_smp and arr_k[p_arr] < k:     # nothing arrives before the first step
                p_arr += 1
            att, rates = att_sensor.measure(t, A, W)
            vel = vel_sensor.measure(t, V)
            rp = ref.at(t)

            # outer loop (OuterLoop.update, no lead)
            gap = t - t_outer
            if gap > 1e-9:
                th = thrust_prev
                u_held = 0.5 * (attitude_to_virtual(att_prev[0], att_prev[1], att_prev[2], th, m)
                                + attitude_to_virtual(att[0], att[1], att[2], th, m))
                n = max(1, math.ceil(gap / max_dt - 1e-9))
                for _ in range(n):
                    if dobs:
                        a_known = -c_lin * v_prev + u_held - gvec                  # eq. 6 without d
                        if rdob is None:
                            d8 = pdob.update(gap / n, vel, a_known)                # eq. 8
                        elif all_ramp:                                             # its departure
                            d8 = rdob.update(gap / n, vel, a_known)
                        else:
                            d8 = np.where(ramp, rdob.update(gap / n, vel, a_known), pdob.update(gap / n, vel, a_known))
                        lpf_y = np.where(lpf_w > 0.0, lpf_y + (1.0 - np.exp(-lpf_w * (gap / n))) * (d8 - lpf_y),
                                         d8)
                    obs.update(gap / n, u_held, lpf_y if dobs else zeros3, vel)   # eq. 18
                if np.any(has_light):                                          # position.thrust_effectiveness
                    ta = u_held[2]
                    k_new = eff + (1.0 - np.exp(-light_w * gap)) * (1.0 + lpf_y[2] / np.where(ta > 1.0, ta, 1.0)
                                                                   - eff)
                    eff = np.where(has_light & (ta > 1.0), k_new, eff)
                t_outer = t
            d_hat = lpf_y if dobs else zeros3
            if np.any(has_light):                                              # position.light_share, blend_gains
                f = np.round(20.0 * np.clip((eff - 1.0) / margin, 0.0, 1.0)) / 20.0
                law.lam = np.where(has_light, lam_hi + f * (lam_lo - lam_hi), lam_hi)
                law.K = np.where(has_light, K_hi + f * (K_lo - K_hi), K_hi)
            phi_d, theta_d, thrust, _S = law.update(obs.pos, obs.vel, rp.pos, rp.vel, rp.acc, d_hat, att[2])
            v_prev = vel
            att_prev = att
            sp = np.stack([phi_d, theta_d, np.full(N, rp.yaw)])

            # inner loop (InnerLoop.update)
            dt = min(t - t_inner, max_dt)
            if dt > 1e-9:
                if dobs:
                    adob.update(dt, rates, -c_in * rates_prev + b_in * u_prev_in)      # eq. 7
                sp[2] = cfilter.r[2] + wrap_pi(sp[2] - cfilter.r[2])
                if schedule is not None:
                    cfilter.set_roll_pitch_omega(schedule.update(dt, sp[0], sp[1]), budget > 0.0)
                ref_in = cfilter.update(dt, sp)
                t_inner = t
            d_att = adob.d_hat if dobs else zeros3
            out = att_law.update(att, rates, ref_in[0], ref_in[1], ref_in[2], d_att)
            rates_prev = rates
            U = mixer.feasible(np.vstack([out.torque_nm, thrust]))
            u_prev_in = U[:3].copy()
            thrust_prev = U[3].copy()

            rec_t[k] = t
            rec_ref[k] = (*rp.pos, rp.yaw)
            rec_pos[k] = P
            if full:
                st = rec_state[k]
                st[0:6:2], st[1:6:2], st[6::2], st[7::2] = A, W, P, V
                rec_U[k] = U
                rec_ph[k] = obs.pos
                rec_vh[k] = obs.vel
            if k == n_ctrl:
                break
            w2_cmd = mixer.allocate(U)                          # World.command: the firmware's mixer
            for _ in range(n_sub):
                j = t_us // h_us
                while p_take < n_smp and take_steps[p_take] == j:    # GPS samples taken now (World.step)
                    q = p_take
                    while q < n_smp and take_steps[q] == j:
                        q += 1
                    sel = by_take[p_take:q]
                    smp_pos[:, sel] = P[:, take_v[sel]] + noise[:, sel]
                    p_take = q
                Ua = rotors.step(w2_cmd)
                A, W, P, V = quad.step(t_us * 1e-6, A, W, P, V, Ua, h)       # eq. 1, RK4
                t_us += h_us
            bad = alive & ~(np.isfinite(A).all(axis=0) & np.isfinite(W).all(axis=0)
                            & np.isfinite(P).all(axis=0) & np.isfinite(V).all(axis=0))
            if bad.any():
                died[bad] = t
                alive &= ~bad
    finally:
        np.seterr(**err)

    mv = lambda a: None if a is None else np.ascontiguousarray(np.moveaxis(a, 2, 0))
    return BatchLog(rec_t, rec_ref, mv(rec_pos), mv(rec_state), mv(rec_U), mv(rec_ph), mv(rec_vh), died,
                    controller, getattr(ref, "name", "table"), seeds)
