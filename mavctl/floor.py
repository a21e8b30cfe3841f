"""The floor of a params file's world: the smallest horizontal position error
that any linear controller could reach with its sensors and its airframe,
against a disturbance it must estimate (`mavctl floor`).

One horizontal axis, linearised about hover, on the control step dt:

    p' = v,   v' = g theta + d,   theta' = q,   q' = tau / I,
    tau' = (tau_c - tau) / motor_tau

with the plant's inertia I (the true vehicle, [plant]) and the sensors of
[sensors]: the current velocity v + b + white noise (b the wandering bias, a
first-order Gauss-Markov process), the attitude and its rate with white
noise, and the GPS position p(t - a) with white noise, where a is the age of
the newest sample in use.  The disturbance d4..d6 = A cos t is taken as a
Gauss-Markov process of the same power (std A / sqrt 2) and 1 rad/s of
bandwidth.  The cost is E[p^2] + rho E[tau_c^2]: LQG (a Kalman predictor and
LQR on the state augmented with the last a/dt positions) gives the least
E[p^2] for the torque spent, and rho is chosen so that the torque's RMS is a
given share of the rotors' roll/pitch authority (eq. 2's torque limit).

What makes it optimistic:
- the model is exact (no [plant] error, no lag but the motor's, no yaw);
- each instant is given the information of a fixed delay equal to the age
  of its newest sample (the `paper` kind's samples arrive in order, so it has
  exactly that; `uniform`'s, less).
What does not: the disturbance is a process the loop must estimate all the
time; the world's d = A cos t is smoother, and the same loop meets it with
less error (simulate, disturbance "world").
What makes it approximate (a controller a few per cent under it is possible):
- E[p^2] is averaged over the ages of a flight (from the world's own
  DelayedGps, mavctl.sim.sensors) as if each age held long;
- the GPS samples at gps_rate are spread over every step as one measurement
  with gps_rate/control_rate of their information (variance scaled up).
simulate() flies the same loop without those two: each fix fused once as it
arrives, with the age the world gives it, by a time-varying Kalman predictor.

From the RMS and the rate of zero crossings the floor also gives the expected
largest |error| over the settled part of a flight (the settled max of the
README's tables): for a stationary Gaussian error with std s and zero
up-crossing rate nu, over T seconds, E[max |p|] ~ s (sqrt(2 ln n) + 0.5772 /
sqrt(2 ln n)) with n = 2 nu T (Cramer and Leadbetter, extremes of Gaussian
processes; tests/test_floor.py checks it against a simulated process).

Pure: no sockets, clocks or files; scipy's Riccati and Lyapunov solvers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .params import Params
from .sim.sensors import DelayedGps, DelayModel

EULER_GAMMA = 0.5772156649

# the state: position, velocity, attitude angle, its rate, the torque, the
# velocity's bias, the disturbance; then the delayed positions
P, V, TH, Q, TAU, B, D = range(7)
N_BASE = 7


@dataclass(frozen=True)
class AxisModel:
    """One horizontal axis of a params file's world (SI units)."""
    inertia: float             # kg m^2, the plant's (roll or pitch)
    torque_max: float          # N m, eq. 2's roll/pitch authority
    gravity: float
    motor_tau: float           # s
    dt: float                  # s, the control step
    vel_noise: float           # m/s, white, per step
    vel_bias: float            # m/s, the bias's std
    vel_bias_tau: float        # s
    att_noise: float           # rad
    rate_noise: float          # rad/s
    gps_noise: float           # m
    gps_rate: float            # Hz
    dist: float                # m/s^2, amplitude of d4..d6 = A cos t
    ages: tuple                # s, the GPS ages to average over (equally likely)

    @classmethod
    def from_params(cls, p: Params, axis: int = 0, ages: tuple | None = None) -> "AxisModel":
        """axis 0 (x, pitch) or 1 (y, roll) of p's plant and sensors; ages
        default to gps_ages(p)."""
        s, plant = p.sensors, p.plant.vehicle
        which = 1 if axis == 0 else 0                      # x moves with the pitch, y with the roll
        return cls(inertia=plant.inertia_kg_m2[which], torque_max=float(plant.torque_max_nm[which]),
                   gravity=plant.gravity_m_s2, motor_tau=p.plant.motor_tau, dt=1.0 / p.scenario.control_rate,
                   vel_noise=s.vel_noise, vel_bias=s.vel_bias, vel_bias_tau=s.vel_bias_tau,
                   att_noise=s.att_noise, rate_noise=s.rate_noise, gps_noise=s.gps_noise, gps_rate=s.gps_rate,
                   dist=p.scenario.dist_pos, ages=gps_ages(p) if ages is None else tuple(ages))


