"""Flights over real UDP sockets against the simulator (sim_bridge) in lockstep.

One flight per configuration, shared by several assertions (module fixtures),
so the suite stays short: c4 on the paper's infinity with the random delay in
[0, 1] s, in attitude mode and in torque mode, and the same with the delay
observer off.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from mavctl.fly import SetpointKind
from mavctl.inprocess import COLUMNS
from mavctl.mavlink import simulator
from mavctl.mavlink_compare import fly_one
from mavctl import report

pytestmark = [pytest.mark.network, pytest.mark.slow]

PARAMS = "params/paper.toml"
ROOT = Path(__file__).resolve().parent.parent


def _flight(tmp_path_factory, name, setpoint, duration=60.0, delay_observer=True):
    out = tmp_path_factory.mktemp(name)
    flight, res = fly_one(str(ROOT / PARAMS), "c4", "infinity", duration, 1, out, setpoint=setpoint,
                          delay_observer=delay_observer)
    doc = report.build(out, figures=(name == "attitude"))
    return {"out": out, "flight": flight, "res": res, "doc": doc, "m": doc["controllers"]["c4"]}


@pytest.fixture(scope="module")
def attitude(tmp_path_factory):
    return _flight(tmp_path_factory, "attitude", SetpointKind.ATTITUDE)


@pytest.fixture(scope="module")
def torque(tmp_path_factory):
    return _flight(tmp_path_factory, "torque", SetpointKind.TORQUE)


@pytest.fixture(scope="module")
def no_observer(tmp_path_factory):
    return _flight(tmp_path_factory, "noobs", SetpointKind.ATTITUDE, duration=30.0, delay_observer=False)


@pytest.mark.parametrize("mode", ["attitude", "torque"])
def test_c4_tracks_the_infinity_within_2_cm_after_5_s(mode, request):
    f = request.getfixturevalue(mode)
    assert f["res"].ending.reason == "completed", f["res"].ending
    assert f["doc"]["errors_against"] == "ground truth"
    m = f["m"]["max_abs_error_settled"]
    print(f"{mode}: max |e| after 5 s: x {m['x']:.4f} y {m['y']:.4f} z {m['z']:.4f} m")
    assert max(m["x"], m["y"], m["z"]) < 0.02
    assert f["doc"]["duration_s"] == pytest.approx(60.0, abs=0.02)


def test_without_the_delay_observer_the_error_is_clearly_worse(attitude, no_observer):
    with_obs = max(attitude["m"]["max_abs_error_settled"][a] for a in "xyz")
    without = max(no_observer["m"]["max_abs_error_settled"][a] for a in "xyz")
    ratio = without / with_obs
    print(f"max position error after 5 s: {with_obs:.4f} m with the delay observer, "
          f"{without:.4f} m without: {ratio:.1f} times worse")
    assert ratio > 5.0, f"only {ratio:.1f} times worse ({without:.4f} vs {with_obs:.4f} m)"


@pytest.mark.parametrize("mode", ["attitude", "torque"])
def test_a_lockstep_flight_sends_exactly_one_setpoint_per_tick(mode, request):
    # (its wall time is a benchmark figure, benchmarks/bench_fly.py, not an assertion)
    res = request.getfixturevalue(mode)["res"]
    print(f"{mode}: trajectory {res.fly_wall_s:.1f} s wall, whole session {res.wall_s:.1f} s")
    # one kick at most: the first setpoint, which starts a vehicle waiting at t = 0 for its first tick
    assert res.loop["overruns"] == 0 and res.loop["kicks"] <= 1


def test_the_session_ran_in_order_and_ended_hold_land_disarm(attitude):
    e = attitude["res"].ending
    assert e.actions == ["asked for Hold", "asked for Land", "landed", "disarmed"]
    assert e.refused == []


def test_logs_hold_both_directions_and_the_controller_internals(attitude):
    out = attitude["out"]
    seen = {}
    mlog = mavutil.mavlink_connection(str(out / "flight.tlog"))
    while True:
        m = mlog.recv_match()
        if m is None:
            break
        seen.setdefault((m.get_type(), m.get_srcSystem()), 0)
        seen[(m.get_type(), m.get_srcSystem())] += 1
    assert seen[("SET_ATTITUDE_TARGET", 245)] > 6000 and seen[("ATTITUDE", 1)] > 6000
    assert ("HEARTBEAT", 245) in seen and ("COMMAND_ACK", 1) in seen and ("TIMESYNC", 1) in seen
    data = report.read_csv(out / "flight.csv")
    assert all(c in data for c in COLUMNS)
    fly = data["phase"] == 4
    import numpy as np
    for c in ("x", "sigma_true", "sigma_meas", "d4", "d4_hat", "S_x"):
        assert np.isfinite(data[c][fly]).mean() > 0.95, c
    # the age of the sample in use is never below the true delay it arrived with
    ok = fly & np.isfinite(data["sigma_true"]) & np.isfinite(data["sigma_meas"])
    assert np.all(data["sigma_meas"][ok] >= data["sigma_true"][ok] - 0.011)
    # the newest sample in use is mostly a short-delay one (samples come at 30 Hz, delays in [0, 1] s)
    assert 0.0 <= data["sigma_true"][ok].min() and 0.3 < data["sigma_true"][ok].max() <= 1.0
    for fig in ("positions.png", "delay.png", "disturbances.png", "paths.png"):
        assert (out / fig).stat().st_size > 10_000
    md = (out / "report.md").read_text()
    assert "ground truth" in md and "completed" in md
    doc = json.loads((out / "metrics.json").read_text())
    assert set(doc) >= {"trajectory", "duration_s", "seed", "settle_s", "controllers"}
    assert set(doc["controllers"]["c4"]) == {"iae", "ise", "max_abs_error", "max_abs_error_settled"}


def test_refused_offboard_from_the_simulator_ends_in_hold(tmp_path):
    flight, res = None, None
    # COM_OF_LOSS_T = 0: no setpoint is ever young enough, so OFFBOARD is refused
    with simulator.start(str(ROOT / PARAMS), seed=1, lockstep=True, extra=("--param", "COM_OF_LOSS_T=0")) as sim:
        from mavctl.fly import Flight, FlightConfig
        flight = Flight(FlightConfig(connect=sim.connect, params_path=str(ROOT / PARAMS), duration_s=5,
                                     prestream_s=0.0, out=str(tmp_path), report=False))
        res = flight.run()
    e = res.ending
    print(e)
    assert e.reason == "refused" and e.refused and e.refused[0]["command"] == "switch to OFFBOARD"
    assert e.refused[0]["result"] != "ACCEPTED" and e.refused[0]["reason"]
    assert "asked for Hold" in e.actions and e.final_mode.startswith("AUTO.LOITER")


def _fly_proc(connect, out, *extra):
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "mavctl", "fly", "--connect", connect, "--params",
                             str(ROOT / PARAMS), "--duration", "30", "--out", str(out), "--no-report", "-v",
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT, env=env)


def _wait_for(proc, text, timeout=30.0):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        line = proc.stderr.readline()
        if not line:
            break
        if text in line:
            return
    raise AssertionError(f"never saw {text!r}")


def _modes_in_tlog(path):
    modes = []
    mlog = mavutil.mavlink_connection(str(path))
    while True:
        m = mlog.recv_match(type="HEARTBEAT")
        if m is None:
            return modes
        if m.get_srcSystem() == 1:
            modes.append(m.custom_mode)


HOLD, LAND = 50593792, 100925440


def test_ctrl_c_during_the_flight_ends_in_hold_then_land(tmp_path):
    with simulator.start(str(ROOT / PARAMS), seed=1, lockstep=True) as sim:
        p = _fly_proc(sim.connect, tmp_path)
        _wait_for(p, "flying infinity")
        time.sleep(0.5)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    assert p.returncode == 1, err
    assert "flight ended: interrupted" in out and "SIGINT" in out
    assert "asked for Hold" in out and "asked for Land" in out
    modes = _modes_in_tlog(tmp_path / "flight.tlog")
    assert HOLD in modes and modes[-1] == LAND


def test_a_lost_link_ends_in_land_or_hold(tmp_path):
    with simulator.start(str(ROOT / PARAMS), seed=1, lockstep=True) as sim:
        p = _fly_proc(sim.connect, tmp_path, "--link-timeout", "1", "--silent-wait", "3")
        _wait_for(p, "flying infinity")
        time.sleep(0.3)
        sim.proc.send_signal(signal.SIGSTOP)             # the vehicle goes silent
        try:
            out, err = p.communicate(timeout=30)
        finally:
            sim.proc.send_signal(signal.SIGCONT)
        assert p.returncode == 1, err
        assert "flight ended: link lost" in out and "Land asked" in out and "gave up" in out
        # the vehicle, awake again, says what it did with our Land (or its own offboard-loss failsafe)
        watch = mavutil.mavlink_connection(f"udpin:127.0.0.1:{sim.port}", source_system=246)
        t_end = time.monotonic() + 5
        mode = None
        while time.monotonic() < t_end:
            m = watch.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 1:
                mode = m.custom_mode
                if mode in (HOLD, LAND):
                    break
        watch.close()
    assert mode in (HOLD, LAND), mode


def test_two_demos_side_by_side_each_fly_their_own_vehicle(tmp_path):
    """Two `mavctl demo` at once (lockstep, 15 s): each client listens on a
    port of its own, so each hears its own vehicle alone and completes.
    With one fixed port for both (14541, before), the kernel handed one
    client datagrams of both vehicles (the other's dropped as foreign), and
    in a parallel study 5 flights of 12 ended "link lost"."""
    def demo(seed, out):
        return subprocess.Popen([sys.executable, "-m", "mavctl", "demo", "--seed", str(seed), "--duration", "15",
                                 "--no-report", "--out", str(out)], cwd=ROOT, stdout=subprocess.PIPE,
                                stderr=subprocess.STDOUT, text=True)

    procs = [(demo(s, tmp_path / f"side{s}"), tmp_path / f"side{s}") for s in (2, 3)]
    for proc, out in procs:
        text = proc.communicate(timeout=120)[0]
        assert proc.returncode == 0 and "flight ended: completed" in text, text
        messages = json.loads((out / "flight.json").read_text())["messages"]
        assert messages["foreign_datagrams"] == 0 and messages["position_samples"] > 100, messages


def test_the_autopilot_flies_sim_bridge_from_position_setpoints(tmp_path):
    """--controller autopilot: position, velocity, acceleration and yaw in
    SET_POSITION_TARGET_LOCAL_NED, flown by sim-bridge's own position
    controller (as the real PX4's mc_pos_control flies them: tests/test_px4_fly.py)."""
    import numpy as np
    flight, res = fly_one(str(ROOT / "params" / "x500_sitl.toml"), "autopilot", "infinity", 15.0, 1, tmp_path,
                          setpoint=SetpointKind.ATTITUDE)
    assert res.ending.reason == "completed", res.ending
    assert 0.0 < flight.true_settled_max < 0.2
    data = report.read_csv(tmp_path / "flight.csv")
    fly = data["phase"] == 4
    assert np.isnan(data["phi_sp"][fly]).all()             # no attitude of ours: the vehicle's controller
    sent = [m for m in _tlog_types(tmp_path / "flight.tlog") if m == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(sent) > 1000


def _tlog_types(path):
    m = mavutil.mavlink_connection(str(path), dialect="common")
    while True:
        msg = m.recv_match()
        if msg is None:
            return
        yield msg.get_type()
