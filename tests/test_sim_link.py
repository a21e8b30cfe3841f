"""sim-bridge over real UDP sockets on 127.0.0.1, driven in lockstep by a
pymavlink peer (sim_bridge.peer): each rule of issue 3, in simulated time."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from mavctl import params as mparams
from sim_bridge.peer import M, Peer

pytestmark = pytest.mark.network
ROOT = os.path.join(os.path.dirname(__file__), "..")
KEEP = ("ATTITUDE", "LOCAL_POSITION_NED", "GPS_RAW_INT", "NAMED_VALUE_FLOAT", "DEBUG_FLOAT_ARRAY",
        "HEARTBEAT", "STATUSTEXT", "COMMAND_ACK", "PARAM_VALUE")


@pytest.fixture
def peer():
    p = Peer(keep=KEEP)
    yield p
    p.close()


def lockstep(peer, *args):
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "5", *args, cwd=ROOT)
    return peer


def steps(peer, sp, n):
    for _ in range(n):
        att = peer.step(sp)
    return att


def heartbeat_after(peer, sp):
    """The first HEARTBEAT sent after now (lockstep: keep ticking until one comes)."""
    n = len(peer.log["HEARTBEAT"])
    while len(peer.log["HEARTBEAT"]) == n:
        peer.step(sp)
    return peer.log["HEARTBEAT"][-1]


def test_identity_and_px4_heartbeat(peer):
    lockstep(peer)
    hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
    assert (hb.get_srcSystem(), hb.get_srcComponent()) == (1, 1)
    assert (hb.type, hb.autopilot, hb.system_status) == (2, 12, 3)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert hb.custom_mode == 50593792                    # AUTO.LOITER
    assert hb.get_msgbuf()[0] == 0xFD                     # MAVLink 2 framing


def test_every_command_is_acked_to_its_sender(peer):
    lockstep(peer)
    for cmd, params in [(400, (1,)), (400, (0,)), (176, (1, 3, 0)), (176, (1, 6, 0)), (22, ()), (21, ()),
                        (512, (148,)), (511, (30, 20000)), (520, (1,)), (31000, ()), (512, (9999,))]:
        ack = peer.command(cmd, *params)
        assert (ack.target_system, ack.target_component) == (245, 191)
        assert (ack.get_srcSystem(), ack.get_srcComponent()) == (1, 1)
    assert peer.command(31000).result == 3                 # UNSUPPORTED
    assert peer.command(512, 9999).result == 3
    ack = peer.command(512, 148)
    assert ack.result == 0
    peer.recv_until(lambda m: m.get_type() == "AUTOPILOT_VERSION")
    # a command for another system is not ours: no ACK
    peer.send(M.MAVLink_command_long_message(7, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    ack = peer.command(400, 0)                             # the next ACK is for this one
    assert ack.command == 400 and ack.result == 0


def test_offboard_refused_without_stream_then_accepted_then_custom_modes(peer):
    lockstep(peer)
    sp = peer.attitude_target(thrust=0.0)
    ack = peer.command(176, 1, 6, 0)
    assert ack.result == 1                                 # TEMPORARILY_REJECTED
    peer.recv_until(lambda m: m.get_type() == "STATUSTEXT" and "Offboard" in m.text)
    steps(peer, sp, 100)                                   # 1 s of setpoints at 100 Hz
    assert peer.command(176, 1, 6, 0).result == 0
    assert heartbeat_after(peer, sp).custom_mode == 393216
    for (main, sub), value in [((4, 3), 50593792), ((3, 0), 3 << 16), ((4, 2), 33816576),
                               ((4, 6), 100925440), ((6, 0), 393216)]:
        assert peer.command(176, 1, main, sub).result == 0
        assert heartbeat_after(peer, sp).custom_mode == value


def position_tick(peer):
    """A SET_POSITION_TARGET_LOCAL_NED: a lockstep tick (docs/link.md) that
    this vehicle does not take as an offboard setpoint."""
    return M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0xFFF, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("action,custom", [(None, 3 << 16), (4, 100925440), (5, 50593792)])
def test_offboard_loss_after_com_of_loss_t_in_simulated_time(peer, action, custom):
    args = ["--param", "COM_OF_LOSS_T=0.3"] + ([] if action is None else ["--param", f"COM_OBL_RC_ACT={action}"])
    lockstep(peer, *args)
    sp = peer.attitude_target(thrust=0.55)
    peer.command(400, 1)
    steps(peer, sp, 100)
    assert peer.command(176, 1, 6, 0).result == 0
    t_last = steps(peer, sp, 50).time_boot_ms
    # setpoints for another component are ignored: not a setpoint, not a tick
    peer.send(peer.attitude_target(thrust=0.55, target=(1, 99)))
    tick = position_tick(peer)
    while not any("Failsafe" in m.text for m in peer.log["STATUSTEXT"]):
        att = peer.step(tick)
        assert att.time_boot_ms - t_last < 1000, "no failsafe"
    assert 0.3 <= (att.time_boot_ms - t_last) / 1000 <= 0.32
    hb = heartbeat_after(peer, tick)
    assert hb.custom_mode == custom and hb.system_status == 5      # CRITICAL while in failsafe
    assert hb.base_mode & 128                                      # still armed, in the air


def test_lockstep_falls_back_to_real_time_when_the_client_dies(peer):
    lockstep(peer, "--lockstep-timeout", "0.2")               # the later flag wins
    sp = peer.attitude_target(thrust=0.0)
    steps(peer, sp, 100)
    assert peer.command(176, 1, 6, 0).result == 0
    assert peer.command(400, 1).result == 0        # PX4's offboard-loss failsafe acts only while armed
    txt = peer.recv_until(lambda m: m.get_type() == "STATUSTEXT" and "Failsafe" in m.text, timeout=5)
    assert "offboard" in txt.text


def test_positions_carry_sample_time_and_arrive_sigma_later(peer):
    lockstep(peer)
    sp = peer.actuator(thrust=0.0)
    arrivals = []                       # (t_k, arrival time = time of the ATTITUDE before which it came)
    n_seen = 0
    for _ in range(300):
        att = peer.step(sp)
        for m in peer.log["LOCAL_POSITION_NED"][n_seen:]:
            arrivals.append((m.time_boot_ms, att.time_boot_ms))
        n_seen = len(peer.log["LOCAL_POSITION_NED"])
    sig = {m.time_boot_ms: m.value for m in peer.log["NAMED_VALUE_FLOAT"] if m.name == "GT_SIGMA"}
    assert len(arrivals) > 50
    ages = []
    for t_k, t_arr in arrivals:
        sigma = sig[t_k]
        assert 0.0 <= sigma <= 1.0
        # released at the first physics step >= t_k + sigma, so within the quantum that contains it
        assert t_k + sigma * 1000 <= t_arr + 1e-6 < t_k + sigma * 1000 + 10 + 1
        ages.append(t_arr - t_k)
    assert np.std(ages) > 100                              # the delay really varies (uniform in [0, 1] s)
    order = [t for t, _ in arrivals]
    assert order != sorted(order)                          # out of order, as eq. 16 allows
    gps_t = sorted(m.time_usec // 1000 for m in peer.log["GPS_RAW_INT"])
    assert gps_t == sorted(order)


def gt_track(peer, sp, n):
    out = []
    for _ in range(n):
        peer.step(sp)
    for m in peer.log["DEBUG_FLOAT_ARRAY"]:
        if m.name == "GT":
            out.append((m.time_usec, *m.data[:3]))                 # GT_POS, NED
    return out


def flight(seed, sp_fn):
    p = Peer(keep=KEEP)
    try:
        lockstep(p, "--seed", str(seed))
        p.command(400, 1)
        steps(p, sp_fn(p), 101)
        p.command(176, 1, 6, 0)
        track = gt_track(p, sp_fn(p), 300)
        sig = [(m.time_boot_ms, m.value) for m in p.log["NAMED_VALUE_FLOAT"]]
        return track, sig
    finally:
        p.close()


def test_lockstep_runs_with_the_same_seed_are_identical():
    def sp(p):
        return p.attitude_target(q=(0.995, 0.0998, 0.0, 0.0), thrust=0.56)
    a, sa = flight(3, sp)
    b, sb = flight(3, sp)
    c, sc = flight(4, sp)
    assert len(a) > 300 and a == b and sa == sb
    assert sa != sc                                        # another seed, other delays
    assert abs(a[-1][3]) > 0.05                            # it flew


def eq1(t, s, U, v, A, B):
    """Eq. 1 written out again, independently of sim_bridge.model."""
    I1, I2, I3 = v.inertia_kg_m2
    k1, k2, k3 = v.drag_rot
    k4, k5, k6 = v.drag_lin
    l, m, g = v.arm_m, v.mass_kg, v.gravity_m_s2
    U1, U2, U3, U4 = U
    phi, dphi, th, dth, psi, dpsi, x, dx, y, dy, z, dz = s
    d = [A * math.sin(t)] * 3 + [B * math.cos(t)] * 3
    return [dphi, U1 / I1 - k1 * l / I1 * dphi + d[0],
            dth, U2 / I2 - k2 * l / I2 * dth + d[1],
            dpsi, U3 / I3 - k3 * l / I3 * dpsi + d[2],
            dx, U4 / m * (math.cos(phi) * math.sin(th) * math.cos(psi) + math.sin(phi) * math.sin(psi)) - k4 / m * dx + d[3],
            dy, U4 / m * (math.cos(phi) * math.sin(th) * math.sin(psi) - math.sin(phi) * math.cos(psi)) - k5 / m * dy + d[4],
            dz, U4 / m * math.cos(phi) * math.cos(th) - g - k6 / m * dz + d[5]]


def test_open_loop_thrust_step_follows_eq1(peer):
    v = mparams.load(os.path.join(ROOT, "params/paper.toml")).vehicle
    lockstep(peer)
    idle = peer.actuator(thrust=0.0)
    peer.command(400, 1)
    steps(peer, idle, 100)
    assert peer.command(176, 1, 6, 0).result == 0
    t0 = steps(peer, idle, 1).time_boot_ms / 1000      # on the ground, at rest
    thrust = 0.62
    step_sp = peer.actuator(thrust=thrust)
    n0 = len(peer.log["DEBUG_FLOAT_ARRAY"])
    steps(peer, step_sp, 200)                              # 2 s
    gt = [m for m in peer.log["DEBUG_FLOAT_ARRAY"][n0:] if m.name == "GT"]
    U = (0.0, 0.0, 0.0, thrust * v.thrust_max_n)
    sol = solve_ivp(eq1, (t0, t0 + 2.0), [0.0] * 12, args=(U, v, 0.1, 0.1), rtol=1e-10, atol=1e-12,
                    dense_output=True)
    t = np.array([m.time_usec * 1e-6 for m in gt])
    z_sim = -np.array([m.data[2] for m in gt])             # GT_POS z, NED down -> paper z up
    z_ref = sol.sol(t)[10]
    assert z_sim[-1] > 1.0                                 # it climbed
    np.testing.assert_allclose(z_sim, z_ref, atol=1e-5)
    x_ref = sol.sol(t)[6]
    np.testing.assert_allclose([m.data[0] for m in gt], x_ref, atol=1e-5)


def test_timesync_and_params(peer):
    lockstep(peer)
    peer.send(M.MAVLink_timesync_message(0, 123456789))
    ts = peer.recv_until(lambda m: m.get_type() == "TIMESYNC" and m.ts1 == 123456789)
    assert ts.tc1 > 0
    peer.send(M.MAVLink_param_request_list_message(1, 1))
    pv = [peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE")]
    while len(pv) < pv[0].param_count:
        pv.append(peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE"))
    assert sorted(p.param_index for p in pv) == list(range(pv[0].param_count))
    names = {p.param_id for p in pv}
    assert {"COM_OF_LOSS_T", "COM_OBL_RC_ACT", "SIM_GPS_DLY_MAX", "SIM_DIST_ATT", "SIM_INNER_LOOP"} <= names
    peer.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 2.5, 9))
    pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T")
    assert pv.param_value == 2.5
    peer.send(M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 99.0, 9))   # out of range
    pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T")
    assert pv.param_value == 2.5
    assert any("COM_OF_LOSS_T" in m.text and "kept 2.5" in m.text for m in peer.log["STATUSTEXT"])
    peer.send(M.MAVLink_param_request_read_message(1, 1, b"SIM_DIST_POS", -1))
    pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "SIM_DIST_POS")
    assert pv.param_value == pytest.approx(0.1)


def test_bad_setpoint_gives_statustext_not_a_crash(peer):
    lockstep(peer)
    peer.send(peer.attitude_target(q=(0, 0, 0, 0), thrust=0.5))
    peer.recv_until(lambda m: m.get_type() == "STATUSTEXT" and "q" in m.text)
    assert peer.command(400, 1).result == 0                # still alive


def test_sigterm_ends_cleanly_with_a_summary(peer):
    lockstep(peer)
    steps(peer, peer.actuator(), 5)
    code, out, err = peer.stop_vehicle()
    assert code == 0
    assert out.startswith("sim-bridge: stopped at t = 0.0") and "5 ticks" in out
    assert "Traceback" not in err


@pytest.mark.parametrize("args,needle", [
    (["--speed", "0"], "must be positive"),
    (["--bind", "host:notaport"], "HOST:PORT"),
    (["--params", "/nonexistent.toml"], "no such parameter file"),
    (["--param", "COM_OF_LOSS_T=99"], "out of range"),
    (["--api-port", "banana"], "not a port"),
])
def test_bad_input_gives_one_line_and_status_2(args, needle):
    r = subprocess.run([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--api-port", "off", *args],
                       cwd=ROOT, capture_output=True, text=True, timeout=30)
    if "--api-port" in args:
        r = subprocess.run([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", *args],
                           cwd=ROOT, capture_output=True, text=True, timeout=30)
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1, r.stderr


def test_benchmark_script_completes():
    r = subprocess.run([sys.executable, "benchmarks/bench_lockstep.py", "--duration", "3", "--kind", "attitude"],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "3.00 s simulated" in r.stdout