def gps_ages(p: Params, n: int = 11, seed: int = 1, duration: float = 120.0) -> tuple:
    """n quantiles of the age of the newest GPS sample in use at the control
    steps of a flight, from the world's own DelayedGps (gps_releases: its
    delay kind and bounds), after the first second."""
    rel = gps_releases(p, duration, seed)
    dt = 1.0 / p.scenario.control_rate
    ages, last = [], None
    for k in range(int(duration * p.scenario.control_rate)):
        if k in rel:
            last = (k, rel[k])
        if last is not None and k * dt >= 1.0:
            ages.append(last[1] + (k - last[0]) * dt)         # the newest sample ages with the clock
    q = (np.arange(n) + 0.5) / n
    return tuple(float(a) for a in np.quantile(ages, q))


def _matrices(m: AxisModel, age: float):
    """The discrete system of the module docstring, with the GPS age as a
    chain of delayed positions: A, B, the process noise W, C, the
    measurement noise Vn."""
    nd = int(round(age / m.dt))
    n = N_BASE + nd
    dt = m.dt
    A, Bm = np.zeros((n, n)), np.zeros((n, 1))
    A[P, P], A[P, V] = 1.0, dt
    A[V, V], A[V, TH], A[V, D] = 1.0, dt * m.gravity, dt
    A[TH, TH], A[TH, Q] = 1.0, dt
    A[Q, Q], A[Q, TAU] = 1.0, dt / m.inertia
    am = math.exp(-dt / m.motor_tau) if m.motor_tau > 0.0 else 0.0
    A[TAU, TAU], Bm[TAU, 0] = am, 1.0 - am
    ab, ad = math.exp(-dt / m.vel_bias_tau), math.exp(-dt)
    A[B, B], A[D, D] = ab, ad
    if nd:
        A[N_BASE, P] = 1.0
        for k in range(1, nd):
            A[N_BASE + k, N_BASE + k - 1] = 1.0
    W = np.eye(n) * 1e-14                                  # (keeps the Riccati equations regular)
    W[B, B] += (1.0 - ab * ab) * m.vel_bias ** 2
    W[D, D] += (1.0 - ad * ad) * m.dist ** 2 / 2.0
    C = np.zeros((4, n))
    C[0, V] = C[0, B] = 1.0                                # the velocity an estimator publishes
    C[1, TH], C[2, Q] = 1.0, 1.0
    C[3, N_BASE + nd - 1 if nd else P] = 1.0               # the GPS position, age old
    spread = max(1.0, 1.0 / (m.gps_rate * dt))
    Vn = np.diag([max(m.vel_noise, 1e-6) ** 2, max(m.att_noise, 1e-6) ** 2, max(m.rate_noise, 1e-6) ** 2,
                  max(m.gps_noise, 1e-6) ** 2 * spread])
    return A, Bm, W, C, Vn


@dataclass(frozen=True)
class FloorPoint:
    rho: float
    pos_rms: float             # m
    vel_rms: float             # m/s, of the error's rate
    torque_rms: float          # N m

    def expected_max(self, window_s: float) -> float:
        """E[max |p|] over window_s (module docstring)."""
        return expected_max(self.pos_rms, self.vel_rms, window_s)


def expected_max(std: float, rate_std: float, window_s: float) -> float:
    """Expected largest |x| of a stationary Gaussian x over window_s, from its
    std and the std of its rate (Rice's zero up-crossing rate)."""
    nu = rate_std / (2.0 * math.pi * std)
    n = max(2.0 * nu * window_s, math.e)
    r = math.sqrt(2.0 * math.log(n))
    return std * (r + EULER_GAMMA / r)


def lqr_gain(m: AxisModel, rho: float) -> np.ndarray:
    """The LQR gain on the base states at rho (cost E[p^2] + rho E[tau_c^2]):
    tau_c = -K x_hat; the delayed positions, neither controllable nor costed,
    get 0 and are left out."""
    from scipy.linalg import solve_discrete_are
    A, Bm = _matrices(m, 0.0)[:2]                          # age 0: the base states alone
    Qc = np.eye(N_BASE) * 1e-9
    Qc[P, P] = 1.0
    X = solve_discrete_are(A, Bm, Qc, np.array([[rho]]))
    return np.linalg.solve(rho + Bm.T @ X @ Bm, Bm.T @ X @ A)[0]


