"""The compiled kernels (mavctl.jit, numba) against their plain-Python source,
and the world's kernel path against its generic Python path, to 1e-9."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mavctl import jit
from mavctl import params as P
from mavctl.sim import model
from mavctl.sim.world import World

SITL = P.load("params/sitl.toml")
compiled = pytest.mark.skipif(not jit.ENABLED, reason="numba not available or MAVCTL_JIT=0")


def _rand_rk4_args(rng):
    s = tuple(float(v) for v in rng.uniform(-1.0, 1.0, 12) * [0.5, 2, 0.5, 2, 3, 2, 50, 5, 50, 5, 50, 5])
    U = tuple(float(v) for v in rng.uniform(-0.5, 0.5, 3)) + (float(rng.uniform(0.0, 40.0)),)
    tri = lambda lo, hi: tuple(float(v) for v in rng.uniform(lo, hi, 3))
    d = [tuple(float(v) for v in rng.uniform(-0.2, 0.2, 6)) for _ in range(3)]
    return (s, *U, float(rng.uniform(1e-4, 1e-2)), tri(10.0, 200.0), tri(0.0, 2.0), tri(0.0, 1.0),
            float(rng.uniform(0.5, 3.0)), 9.80665, *d)


@compiled
def test_compiled_rk4_matches_its_python_source_on_random_inputs():
    rng = np.random.default_rng(11)
    for _ in range(500):
        a = _rand_rk4_args(rng)
        np.testing.assert_allclose(model.rk4_step(*a), model.rk4_step.py_func(*a), rtol=1e-9, atol=1e-12)


@compiled
def test_compiled_world_steps_matches_its_python_source_on_random_inputs():
    rng = np.random.default_rng(12)
    for trial in range(300):
        buf = rng.uniform(-1.0, 1.0, model.B_LEN)
        buf[model.B_W2:model.B_W2 + 4] = rng.uniform(0.0, 5e5, 4)
        buf[model.B_CMD:model.B_CMD + 4] = rng.uniform(0.0, 5e5, 4)
        buf[10] = rng.uniform(-0.01, 0.5)              # near the ground: touchdowns and lift-offs
        k = np.concatenate([rng.uniform(10.0, 200.0, 3), rng.uniform(0.0, 2.0, 3), rng.uniform(0.0, 1.0, 3),
                            [rng.uniform(1.0, 3.0), 9.80665, rng.uniform(0, 0.2), rng.uniform(0, 0.2),
                             float(trial % 2)], rng.uniform(-1e-5, 1e-5, 16)])
        k[model.K_A + 12:] = abs(k[model.K_A + 12:]) * 3   # thrust row: positive
        ground, contact = bool(trial % 3), bool(trial % 3 == 2)
        a_lag, t_us, n = float(rng.uniform(0.01, 1.0)), int(rng.integers(0, 10 ** 7)), int(rng.integers(1, 40))
        stop = (1e-9, 0.0, (t_us + 1000 * int(rng.integers(0, 50))) * 1e-6, 0.0, 0.0, math.inf)
        b1, b2 = buf.copy(), list(buf)
        r1 = model.world_steps(b1, k, a_lag, t_us, 1000, n, ground, contact, *stop)
        r2 = model.world_steps.py_func(b2, list(k), a_lag, t_us, 1000, n, ground, contact, *stop)
        assert (r1[0], bool(r1[1])) == (r2[0], bool(r2[1]))
        np.testing.assert_allclose(b1, b2, rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("delay", ["paper", "uniform", "none"])
def test_the_world_kernel_flies_as_the_generic_python_step_for_3000_steps(delay):
    # the kernel path (advance: rotors, eq. 2, disturbances, RK4, ground, with the
    # GPS stopping it) against step() through Rotors.step and Quadrotor.step,
    # which a disturbance function of its own forces
    from dataclasses import replace

    from mavctl.sim.sensors import DelayKind
    sens = replace(SITL.sensors, delay_kind=DelayKind.from_label(delay))

    def world():
        w = World(SITL.plant, SITL.vehicle, sens, 3, 1000.0, 0.1, 0.1, ground=True)
        w.place((0.0, 0.0, 0.0), hover=False)
        return w

    wk, wg = world(), world()
    d = wg.quad.disturbance
    wg.quad.disturbance = lambda t: d(t)          # not the world's own: the generic step
    m, g = SITL.vehicle.mass_kg, SITL.vehicle.gravity_m_s2
    rk, rg = [], []
    for c in range(300):
        U = (0.02 * math.sin(c / 7), 0.0, 0.01, m * g * (1.3 if c < 100 else 0.0))    # lift off, fall back
        wk.command(U)
        wg.command(U)
        rk += [(s.t_sample, s.pos) for s in wk.advance(10)]
        for _ in range(10):
            rg += [(s.t_sample, s.pos) for s in wg.step()]
        np.testing.assert_allclose(wk.s, wg.s, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(wk.U, wg.U, rtol=1e-9, atol=1e-9)
        assert wk.contact == wg.contact and wk.t_us == wg.t_us
    assert rk == rg and len(rk) > 20
    assert wg.contact                                   # it came back down


# ---- the control laws' kernels (one vehicle's step on floats) against their source
def _same(a, b):
    """Equal to 1e-12, NaN where NaN, nested tuples of floats."""
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        np.testing.assert_allclose(float(a), float(b), rtol=1e-12, atol=1e-12)


def _pairs(kernel, make_args, n=400, seed=21):
    rng = np.random.default_rng(seed)
    for _ in range(n):
        k, args = make_args(rng)
        _same(kernel(np.array(k), *args), kernel.py_func(tuple(k), *args))


@compiled
@pytest.mark.parametrize("code", [0, 1, 2])
def test_compiled_attitude_law_matches_its_source(code):
    from mavctl.control.attitude import _law3

    def args(rng):
        axes = [list(rng.uniform(0.01, 0.05, 1)) + list(rng.uniform(0.0, 1.0, 1)) + list(rng.uniform(1.0, 10.0, 3))
                + [0.2] for _ in range(3)]
        k = [x for a in axes for x in a] + [5 / 7, 0.01, float(rng.uniform(0.01, 1.0))]
        # errors across the terminal surface's zones (|e| < varsigma, inside (varsigma, 1), > 1), yaw wraps
        v = rng.uniform(-1.0, 1.0, 18) * np.repeat([rng.choice([0.005, 0.5, 2.0]), 3.0, 1.0, 1.0, 5.0, 0.5], 3)
        v[2] = rng.uniform(-7.0, 7.0)
        return k, tuple(float(x) for x in v)
    rng = np.random.default_rng(30 + code)
    for _ in range(400):
        k, a = args(rng)
        _same(_law3(code, np.array(k), *a), _law3.py_func(code, tuple(k), *a))


@compiled
def test_compiled_position_law_matches_its_source_with_its_limits():
    from mavctl.control.position import _law

    def args(rng):
        axes = [list(rng.uniform(0.5, 3.0, 2)) + [float(rng.uniform(0.0, 0.5)), g, float(rng.choice([0.3, math.inf]))]
                for g in (0.0, 0.0, 9.81)]
        k = [x for a in axes for x in a] + [float(rng.uniform(1.0, 3.0)), float(rng.choice([0.5, -1.0])),
                                            float(rng.uniform(0.3, 0.8)), float(rng.uniform(20.0, 60.0))]
        v = rng.uniform(-1.0, 1.0, 19) * np.append(np.repeat([2.0, 1.0, 2.0, 1.0, 3.0, 1.0], 3), 0.0)
        v[18] = rng.uniform(-math.pi, math.pi)
        if rng.random() < 0.2:
            v[14] = -30.0                         # U_z below its floor (or not > 0 with a negative floor)
        return k, tuple(float(x) for x in v)
    _pairs(_law, args)


@compiled
def test_compiled_allocation_matches_its_source_in_every_branch():
    from mavctl.control.mixer import Mixer, _allocate, _forward
    from mavctl.params import load
    m = Mixer(load("params/paper.toml").vehicle)
    k = list(m._consts())
    rng = np.random.default_rng(23)
    hover = m.forward(np.full(4, 0.5 * m.w2_max))
    for scale in (0.05, 0.5, 3.0, 30.0):          # feasible, yaw given up, roll/pitch too, clipped
        for _ in range(200):
            U = tuple(float(x) for x in hover * (1.0 + scale * rng.uniform(-1.0, 1.0, 4)))
            _same(_allocate(np.array(k), *U), _allocate.py_func(tuple(k), *U))
            _same(_forward(np.array(k), *U), _forward.py_func(tuple(k), *U))


@compiled
def test_compiled_filter_and_observers_match_their_source():
    from mavctl.control.filters import _zoh3
    from mavctl.control.observers import _dob3, _eq18, _ramp3
    _pairs(_zoh3, lambda r: (list(r.uniform(-1, 1, 18)), tuple(float(x) for x in r.uniform(-1, 1, 9)) + (0.01,)))
    _pairs(_dob3, lambda r: (list(r.uniform(0, 20, 3)), (0.01,) + tuple(float(x) for x in r.uniform(-1, 1, 12))))
    _pairs(_ramp3, lambda r: (list(r.uniform(0, 100, 9)), (0.01,) + tuple(float(x) for x in r.uniform(-1, 1, 15))))
    for comp in (False, True):
        for has_v in (False, True):
            _pairs(_eq18, lambda r: (list(r.uniform(0, 5, 18)), (0.01, comp, has_v)
                                     + tuple(float(x) for x in r.uniform(-1, 1, 34))), n=100)


@compiled
@pytest.mark.parametrize("dobs", [False, True])
def test_compiled_inner_loop_step_matches_its_source(dobs):
    """cascade._inner3 (eq. 7, the command filter and eq. 26-31 in one call),
    with yaw setpoints a turn or more away from the filter's yaw."""
    from mavctl.control.cascade import _inner3
    rng = np.random.default_rng(40 + dobs)
    for _ in range(300):
        axes = [[float(rng.uniform(0.01, 0.05)), float(rng.uniform(0.0, 1.0)), *rng.uniform(1.0, 10.0, 3), 0.2]
                for _ in range(3)]
        kl = [x for a in axes for x in a] + [7 / 9, 0.01, float(rng.uniform(0.01, 1.0))]
        kf, kd = list(rng.uniform(-1, 1, 18)), list(rng.uniform(0, 20, 3))
        v = rng.uniform(-1.0, 1.0, 24) * np.repeat([0.5, 3.0, 0.5, 0.5, 1.0, 1.0, 1.0, 0.5], 3)
        v[8] = rng.uniform(-8.0, 8.0)                 # the yaw setpoint, unwrapped next to r2
        args = (0.004, *(float(x) for x in v))
        _same(_inner3(2, np.array(kl), np.array(kf), np.array(kd), dobs, *args),
              _inner3.py_func(2, tuple(kl), tuple(kf), tuple(kd), dobs, *args))


def test_warm_up_compiles_every_kernel_a_vehicle_loads(tmp_path, monkeypatch):
    """`python -m mavctl.warm` (make runs it after installing) fills an empty
    kernel cache with everything a vehicle needs: starting one afterwards
    compiles nothing (its cache files stay as they were)."""
    import os
    import subprocess
    import sys

    from sim_bridge.peer import Peer
    cache = tmp_path / "cache"
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    out = subprocess.run([sys.executable, "-m", "mavctl.warm"], env=env, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0 and "kernels ready" in out.stdout, out.stderr
    if not jit.ENABLED:
        return
    files = lambda: {(f.name, f.stat().st_mtime_ns) for f in cache.rglob("*") if f.is_file()}   # noqa: E731
    before = files()
    assert any(name.endswith(".nbi") for name, _ in before), "no kernel was cached"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(cache))           # the vehicle's process inherits it
    peer = Peer()
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "5")
    peer.stop_vehicle()
    assert files() == before, sorted(files() - before)
