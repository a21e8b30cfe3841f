"""Bad links and killed processes, through the project's fault-injecting
relay (mavctl.relay) between `mavctl fly` and `sim-bridge`: what was tried,
what happened, and nothing lost or crashed.

Flights run in lockstep (the relay's wall-time faults then hit the datagrams
of a faster-than-real-time flight); the client resends its last setpoint
after 20 ms without an answer (--kick), so a lost datagram costs 20 ms."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavctl import report
from mavctl.mavlink.simulator import free_udp_port, start as start_sim
from mavctl.relay import Faults, Relay, RelayConfig

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "params" / "paper.toml")
TABLE: list = []


def _fly(connect, out, *extra, duration="15"):
    argv = [sys.executable, "-m", "mavctl", "fly", "--connect", connect, "--params", PAPER, "--duration", duration,
            "--out", str(out), "--no-report", "--kick", "0.02", "--silent-wait", "5", "-v", *extra]
    return subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


class Rig:
    """sim-bridge <-> relay <-> mavctl fly, each on its own port."""

    def __init__(self, tmp: Path, up: Faults = Faults(), down: Faults = Faults(), seed: int = 1, lockstep=True,
                 sim_extra=()):
        self.tmp = tmp
        a, b, v = free_udp_port(), free_udp_port(), free_udp_port()
        self.client_port = a
        self.sim_cm = start_sim(PAPER, port=b, seed=1, lockstep=lockstep,
                                extra=["--api-bind", f"127.0.0.1:{v}", *sim_extra], log_path=tmp / "sim.log")
        self.sim = self.sim_cm.__enter__()
        self.relay = Relay(RelayConfig(listen=("127.0.0.1", 0), vehicle=("127.0.0.1", v),
                                       vehicle_bind=("127.0.0.1", b), client=("127.0.0.1", a),
                                       up=up, down=down, seed=seed))
        self.relay.start()

    def close(self):
        stats = self.relay.stop()
        self.sim_cm.__exit__(None, None, None)
        return stats

    @property
    def connect(self):
        return f"udpin:127.0.0.1:{self.client_port}"


def _wait_line(p, needle, timeout=60.0):
    lines = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        line = p.stdout.readline()
        if not line:
            break
        lines.append(line)
        if needle in line:
            return lines
    raise AssertionError(f"never saw {needle!r}:\n{''.join(lines[-20:])}")


def _settled_error(out: Path) -> float:
    data = report.read_csv(out / "flight.csv")
    try:
        log = report.flight_log(data, "c4", "infinity", 1)
    except report.ReportError:                 # ended before the trajectory
        return float("nan")
    t = log["t"]
    m = t >= 5.0
    if not m.any():                            # ended before it settled
        return float("nan")
    return max(float(abs(log[a][m] - log[a + "_ref"][m]).max()) for a in "xyz")


@pytest.mark.parametrize("loss", [0.0, 0.05, 0.20])
def test_relay_flights_with_loss_reordering_and_jitter(tmp_path, loss):
    f = Faults(drop=loss, reorder=loss / 2, duplicate=loss / 4, delay_ms=1.0, jitter_ms=1.0)
    rig = Rig(tmp_path, up=f, down=f, seed=7)
    try:
        p = _fly(rig.connect, tmp_path / "fly")
        out, _ = p.communicate(timeout=180)
    finally:
        stats = rig.close()
    ended = re.search(r"flight ended: (.*)", out)
    err = _settled_error(tmp_path / "fly") if (tmp_path / "fly" / "flight.csv").exists() else float("nan")
    TABLE.append((f"loss {loss:.0%}, reorder {loss / 2:.0%}, dup {loss / 4:.0%}, jitter 1 ms",
                  ended.group(1)[:60] if ended else "no ending", f"{err:.4f} m",
                  f"up dropped {stats['up']['dropped']}, down dropped {stats['down']['dropped']}"))
    print(TABLE[-1])
    assert "Traceback" not in out
    assert ended is not None, out[-2000:]
    if loss <= 0.05:
        assert p.returncode == 0 and "completed" in ended.group(1)
        assert err < 0.05
    else:
        assert p.returncode in (0, 1)                       # no crash: completed, or ended safely and said why


def _cut_flight(tmp_path, cut_s):
    rig = Rig(tmp_path, seed=3)
    try:
        p = _fly(rig.connect, tmp_path / "fly", duration="20")
        _wait_line(p, "flying infinity")
        time.sleep(0.5)
        rig.relay.cut_now(cut_s)
        out, _ = p.communicate(timeout=180)
    finally:
        rig.close()
    return p.returncode, out


def test_a_short_cut_mid_flight_is_flown_through(tmp_path):
    code, out = _cut_flight(tmp_path, 0.3)
    TABLE.append(("cut 0.3 s mid-flight", re.search(r"flight ended: (.*)", out).group(1)[:60], "", ""))
    assert code == 0 and "flight ended: completed" in out, out[-2000:]


def test_a_2s_cut_mid_flight_the_vehicle_holds_then_the_client_lands_and_disarms_it(tmp_path):
    code, out = _cut_flight(tmp_path, 2.0)
    ended = re.search(r"flight ended: (.*)", out).group(1)
    TABLE.append(("cut 2 s mid-flight", ended[:60], "", ""))
    print(out[-1500:])
    assert code == 1
    # it says what happened: the gap, or the vehicle's failsafe when the heartbeat told first
    assert "link gap" in ended or ("vehicle left OFFBOARD" in ended and "failsafe" in ended)
    assert "landed" in ended and "disarmed" in ended                     # and brought the vehicle down
    # the vehicle, for its part, held after COM_OF_LOSS_T (its offboard-loss failsafe)
    assert "Failsafe activated: offboard lost" in (tmp_path / "sim.log").read_text()


def test_killing_the_client_leaves_the_vehicle_to_its_own_failsafe(tmp_path):
    rig = Rig(tmp_path)
    try:
        p = _fly(rig.connect, tmp_path / "fly", duration="60")
        _wait_line(p, "flying infinity")
        time.sleep(0.5)
        p.kill()
        p.wait(10)
        # watch the vehicle through the relay: it must leave OFFBOARD for Hold/Position/Land by itself
        from pymavlink import mavutil
        w = mavutil.mavlink_connection(f"udpin:127.0.0.1:{rig.client_port}", source_system=245)
        w.mav.heartbeat_send(6, 8, 0, 0, 0)
        modes, end = set(), time.monotonic() + 8.0
        while time.monotonic() < end:
            w.mav.heartbeat_send(6, 8, 0, 0, 0)
            m = w.recv_match(type="HEARTBEAT", blocking=True, timeout=0.5)
            if m is not None and m.get_srcSystem() == 1:
                modes.add(m.custom_mode)
                if m.custom_mode not in (393216,):                     # not OFFBOARD any more
                    break
        w.close()
    finally:
        rig.close()
    TABLE.append(("client killed mid-flight", f"vehicle modes seen: {sorted(modes)}", "", ""))
    assert any(mo != 393216 for mo in modes), modes
    # the logs the killed client left are readable
    info = json.loads((tmp_path / "fly" / "flight.json").read_text())
    assert info["ending"]["reason"] == "in flight (or killed)"
    assert report.read_csv(tmp_path / "fly" / "flight.csv")["t"].size > 10


def test_killing_the_vehicle_the_client_says_so_and_its_logs_are_readable(tmp_path):
    rig = Rig(tmp_path)
    try:
        p = _fly(rig.connect, tmp_path / "fly", duration="60")
        _wait_line(p, "flying infinity")
        time.sleep(0.5)
        rig.sim.proc.kill()
        out, _ = p.communicate(timeout=60)
    finally:
        rig.close()
    ended = re.search(r"flight ended: (.*)", out).group(1)
    TABLE.append(("vehicle killed mid-flight", ended[:60], f"exit {p.returncode}", ""))
    assert p.returncode == 1 and ("link lost" in ended or "stale telemetry" in ended)
    assert "Traceback" not in out
    r = subprocess.run([sys.executable, "-m", "mavctl", "report", str(tmp_path / "fly"), "--no-figures"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr


def test_zz_print_the_table():
    print("\n| tried | what happened | error | relay |\n|---|---|---|---|")
    for row in TABLE:
        print("| " + " | ".join(row) + " |")


def test_100k_random_and_mutated_datagrams_to_the_client_during_a_flight(tmp_path):
    """From another local port, at the client's own port, while it flies: the
    flight goes on, nothing it sends goes to the fuzzer, every datagram is counted."""
    import socket
    import threading

    import numpy as np
    from pymavlink.dialects.v20 import common as mav

    port = free_udp_port()
    rng = np.random.default_rng(11)
    enc = mav.MAVLink(None, srcSystem=1, srcComponent=1)
    valid = [enc.heartbeat_encode(2, 12, 129, 0, 4, 3).pack(enc),
             enc.attitude_encode(0, 1.0, 1.0, 1.0, 0, 0, 0).pack(enc),
             enc.heartbeat_encode(2, 12, 1, 50593792, 3, 3).pack(enc)]
    sent = {"n": 0, "got_back": 0}

    def fuzz(stop):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.setblocking(False)
        k = 0
        while not stop.is_set() and k < 100_000:
            kind = k % 3
            if kind == 0:
                data = rng.integers(0, 256, int(rng.integers(1, 300)), dtype=np.uint8).tobytes()
            else:
                b = bytearray(valid[k % len(valid)])
                if kind == 1:
                    b[int(rng.integers(0, len(b)))] ^= int(rng.integers(1, 256))
                data = bytes(b)                                 # a valid packet: the worst kind
            try:
                s.sendto(data, ("127.0.0.1", port))
                sent["n"] += 1
            except OSError:
                pass
            k += 1
            if k % 200 == 0:
                time.sleep(0.002)
                try:
                    while True:
                        s.recvfrom(65535)
                        sent["got_back"] += 1
                except OSError:
                    pass
        s.close()

    with start_sim(PAPER, port=port, seed=1, lockstep=True, log_path=tmp_path / "sim.log") as sim:
        p = _fly(sim.connect, tmp_path / "fly", duration="20")
        _wait_line(p, "armed; climbing")
        stop = threading.Event()
        th = threading.Thread(target=fuzz, args=(stop,), daemon=True)
        th.start()
        out, _ = p.communicate(timeout=240)
        stop.set()
        th.join(10)
    info = json.loads((tmp_path / "fly" / "flight.json").read_text())
    foreign = info["messages"]["foreign_datagrams"]
    TABLE.append((f"{sent['n']} fuzz datagrams at the client during a flight",
                  re.search(r"flight ended: (.*)", out).group(1)[:50],
                  f"counted foreign {foreign}", f"sent back to the fuzzer: {sent['got_back']}"))
    print(TABLE[-1])
    assert p.returncode == 0 and "flight ended: completed" in out, out[-1500:]
    assert sent["got_back"] == 0                                  # nothing of ours went to the fuzzer
    assert foreign > 0.5 * sent["n"]                              # counted (the rest: kernel drops, after the end)


def test_a_failed_retry_never_touches_the_last_flights_logs(tmp_path):
    out = tmp_path / "fly"
    out.mkdir()
    (out / "flight.tlog").write_bytes(b"x" * 4096)
    (out / "flight.csv").write_text("t\n0\n")
    r = subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", f"udp:{free_udp_port()}",
                        "--timeout", "0.5", "--out", str(out)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no HEARTBEAT" in r.stderr
    assert (out / "flight.tlog").read_bytes() == b"x" * 4096 and (out / "flight.csv").read_text() == "t\n0\n"
    assert not (tmp_path / "fly.2").exists()                 # nothing opened before the link was up


def test_a_second_ctrl_c_lands_at_once_and_the_logs_are_written(tmp_path):
    rig = Rig(tmp_path)
    try:
        p = _fly(rig.connect, tmp_path / "fly", duration="60")
        _wait_line(p, "flying infinity")
        p.send_signal(signal.SIGINT)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=120)
    finally:
        rig.close()
    ended = re.search(r"flight ended: (.*)", out).group(1)
    TABLE.append(("two Ctrl-C mid-flight", ended[:60], f"exit {p.returncode}", ""))
    assert p.returncode == 1 and ended.startswith("interrupted")
    # not abandoned in Hold (the landed project's finding): Land, at once if the
    # second signal came before the Hold's second was over, and down to disarmed
    assert "asked for Land" in ended and "landed" in ended and "disarmed" in ended
    assert "second signal" in ended or ended.index("Hold") < ended.index("Land")
    info = json.loads((tmp_path / "fly" / "flight.json").read_text())
    assert info["ending"]["reason"] == "interrupted"


def test_an_operator_taking_over_is_left_in_control(tmp_path):
    """A mode change the client did not ask for, with no failsafe behind it:
    the client says so and stops commanding (it does not fight the pilot)."""
    from pymavlink import mavutil
    g_bind, g_port = free_udp_port(), free_udp_port()
    rig = Rig(tmp_path, sim_extra=["--bind", f"127.0.0.1:{g_bind}", "--gcs-port", str(g_port)])
    try:
        p = _fly(rig.connect, tmp_path / "fly", duration="60")
        _wait_line(p, "flying infinity")
        gcs = mavutil.mavlink_connection(f"udpout:127.0.0.1:{g_bind}", source_system=255, source_component=190)
        for _ in range(5):                               # POSCTL, as a pilot's switch would ask
            gcs.mav.command_long_send(1, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0)
            time.sleep(0.05)
        out, _ = p.communicate(timeout=120)
        gcs.close()
    finally:
        rig.close()
    ended = re.search(r"flight ended: (.*)", out).group(1)
    TABLE.append(("operator switches to Position mid-flight", ended[:60], f"exit {p.returncode}", ""))
    assert p.returncode == 1 and ended.startswith("operator took over") and "POSCTL" in ended
    assert "Land" not in ended.split(";", 1)[1]                   # and it did not command Land