class Floor:
    """The LQG loop of one AxisModel at any rho.  By the separation principle
    the Kalman predictor (one per GPS age, solved once) does not depend on
    rho, and the state is its estimate plus an error orthogonal to it, so
    E[x x'] = Cov(x_hat) + P, where x_hat is driven by the white innovations
    through L; only the LQR gain and a Lyapunov equation depend on rho."""

    def __init__(self, m: AxisModel):
        from scipy.linalg import solve_discrete_are
        self.m = m
        self._ages = []
        for age in m.ages:
            A, Bm, W, C, Vn = _matrices(m, age)
            Pp = solve_discrete_are(A.T, C.T, W, Vn)
            S = C @ Pp @ C.T + Vn                                        # the innovations' covariance
            L = A @ Pp @ C.T @ np.linalg.inv(S)                          # the predictor's gain
            self._ages.append((A, Bm, Pp, L, L @ S @ L.T))

    def loop(self, rho: float, i: int = 0) -> tuple:
        """The loop of age i at rho, to simulate it: (A, B, C, K, L), with
        x' = A x + B tau_c + w, y = C x + v, tau_c = -K x_hat and the
        predictor x_hat' = A x_hat + B tau_c + L (y - C x_hat)."""
        A, Bm, _, L, _ = self._ages[i]
        K = np.zeros(A.shape[0])
        K[:N_BASE] = lqr_gain(self.m, rho)
        return A, Bm[:, 0], _matrices(self.m, self.m.ages[i])[3], K, L

    def at(self, rho: float) -> FloorPoint:
        """E[p^2], E[p'^2] and E[tau_c^2] at rho, averaged over the ages."""
        from scipy.linalg import solve_discrete_lyapunov
        K0 = lqr_gain(self.m, rho)
        sums = np.zeros(3)
        for A, Bm, Pp, _, LSL in self._ages:
            K = np.zeros(A.shape[0])
            K[:N_BASE] = K0
            Xh = solve_discrete_lyapunov(A - np.outer(Bm[:, 0], K), LSL)   # Cov(x_hat)
            sums += (Xh[P, P] + Pp[P, P], Xh[V, V] + Pp[V, V], K @ Xh @ K)
        return FloorPoint(rho, *(float(math.sqrt(x)) for x in sums / len(self._ages)))

    def at_torque(self, torque_rms: float, tol: float = 0.005) -> FloorPoint:
        """The point whose torque RMS is torque_rms (to tol), by bisection on
        log rho (the torque falls as rho grows)."""
        lo, hi = -12.0, 4.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            pt = self.at(10.0 ** mid)
            if abs(pt.torque_rms / torque_rms - 1.0) < tol:
                break
            lo, hi = (mid, hi) if pt.torque_rms > torque_rms else (lo, mid)
        return pt


