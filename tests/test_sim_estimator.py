"""Where the delay lives on a real PX4 (issue 11, part 6).

sim-bridge's px4 estimator mode (SIM_EST_MODE 1, `--estimator px4`,
`[sensors] estimator = "px4"`): LOCAL_POSITION_NED and ODOMETRY carry the
EKF's *current* estimate (mavctl.sim.sensors.PositionEstimate), GPS_RAW_INT
the raw fixes, EKF2_GPS_DELAY late and stamped when they arrived.  Judged
against the ground truth (DEBUG_FLOAT_ARRAY "GT") over real UDP in lockstep;
then `mavctl fly --position-source gps_raw` flies the paper's scenario on it
and reports the delay it compensated.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np
import pytest

from mavctl import frames
from mavctl.mavlink import codec
from mavctl.mavlink.simulator import free_udp_port
from mavctl.sim.sensors import GpsSample, PositionEstimate
from mavctl.telemetry import Telemetry
from sim_bridge import streams as S

ROOT = Path(__file__).resolve().parent.parent
M = S.mavlink
POS_ONLY = 8 | 16 | 32 | 64 | 128 | 256 | 2048


# ---------------------------------------------------------------- the pure estimate
def test_position_estimate_noise_wander_and_lag():
    def run(seed, **kw):
        e = PositionEstimate(np.random.default_rng(seed), **kw)
        return np.array([e.measure(k * 0.01, (1.0, 2.0, 3.0), (0.5, 0.0, 0.0)) for k in range(20000)])
    exact = run(1)
    assert np.all(exact == [1.0, 2.0, 3.0])                               # no noise: the truth of now
    white = run(1, noise=0.02) - [1.0, 2.0, 3.0]
    assert abs(white.std() - 0.02) < 0.001 and abs(white.mean()) < 0.001
    assert abs(np.corrcoef(white[:-1, 0], white[1:, 0])[0, 1]) < 0.05     # white
    wand = run(2, wander=0.1, tau_s=5.0) - [1.0, 2.0, 3.0]
    assert np.corrcoef(wand[:-1, 0], wand[1:, 0])[0, 1] > 0.99            # slow
    assert 0.05 < wand.std() < 0.15                                       # 200 s / 5 s: about 40 correlation times
    np.testing.assert_array_equal(run(2, wander=0.1, tau_s=5.0), run(2, wander=0.1, tau_s=5.0))   # seeded
    e = PositionEstimate(np.random.default_rng(0), lag_s=0.05)
    # p(t - lag) to second order: exact for a constant acceleration
    np.testing.assert_allclose(e.measure(1.0, (1.0, 0.0, 0.0), (2.0, 0.0, 0.0), (4.0, 0.0, 0.0)),
                               [1.0 - 0.05 * 2.0 + 0.5 * 0.05 ** 2 * 4.0, 0.0, 0.0])
    assert e.measure(1.0, (9.0, 9.0, 9.0), (0, 0, 0)) is e.measure(1.0, (9.0, 9.0, 9.0), (0, 0, 0))  # one per time


def test_the_estimates_z_wander_and_low_pass():
    """est_z_scale, est_z_tau_scale and est_smooth (PositionEstimate): z
    wanders more and slower, the low-pass keeps the wander's std and takes
    away its fast part; with their defaults the draws are the old ones."""
    def run(seed, n=60000, **kw):
        e = PositionEstimate(np.random.default_rng(seed), **kw)
        return np.array([e.measure(k / 30.0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)) for k in range(n)])
    old = PositionEstimate(np.random.default_rng(5), noise=0.01, wander=0.1, tau_s=5.0)
    new = PositionEstimate(np.random.default_rng(5), noise=0.01, wander=0.1, tau_s=5.0, z_scale=1.0,
                           tau_z_scale=1.0, smooth_s=0.0)
    for k in range(50):
        np.testing.assert_array_equal(old.measure(k * 0.1, (0, 0, 0), (0, 0, 0)), new.measure(k * 0.1, (0, 0, 0), (0, 0, 0)))
    e = run(3, wander=0.1, tau_s=2.0, z_scale=2.0, tau_z_scale=3.0)       # 2000 s: 1000 and 333 correlation times
    assert e[:, 0].std() == pytest.approx(0.1, rel=0.1) and e[:, 2].std() == pytest.approx(0.2, rel=0.15)
    ac = [np.corrcoef(e[:-30, k], e[30:, k])[0, 1] for k in (0, 2)]        # 1 s apart
    assert ac[0] == pytest.approx(math.exp(-1 / 2.0), abs=0.05) and ac[1] == pytest.approx(math.exp(-1 / 6.0), abs=0.05)
    sm = run(3, wander=0.1, tau_s=2.0, smooth_s=1.0)
    assert sm[:, 0].std() == pytest.approx(0.1, rel=0.1)                  # the std is the wander's
    d_plain, d_smooth = np.diff(e[:, 0]).std(), np.diff(sm[:, 0]).std()
    assert d_smooth < 0.2 * d_plain                                      # no jump per sample


def test_px4_sih_estimate_has_ekf2s_statistics():
    """params/px4_sih.toml's estimate, simulated in process (LOCAL_POSITION_NED's
    30 Hz, 40 flights of 40 s), has the statistics its comments give for the
    fitted model (RMS, std about the flight's mean, the 1/e time of the
    autocorrelation, the share of the variance below 0.1 Hz), and they are
    within 25 % of EKF2's own on the real PX4 (x and y against the mean of
    the two: one horizontal figure stands for both)."""
    from mavctl import params as mparams
    from mavctl.sim_to_real import simulated_estimate_stats
    v = mparams.load(str(ROOT / "params" / "px4_sih.toml")).values
    assert v["sensors.estimator"] == "px4"
    got = simulated_estimate_stats(*(v[f"sensors.{k}"] for k in ("est_pos_noise", "est_pos_wander", "est_wander_tau",
                                                                 "est_smooth", "est_z_scale", "est_z_tau_scale")),
                                   windows=40, seed=1)
    h = lambda v: float(np.mean(v[:2]))
    # the fitted model's figures (params/px4_sih.toml), within 20 %
    for name, v, want in (("RMS", got["rms"], (0.158, 0.295)), ("std", got["std"], (0.142, 0.240)),
                          ("1/e time", got["tau_s"], (3.4, 5.0)), ("below 0.1 Hz", got["split"][:, 0], (0.75, 0.87))):
        assert h(v) == pytest.approx(want[0], rel=0.2), (name, "horizontal")
        assert float(v[2]) == pytest.approx(want[1], rel=0.2), (name, "z")
    # EKF2's on the real PX4 (the 18 flights; x / y / z)
    ekf = {"rms": (0.159, 0.118, 0.252), "std": (0.149, 0.111, 0.240), "tau_s": (3.96, 3.00, 5.48)}
    for k, want in ekf.items():
        assert h(got[k]) == pytest.approx(np.mean(want[:2]), rel=0.25), (k, "horizontal")
        assert float(got[k][2]) == pytest.approx(want[2], rel=0.25), (k, "z")
    assert got["split"][:, 2].max() < 0.01                               # little above 1 Hz, as EKF2's


# ---------------------------------------------------------------- the client's decoders
def test_gps_raw_int_round_trip_and_the_sources():
    home = codec.Home(S.HOME_LAT_DEG, S.HOME_LON_DEG, 488.0, np.zeros(3))
    smp = GpsSample(2.0, 2.2, frames.flip((12.3, -4.5, -2.5)), (0, 0, 0), 0.2)   # paper frame: N, W, up
    m = S.gps_raw_int(smp, (0.0, 0.0, 0.0), (S.HOME_LAT_DEG, S.HOME_LON_DEG, 488.0), stamp_on_reception=True)
    assert m.time_usec == 2_200_000                                       # stamped on reception (PX4)
    s = codec.decode_gps_raw(m, home, 0.2)
    assert s.t_s == pytest.approx(2.0)                                    # stamp - EKF2_GPS_DELAY
    np.testing.assert_allclose(frames.flip(s.pos), (12.3, -4.5, -2.5), atol=0.012)   # 1e-7 deg is ~1 cm
    origin = (S.HOME_LAT_DEG, S.HOME_LON_DEG, 488.0)
    assert S.gps_raw_int(smp, (0.0, 0.0, 0.0), origin).time_usec == 2_000_000    # the paper mode: t_k

    def msg(m, src=(1, 1)):
        m.pack(M.MAVLink(None, srcSystem=src[0], srcComponent=src[1]))
        return m
    nan = math.nan
    for source, wanted in (("local", "LOCAL_POSITION_NED"), ("gps_raw", "GPS_RAW_INT"),
                           ("external", "VISION_POSITION_ESTIMATE")):
        tel = Telemetry(lambda: (1, 1), source, gps_delay_s=0.2)
        tel.handle(msg(M.MAVLink_home_position_message(int(S.HOME_LAT_DEG * 1e7), int(S.HOME_LON_DEG * 1e7),
                                                       488000, 0, 0, 0, (1, 0, 0, 0), 0, 0, 0, 0)))
        tel.handle(msg(M.MAVLink_local_position_ned_message(1000, 1, 2, -3, 0, 0, 0)))
        tel.handle(msg(M.MAVLink_local_position_ned_message(2100, 1, 2, -4, 0, 0, 0)))
        tel.handle(msg(m))
        tel.handle(msg(M.MAVLink_vision_position_estimate_message(1_500_000, 4, 5, -6, 0, 0, 0), (1, 197)))
        # the autopilot's ODOMETRY is the current velocity, never a late position; a mocap's is
        tel.handle(msg(M.MAVLink_odometry_message(1_600_000, 1, 1, 7, 8, -9, (1, 0, 0, 0), 0.5, 0, 0, 0, 0, 0,
                                                  [nan] * 21, [nan] * 21, 0, 0, 100)))
        tel.handle(msg(M.MAVLink_odometry_message(1_700_000, 1, 1, 7, 8, -9, (1, 0, 0, 0), nan, nan, nan, 0, 0, 0,
                                                  [nan] * 21, [nan] * 21, 0, 0, 100), (1, 197)))
        got = sorted(round(p.t_s, 3) for p in tel.pending)
        want = {"local": [1.0, 2.1], "gps_raw": [2.0], "external": [1.5, 1.7]}[source]
        assert got == want, (source, wanted, got)
        if source == "gps_raw":
            # north and east from the fix; the height the vehicle's own local z at the fix's time
            # (EKF2's height reference): 3 m at 1.0 s, 4 m at 2.1 s -> 3.909 m at 2.0 s
            p = tel.pending[0].pos
            np.testing.assert_allclose(p, (12.3, 4.5, 3 + 1.0 / 1.1), atol=0.012)
        assert tel.vel[0] == pytest.approx(0.5)                           # from the autopilot's ODOMETRY
    with pytest.raises(ValueError):
        Telemetry(lambda: None, "gps")


# ---------------------------------------------------------------- the px4 mode over UDP, lockstep
class LockstepClient:
    """A bare lockstep peer on the vehicle's API link: one position setpoint
    per ATTITUDE, and everything it hears kept by kind."""

    def __init__(self):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.settimeout(5.0)
        self.port = self.sock.getsockname()[1]
        self.mav = M.MAVLink(None, srcSystem=245, srcComponent=191)
        self.mav.robust_parsing = True
        self.peer = None
        self.seen: dict[str, list] = {}

    def recv(self):
        data, self.peer = self.sock.recvfrom(65536)
        out = self.mav.parse_buffer(data) or []
        for m in out:
            self.seen.setdefault(m.get_type(), []).append(m)
        return out

    def send(self, m):
        self.sock.sendto(m.pack(self.mav), self.peer)

    def until(self, pred, what, n=2000):
        for _ in range(n):
            for m in self.recv():
                if pred(m):
                    return m
        raise AssertionError(f"no {what}")


@pytest.mark.network
def test_px4_mode_local_position_is_current_and_gps_raw_int_late(tmp_path):
    """LOCAL_POSITION_NED (and ODOMETRY's position) at age ~0 against the
    ground truth, GPS_RAW_INT EKF2_GPS_DELAY (set to 200 ms) behind its
    stamp; the delay of each found as the shift of the truth that fits it
    best while the vehicle flies at about 1 m/s."""
    cl = LockstepClient()
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--params", "params/paper.toml", "--lockstep",
                             "--estimator", "px4", "--param", "EKF2_GPS_DELAY=200", "--param", "SIM_EST_P_NOISE=0.003",
                             "--param", "SIM_EST_P_WANDER=0.003", "--bind", "127.0.0.1:0", "--gcs-port", "off",
                             "--api-bind", "127.0.0.1:0", "--api-port", str(cl.port), "-q", "--ready-after", "0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        cl.until(lambda m: m.get_type() == "HEARTBEAT", "HEARTBEAT")
        cl.send(M.MAVLink_param_request_read_message(1, 1, b"EKF2_GPS_DELAY", -1))
        pv = cl.until(lambda m: m.get_type() == "PARAM_VALUE", "PARAM_VALUE")
        assert pv.param_id == "EKF2_GPS_DELAY" and pv.param_value == 200.0
        cl.send(M.MAVLink_command_long_message(1, 1, 511, 0, 31, -1, 0, 0, 0, 0, 0))    # less to read
        cl.send(M.MAVLink_command_long_message(1, 1, 511, 0, 105, -1, 0, 0, 0, 0, 0))

        def setpoint(n, e, d, t_ms):
            cl.send(M.MAVLink_set_position_target_local_ned_message(t_ms, 1, 1, 1, POS_ONLY, n, e, d,
                                                                     0, 0, 0, 0, 0, 0, 0, 0))
        t = 0.0
        k = 0
        while t < 14.0:
            target = (0.0, 0.0, -2.0) if t < 5.0 else (6.0, 3.0, -2.0)
            setpoint(*target, int(t * 1000))
            if k == 2:
                cl.send(M.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
            if k == 4:
                cl.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            att = cl.until(lambda m: m.get_type() == "ATTITUDE", "ATTITUDE")
            t = att.time_boot_ms * 1e-3
            k += 1
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert proc.returncode == 0 and "Traceback" not in err, err
    gt = np.array([[m.time_usec * 1e-6, *m.data[:6]] for m in cl.seen["DEBUG_FLOAT_ARRAY"]])
    moving = gt[:, 0] > 6.0

    def truth_at(ts):
        return np.stack([np.interp(ts, gt[:, 0], gt[:, 1 + i]) for i in range(3)], axis=1)

    def best_shift(ts, pos):
        """The age tau whose truth p(t - tau) fits the published positions best, and its rms."""
        sel = ts > 6.0
        taus = np.arange(-0.1, 0.4, 0.001)
        rms = [np.sqrt(np.mean(np.sum((pos[sel] - truth_at(ts[sel] - tau)) ** 2, axis=1))) for tau in taus]
        i = int(np.argmin(rms))
        return taus[i], rms[i], rms[int(np.argmin(np.abs(taus)))]
    speed = np.linalg.norm(gt[moving, 4:7], axis=1)
    lpn = np.array([[m.time_boot_ms * 1e-3, m.x, m.y, m.z] for m in cl.seen["LOCAL_POSITION_NED"]])
    od = np.array([[m.time_usec * 1e-6, m.x, m.y, m.z] for m in cl.seen["ODOMETRY"]])
    home = codec.Home(S.HOME_LAT_DEG, S.HOME_LON_DEG, 488.0, np.zeros(3))
    gps = np.array([[m.time_usec * 1e-6, *frames.geodetic_to_ned(m.lat * 1e-7, m.lon * 1e-7, m.alt * 1e-3,
                                                                   home.lat_deg, home.lon_deg, home.alt_m)]
                    for m in cl.seen["GPS_RAW_INT"]])
    tau_l, rms_l, _ = best_shift(lpn[:, 0], lpn[:, 1:])
    tau_o, rms_o, _ = best_shift(od[:, 0], od[:, 1:])
    tau_g, rms_g, rms_g0 = best_shift(gps[:, 0], gps[:, 1:])
    print(f"\npx4 estimator mode at {speed.mean():.2f} m/s (max {speed.max():.2f}): LOCAL_POSITION_NED {len(lpn)} "
          f"messages, age {tau_l * 1e3:.0f} ms (rms {rms_l:.4f} m); ODOMETRY age {tau_o * 1e3:.0f} ms; "
          f"GPS_RAW_INT {len(gps)} fixes, {tau_g * 1e3:.0f} ms behind its stamp (rms {rms_g:.4f} m; "
          f"{rms_g0:.3f} m if taken as current)")
    assert speed.mean() > 0.5
    assert abs(tau_l) <= 0.005 and rms_l < 0.02 and abs(tau_o) <= 0.005
    assert abs(tau_g - 0.200) <= 0.005 and rms_g < 0.02 and rms_g0 > 0.1
    # stamped with the time of now: at the ATTITUDE instants (LOCAL_POSITION_NED every 1/30 s)
    assert np.all(np.diff(lpn[:, 0]) > 0) and np.median(np.diff(lpn[:, 0])) == pytest.approx(1 / 30, abs=0.002)
    sig = [m.value for m in cl.seen["NAMED_VALUE_FLOAT"] if m.name == "GT_SIGMA"]
    assert sig and np.allclose(sig, 0.2)


# ---------------------------------------------------------------- mavctl fly on it
@pytest.mark.network
def test_fly_with_gps_raw_int_in_px4_mode_compensates_the_delay(tmp_path):
    from mavctl.mavlink import simulator
    out = tmp_path / "fly"
    with simulator.start(str(ROOT / "params/paper.toml"), seed=1, lockstep=True, extra=("--estimator", "px4")) as sim:
        r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", sim.connect, "--params",
                            str(ROOT / "params/paper.toml"), "--position-source", "gps_raw", "--duration", "15",
                            "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    print(r.stdout, r.stderr)
    assert r.returncode == 0, r.stderr
    info = json.loads((out / "flight.json").read_text())
    ps = info["position_source"]
    assert ps["source"] == "gps_raw" and ps["ekf2_gps_delay_ms"] == 110.0 and ps["samples"] > 300
    # sigma(t) in use: the 110 ms latency plus up to one fix period (1/30 s)
    assert 0.110 <= ps["sigma_s"]["mean"] <= 0.145 and ps["sigma_s"]["max"] <= 0.110 + 1 / 30 + 0.011
    assert ps["true_sigma_s"]["mean"] == pytest.approx(0.110, abs=1e-3)
    assert "position source: gps_raw" in r.stdout and "EKF2_GPS_DELAY 110 ms" in r.stdout
    assert "late positions from **gps_raw**" in (out / "report.md").read_text()
    doc = json.loads((out / "metrics.json").read_text())
    m = doc["controllers"]["c4"]["max_abs_error_settled"]
    # north and east from the late fixes, compensated; the height is the vehicle's own local z
    # (EKF2's height reference, not the fix's altitude), which in sim-bridge's px4 estimator mode
    # wanders by est_pos_wander (0.1 m, std) as EKF2's does
    assert doc["errors_against"] == "ground truth" and max(m["x"], m["y"]) < 0.03 and m["z"] < 0.3, m


def test_gps_raw_reads_its_delay_from_a_lockstep_vehicle_behind_a_link_with_latency(tmp_path):
    """Such a vehicle takes the PARAM request only as its time goes on: the
    client ticks it (the level, zero-thrust setpoint of its first tick)."""
    from mavctl.mavlink import simulator
    out = tmp_path / "fly"
    with simulator.start(str(ROOT / "params/paper.toml"), seed=1, lockstep=True,
                         extra=("--estimator", "px4", "--latency", "0.025")) as sim:
        r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", sim.connect, "--params",
                            str(ROOT / "params/paper.toml"), "--position-source", "gps_raw", "--duration", "3",
                            "--out", str(out)], cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    ps = json.loads((out / "flight.json").read_text())["position_source"]
    assert ps["ekf2_gps_delay_ms"] == 110.0 and ps["samples"] > 50


class SilentAutopilot:
    """HEARTBEATs from system 1 component 1 (PX4), nothing else: no PARAM table."""

    def __init__(self, port):
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.mav = M.MAVLink(None, srcSystem=1, srcComponent=1)
        self.port, self.stop = port, threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.wait(0.2):
            hb = M.MAVLink_heartbeat_message(2, 12, 1, S.Mode.AUTO_LOITER.custom_mode, 3, 3)
            self.sock.sendto(hb.pack(self.mav), ("127.0.0.1", self.port))

    def close(self):
        self.stop.set()
        self.thread.join(2)
        self.sock.close()


@pytest.mark.network
def test_position_source_errors_are_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--position-source", "gps"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--position-source" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    port = free_udp_port()
    ap = SilentAutopilot(port)
    try:
        r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", f"udpin:127.0.0.1:{port}",
                            "--position-source", "gps_raw", "--out", str(tmp_path / "o")], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
    finally:
        ap.close()
    print(r.stderr)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "no parameter EKF2_GPS_DELAY" in r.stderr


def test_the_velocity_bias_on_z_is_its_own_multiple_and_the_batch_draws_the_same():
    """sensors.vel_bias_z (VelocitySensor, BatchVelocitySensor): z's bias has
    bias_z times the std; at 1 the draws are the old ones; the batched
    sensor gives what the sensor gives, vehicle by vehicle."""
    from mavctl.batch import BatchVelocitySensor
    from mavctl.sim.sensors import VelocitySensor
    zero = np.zeros(3)
    old = VelocitySensor(np.random.default_rng(4), 0.01, 0.2, 3.0)
    one = VelocitySensor(np.random.default_rng(4), 0.01, 0.2, 3.0, 1.0)
    for k in range(100):
        np.testing.assert_array_equal(old.measure(k * 0.01, zero), one.measure(k * 0.01, zero))
    s = VelocitySensor(np.random.default_rng(5), 0.0, 0.2, 1.0, 0.5)
    b = np.array([s.measure(k * 0.05, zero) for k in range(40000)])      # 2000 s, 2000 correlation times
    assert b[:, 0].std() == pytest.approx(0.2, rel=0.1) and b[:, 2].std() == pytest.approx(0.1, rel=0.1)
    rngs = [np.random.default_rng(6), np.random.default_rng(7)]
    batch = BatchVelocitySensor(rngs, [0.01, 0.01], [0.2, 0.2], [3.0, 3.0], [0.5, 1.0])
    one = [VelocitySensor(np.random.default_rng(6), 0.01, 0.2, 3.0, 0.5),
           VelocitySensor(np.random.default_rng(7), 0.01, 0.2, 3.0, 1.0)]
    for k in range(50):
        got = batch.measure(k * 0.01, np.zeros((3, 2)))
        for v in range(2):
            np.testing.assert_allclose(got[:, v], one[v].measure(k * 0.01, zero), rtol=1e-12, atol=1e-15)