def gps_releases(p: Params, seconds: float, seed: int) -> dict:
    """{control step: age (s)} of the GPS samples released at each control
    step of a flight of `seconds` (the newest sample released there, if it
    is newer than the one in use), from the world's own DelayedGps."""
    s, scn = p.sensors, p.scenario
    gps = DelayedGps(s.gps_rate, DelayModel(s.delay_kind, s.delay_min, s.delay_max), np.random.default_rng(seed))
    gps.reset(0.0)
    n_sub = max(1, int(round(scn.physics_rate / scn.control_rate)))
    dt_phys, dt = 1.0 / scn.physics_rate, 1.0 / scn.control_rate
    out, newest = {}, -math.inf
    for k in range(int(seconds * scn.physics_rate)):
        t = k * dt_phys
        if gps.sample_due(t):
            gps.take(t, (0.0, 0.0, 0.0))
        for smp in gps.release(t):
            if smp.t_sample > newest:                  # an older one than the newest adds nothing here
                newest = smp.t_sample
                step = -(-k // n_sub)                  # the control step that first sees it
                out[step] = step * dt - newest
    return out


def simulate(p: Params, rho: float, axis: int = 0, seed: int = 1, seconds: float | None = None,
             disturbance: str = "world") -> tuple:
    """One flight of the LQG loop of p's axis, with no approximation of
    Floor's but the linear model: the GPS fixes at their rate and with the
    ages the world's DelayedGps gives them, each fused once as it arrives by
    a time-varying Kalman predictor (the delayed positions up to the oldest
    age), and the LQR gain of Floor.gain.  The loop models the disturbance
    as Floor does (a Gauss-Markov process); the one it meets is the world's,
    d = A cos t from the flight's start (disturbance "world", SPEC's d4..d6),
    or that process itself ("process").  Returns (settled max |p|, settled
    RMS, torque RMS) after p.scenario.settle of the flight (and a first 10 s
    to settle the filter, not counted)."""
    if disturbance not in ("world", "process"):
        raise ValueError(f"disturbance {disturbance!r}: world or process")
    scn = p.scenario
    seconds = scn.duration if seconds is None else seconds
    burn = 10.0
    rel = {k: int(round(a * scn.control_rate)) for k, a in gps_releases(p, burn + seconds, seed).items()}
    nd = max(rel.values()) + 1
    m = AxisModel.from_params(p, axis, ages=((nd - 1) * 1.0 / scn.control_rate,))
    A, Bm, W, C, Vn = _matrices(m, (nd - 1) / scn.control_rate)
    n = A.shape[0]
    K = np.zeros(n)
    K[:N_BASE] = lqr_gain(m, rho)
    B = Bm[:, 0]
    Vn = Vn.copy()
    Vn[3, 3] = max(m.gps_noise, 1e-6) ** 2                 # one fix, its own noise: nothing spread
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(7,)))
    sw, sv = np.sqrt(np.diag(W)), np.sqrt(np.diag(Vn))
    world = disturbance == "world"
    if world:
        sw[D] = 0.0                                        # d is set below, not drawn
    x, xh, Pk = np.zeros(n), np.zeros(n), np.eye(n) * 1e-4
    Cs = C[:3]
    start = int(round((burn + scn.settle) / m.dt))
    ps, us = [], []
    for k in range(int(round((burn + seconds) / m.dt))):
        if world:
            x[D] = m.dist * math.cos(k * m.dt - burn)
        age = rel.get(k)
        if age is None:
            Ck, Vk = Cs, Vn[:3, :3]
        else:
            row = np.zeros(n)
            row[N_BASE + age - 1 if age > 0 else P] = 1.0
            Ck, Vk = np.vstack([Cs, row]), Vn
        y = Ck @ x + sv[:len(Ck)] * rng.standard_normal(len(Ck))
        u = -K @ xh
        S = Ck @ Pk @ Ck.T + Vk
        L = A @ Pk @ Ck.T @ np.linalg.inv(S)
        xh = A @ xh + B * u + L @ (y - Ck @ xh)
        Pk = A @ Pk @ A.T + W - L @ S @ L.T
        x = A @ x + B * u + sw * rng.standard_normal(n)
        if k >= start:
            ps.append(x[P])
            us.append(u)
    ps = np.asarray(ps)
    return float(np.abs(ps).max()), float(np.sqrt(np.mean(ps ** 2))), float(np.sqrt(np.mean(np.square(us))))


SHARES = (1.0 / 3.0, 1.0 / 2.0)      # torque RMS over the authority: rarely / often (5 %) at the limit


def study(p: Params, shares=SHARES, flights: int = 0) -> dict:
    """The floor of x and y at each torque share, with the expected settled
    max; with flights > 0, also the mean over that many simulated flights
    (seeds 1..flights) of the settled max and RMS against the world's own
    disturbance (simulate)."""
    window = p.scenario.duration - p.scenario.settle
    ages = gps_ages(p)
    rows = []
    for axis, name in ((0, "x"), (1, "y")):
        m = AxisModel.from_params(p, axis, ages)
        f = Floor(m)
        for share in shares:
            pt = f.at_torque(share * m.torque_max)
            row = {"axis": name, "share": share, "torque_max": m.torque_max, "torque_rms": pt.torque_rms,
                   "pos_rms": pt.pos_rms, "expected_max": pt.expected_max(window)}
            if flights > 0:
                sims = np.array([simulate(p, pt.rho, axis, seed) for seed in range(1, flights + 1)])
                row.update(flights=flights, sim_max=float(sims[:, 0].mean()), sim_rms=float(sims[:, 1].mean()),
                           sim_torque_rms=float(sims[:, 2].mean()))
            rows.append(row)
    return {"params": p.path, "window_s": window, "ages": list(ages), "rows": rows}


def table(doc: dict) -> str:
    ages = doc["ages"]
    sim = "flights" in doc["rows"][0]
    lines = [f"LQG floor of {doc['params']} (one horizontal axis each; GPS age {min(ages):.2f}-{max(ages):.2f} s, "
             f"mean {np.mean(ages):.2f} s; settled window {doc['window_s']:g} s)", "",
             "| axis | torque RMS (N m) | of the authority | position RMS floor (m) | expected settled max (m) |"
             + (f" flown, {doc['rows'][0]['flights']} flights, d = A cos t: settled max / RMS (m) |" if sim else ""),
             "|---|---|---|---|---|" + ("---|" if sim else "")]
    for r in doc["rows"]:
        lines.append(f"| {r['axis']} | {r['torque_rms']:.2f} of {r['torque_max']:.2f} | {r['share']:.0%} | "
                     f"{r['pos_rms']:.4f} | {r['expected_max']:.4f} |"
                     + (f" {r['sim_max']:.4f} / {r['sim_rms']:.4f} |" if sim else ""))
    return "\n".join(lines)
