"""The fault-injecting UDP relay (mavctl/relay.py): real UDP sockets on 127.0.0.1.

The in-process relay binds port 0 (no race) and tells its ports; the command
line tests take theirs from free_udp_port.  Every test paces its sender on
the relay's own `received` counter, so no datagram is lost in a socket buffer.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavctl.mavlink.simulator import free_udp_port
from mavctl.relay import (COUNTERS, DOWN, UP, Faults, Pipeline, Relay, RelayConfig, RelayConfigError,
                          build_parser, config_from_args, generators)

pytestmark = pytest.mark.network
ROOT = Path(__file__).resolve().parents[1]
LOCAL = "127.0.0.1"


# --------------------------------------------------------------------------- helpers

def udp(timeout: float = 1.0) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
    s.bind((LOCAL, 0))
    s.settimeout(timeout)
    return s


def recv_all(sock: socket.socket, quiet_s: float = 0.15, limit_s: float = 5.0, with_time=False) -> list:
    """Everything that arrives until nothing has for quiet_s."""
    out, end = [], time.monotonic() + limit_s
    sock.settimeout(quiet_s)
    while time.monotonic() < end:
        try:
            data, addr = sock.recvfrom(65536)
        except socket.timeout:
            break
        out.append((data, addr, time.monotonic()) if with_time else data)
    return out


def wait_for(pred, timeout: float = 5.0) -> None:
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError("timed out")
        time.sleep(0.0005)


def make_relay(vehicle: socket.socket, up: Faults | None = None, down: Faults | None = None, both=None,
               **kw) -> Relay:
    up = up or both or Faults()
    down = down or both or Faults()
    return Relay(RelayConfig(listen=(LOCAL, 0), vehicle=vehicle.getsockname(), up=up, down=down, **kw))


def send_paced(relay: Relay, sock: socket.socket, payloads, direction=UP, to=None, batch: int = 100):
    """Send in batches, each once the relay has read the previous one."""
    to = to or relay.listen_address
    base = relay.stats[direction]["received"]
    for i in range(0, len(payloads), batch):
        for p in payloads[i:i + batch]:
            sock.sendto(p, to)
        n = base + min(len(payloads), i + batch)
        wait_for(lambda: relay.stats[direction]["received"] >= n)


def numbered(n: int, size: int = 16) -> list:
    return [i.to_bytes(4, "big") + bytes(size - 4) for i in range(n)]


def index(d: bytes) -> int:
    return int.from_bytes(d[:4], "big")


def balanced(stats: dict) -> None:
    for d in (UP, DOWN):
        c = stats[d]
        assert c["received"] + c["duplicated"] == (c["forwarded"] + c["dropped"] + c["cut"] + c["unroutable"]
                                                  + c["send_errors"] + c["pending"]), c


# --------------------------------------------------------------------------- pass-through

def test_pass_through_both_directions_and_reply_to_last_client():
    vehicle, client, client2 = udp(), udp(), udp()
    rng = np.random.default_rng(0)
    payloads = [bytes(rng.integers(0, 256, int(n), dtype=np.uint8)) for n in rng.integers(1, 1400, 50)]
    payloads.append(b"")                                   # an empty datagram is a datagram
    with make_relay(vehicle) as relay:
        send_paced(relay, client, payloads)
        got = recv_all(vehicle, with_time=True)
        assert [g[0] for g in got] == payloads            # identical bytes, same order
        relay_side = got[0][1]
        assert relay_side[1] == relay.vehicle_side_address[1]
        for p in payloads:                                 # the vehicle answers the relay's address
            vehicle.sendto(p[::-1], relay_side)
        back = recv_all(client, with_time=True)
        assert [b[0] for b in back] == [p[::-1] for p in payloads]
        assert all(b[1] == relay.listen_address for b in back)
        client2.sendto(b"I am the client now", relay.listen_address)
        assert vehicle.recvfrom(100)[0] == b"I am the client now"
        vehicle.sendto(b"to the new client", relay_side)
        assert client2.recvfrom(100)[0] == b"to the new client"
        assert recv_all(client, quiet_s=0.05) == []
    s = relay.stats
    assert s[UP]["received"] == s[UP]["forwarded"] == len(payloads) + 1
    assert s[DOWN]["received"] == s[DOWN]["forwarded"] == len(payloads) + 1
    assert all(s[d][k] == 0 for d in (UP, DOWN) for k in COUNTERS if k not in ("received", "forwarded"))
    balanced(s)


def test_down_before_any_client_goes_to_client_option_or_is_unroutable():
    vehicle, client = udp(), udp()
    with make_relay(vehicle) as relay:                       # nobody has talked: nowhere to send
        vehicle.sendto(b"hello?", relay.vehicle_side_address)
        wait_for(lambda: relay.stats[DOWN]["unroutable"] == 1)
    with make_relay(vehicle, client=client.getsockname()) as relay:
        vehicle.sendto(b"hello", relay.vehicle_side_address)
        data, addr = client.recvfrom(100)
        assert data == b"hello" and addr == relay.listen_address


# --------------------------------------------------------------------------- drop

@pytest.mark.parametrize("p", [0.0, 1.0])
def test_drop_none_and_all(p):
    vehicle, client = udp(), udp()
    with make_relay(vehicle, both=Faults(drop=p), seed=1) as relay:
        send_paced(relay, client, numbered(200))
        got = recv_all(vehicle, quiet_s=0.1)
    assert len(got) == (200 if p == 0 else 0)
    assert relay.stats[UP]["dropped"] == (0 if p == 0 else 200)
    balanced(relay.stats)


def _dropped_indices(seed: int, n: int = 2000) -> tuple[set, dict]:
    vehicle, client = udp(), udp()
    with make_relay(vehicle, up=Faults(drop=0.2), seed=seed) as relay:
        send_paced(relay, client, numbered(n))
        got = recv_all(vehicle, quiet_s=0.1)
    return set(range(n)) - {index(g) for g in got}, relay.stats


def test_drop_20_percent_is_binomial_and_reproducible():
    n = 2000
    lost, s1 = _dropped_indices(seed=11)
    sd = (n * 0.2 * 0.8) ** 0.5                               # 17.9
    assert abs(len(lost) - 0.2 * n) < 5 * sd, len(lost)
    assert s1[UP]["dropped"] == len(lost) and s1[UP]["forwarded"] == n - len(lost)
    lost_again, s2 = _dropped_indices(seed=11)
    assert lost_again == lost                                 # the same datagrams, not only as many
    assert s2[UP] == s1[UP]
    lost_other, _ = _dropped_indices(seed=12)
    assert lost_other != lost
    balanced(s1)


# --------------------------------------------------------------------------- duplicate, reorder, corrupt

def test_duplicate():
    vehicle, client = udp(), udp()
    with make_relay(vehicle, up=Faults(duplicate=1.0)) as relay:
        send_paced(relay, client, numbered(100))
        got = recv_all(vehicle)
    assert [index(g) for g in got] == [i for i in range(100) for _ in (0, 1)]
    assert relay.stats[UP]["duplicated"] == 100 and relay.stats[UP]["forwarded"] == 200

    with make_relay(vehicle, up=Faults(duplicate=0.3), seed=5) as relay:
        send_paced(relay, client, numbered(1000))
        got = recv_all(vehicle)
    extra = len(got) - 1000
    assert extra == relay.stats[UP]["duplicated"] and abs(extra - 300) < 5 * (1000 * 0.3 * 0.7) ** 0.5
    balanced(relay.stats)


def test_reorder_swaps_with_the_next_datagram():
    vehicle, client = udp(), udp()
    with make_relay(vehicle, up=Faults(reorder=1.0)) as relay:
        send_paced(relay, client, numbered(20))
        got = recv_all(vehicle)
    assert [index(g) for g in got] == [i ^ 1 for i in range(20)]       # 1 0 3 2 5 4 ...
    assert relay.stats[UP]["reordered"] == 10

    with make_relay(vehicle, up=Faults(reorder=0.3, reorder_hold_ms=50), seed=2) as relay:
        send_paced(relay, client, numbered(500))
        got = [index(g) for g in recv_all(vehicle)]
    assert sorted(got) == list(range(500)) and got != list(range(500))
    inversions = sum(1 for a, b in zip(got, got[1:]) if b < a)       # each held one: one adjacent swap
    n = relay.stats[UP]["reordered"]
    assert n > 50 and inversions in (n, n - 1)          # (the last one may have gone out after its hold)
    assert all(abs(g - i) <= 1 for i, g in enumerate(got))


def test_reordered_datagram_is_released_after_the_hold_time_if_nothing_follows():
    vehicle, client = udp(), udp()
    with make_relay(vehicle, up=Faults(reorder=1.0, reorder_hold_ms=100)) as relay:
        t0 = time.monotonic()
        client.sendto(b"alone", relay.listen_address)
        assert vehicle.recvfrom(100)[0] == b"alone"
        assert 0.08 < time.monotonic() - t0 < 0.3


def test_corruption_changes_1_to_3_bytes_and_keeps_the_length():
    vehicle, client = udp(), udp()
    rng = np.random.default_rng(3)
    payloads = [bytes(rng.integers(0, 256, int(n), dtype=np.uint8)) for n in rng.integers(1, 300, 300)]
    with make_relay(vehicle, up=Faults(corrupt=1.0), seed=4) as relay:
        send_paced(relay, client, payloads)
        got = recv_all(vehicle)
    assert len(got) == len(payloads) and relay.stats[UP]["corrupted"] == len(payloads)
    changed = []
    for p, g in zip(payloads, got):
        assert len(g) == len(p)
        diff = sum(a != b for a, b in zip(p, g))
        assert 1 <= diff <= min(3, len(p))
        changed.append(diff)
    assert set(changed) == {1, 2, 3}


# --------------------------------------------------------------------------- delay and jitter

def test_delay_50_ms():
    vehicle, client = udp(), udp()
    with make_relay(vehicle, up=Faults(delay_ms=50)) as relay:
        lat = []
        for i in range(10):
            t0 = time.monotonic()
            client.sendto(b"%d" % i, relay.listen_address)
            vehicle.recvfrom(100)
            lat.append(time.monotonic() - t0)
    assert all(0.035 < x < 0.065 for x in lat), lat
    assert abs(float(np.median(lat)) - 0.050) < 0.010


@pytest.mark.parametrize("overtake", [False, True])
def test_jitter_keeps_order_unless_overtaking_is_allowed(overtake):
    vehicle, client = udp(), udp()
    f = Faults(delay_ms=20, jitter_ms=20, allow_overtake=overtake)
    with make_relay(vehicle, up=f, seed=9) as relay:
        for p in numbered(200):
            client.sendto(p, relay.listen_address)
            time.sleep(0.0005)
        got = [index(g) for g in recv_all(vehicle)]
    assert sorted(got) == list(range(200))
    assert (got == list(range(200))) is (not overtake)


@pytest.mark.parametrize("dist", ["uniform", "gaussian"])
def test_pipeline_delays_are_never_negative_and_in_order(dist):
    rngs, _ = generators(1)
    pipe = Pipeline(Faults(delay_ms=5, jitter_ms=50, jitter_dist=dist), rngs[UP])
    rel = [pipe.on_datagram(i * 1e-3, b"x")[0][0] for i in range(5000)]
    assert all(r >= i * 1e-3 for i, r in enumerate(rel))
    assert rel == sorted(rel)
    free = Pipeline(Faults(delay_ms=5, jitter_ms=50, jitter_dist=dist, allow_overtake=True), generators(1)[0][UP])
    d = np.array([free.on_datagram(i * 1e-3, b"x")[0][0] - i * 1e-3 for i in range(5000)])
    assert d.min() >= 0 and (d == 0).mean() > 0.2            # clamped at 0, not folded
    assert abs(np.median(d) - 0.005) < 0.004


def test_pipeline_draws_the_same_for_every_datagram():
    """The fault pattern depends on the seed and the datagram's index only."""
    a = Pipeline(Faults(drop=0.2, corrupt=0.1), generators(3)[0][DOWN])
    b = Pipeline(Faults(drop=0.2, corrupt=0.1), generators(3)[0][DOWN])
    fa = [bool(a.on_datagram(0.0, b"abc" * 10)) for _ in range(500)]          # corrupted ones draw positions
    fb = [bool(b.on_datagram(0.0, b"", in_cut=(i % 7 == 0))) for i in range(500)]   # some cut, none corruptible
    assert [fa[i] for i in range(500) if i % 7] == [fb[i] for i in range(500) if i % 7]
    assert 50 < fa.count(False) < 150


# --------------------------------------------------------------------------- cut windows

def _drain(sock: socket.socket, into: set) -> None:
    while True:
        try:
            into.add(index(sock.recv(100)))
        except BlockingIOError:
            return


@pytest.mark.parametrize("which", ["both", "down"])
def test_cut_window_blocks_then_resumes(which):
    vehicle, client = udp(), udp()
    f = Faults(cuts=((0.3, 0.4),))
    relay = make_relay(vehicle, up=f if which == "both" else Faults(), down=f).start()
    t0 = relay.started_at
    to_vehicle = (LOCAL, relay.vehicle_side_address[1])
    vehicle.setblocking(False)
    client.setblocking(False)
    sent, up_seen, down_seen = {}, set(), set()
    while (t := time.monotonic() - t0) < 1.0:      # both sides send a numbered datagram every 10 ms
        i = len(sent)
        sent[i] = t
        client.sendto(i.to_bytes(4, "big"), relay.listen_address)
        vehicle.sendto(i.to_bytes(4, "big"), to_vehicle)
        time.sleep(0.01)
        _drain(vehicle, up_seen)
        _drain(client, down_seen)
    time.sleep(0.1)
    _drain(vehicle, up_seen)
    _drain(client, down_seen)
    relay.stop()

    # a datagram reaches the relay a little after it was sent (more on a busy machine), never before
    inside = {i for i, t in sent.items() if 0.3 < t < 0.6}
    outside = {i for i, t in sent.items() if t < 0.2 or t > 0.7}
    assert len(inside) > 20 and len(outside) > 40
    assert outside <= down_seen and not inside & down_seen
    assert outside <= up_seen
    if which == "both":
        assert not inside & up_seen
    else:
        assert set(sent) == up_seen
    s = relay.stats
    assert s[DOWN]["cut"] >= len(inside) and (s[UP]["cut"] >= len(inside)) is (which == "both")
    assert s[DOWN]["unroutable"] == 0
    balanced(s)


# --------------------------------------------------------------------------- command line

def _cli(*args) -> list:
    return [sys.executable, "-m", "mavctl.relay", *args]


BAD = [
    (["--drop", "1.5"], "--drop"),
    (["--up-duplicate", "-0.1"], "--up-duplicate"),
    (["--down-reorder", "nan"], "--down-reorder"),
    (["--corrupt", "inf"], "--corrupt"),
    (["--delay", "-5"], "--delay"),
    (["--jitter", "nan"], "--jitter"),
    (["--jitter-dist", "cauchy"], "--jitter-dist"),
    (["--cut", "3"], "--cut"),
    (["--up-cut", "1:0"], "--up-cut"),
    (["--down-cut", "-1:2"], "--down-cut"),
    (["--seed", "x"], "--seed"),
    (["--bogus"], "--bogus"),
    (["--listen", "nothing"], "--listen"),
    (["--vehicle", "127.0.0.1:0"], "--vehicle"),
]


def test_bad_arguments_give_one_line_and_status_2():
    base = ["--listen", "127.0.0.1:0", "--vehicle", "127.0.0.1:9"]
    procs = []
    for extra, opt in BAD:
        args = list(base)
        for o in ("--listen", "--vehicle"):
            if o in extra:                        # the bad value replaces the good one
                k = args.index(o)
                del args[k:k + 2]
        procs.append((extra, opt, subprocess.Popen(_cli(*args, *extra), cwd=ROOT, stdout=subprocess.PIPE,
                                                   stderr=subprocess.PIPE, text=True)))
    procs.append((["(no --vehicle)"], "--vehicle",
                  subprocess.Popen(_cli("--listen", "127.0.0.1:0"), cwd=ROOT, stdout=subprocess.PIPE,
                                   stderr=subprocess.PIPE, text=True)))
    for extra, opt, p in procs:
        out, err = p.communicate(timeout=20)
        assert p.returncode == 2, (extra, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and opt in lines[0] and "Traceback" not in err, (extra, err)
        assert lines[0].startswith("mavctl relay: error: ") and out == ""


def test_unresolvable_host_and_duration_in_process(monkeypatch, capsys):
    from mavctl import relay as R

    assert R.main(["--listen", "127.0.0.1:0", "--vehicle", "127.0.0.1:9", "--duration", "0.2", "-q"]) == 0
    out, err = capsys.readouterr()
    assert err == "" and json.loads(out)["up"]["received"] == 0

    real = socket.getaddrinfo

    def no_dns(host, *a, **kw):                # no resolver needed: only numeric addresses resolve
        if host == "drone.example":
            raise socket.gaierror(socket.EAI_NONAME, "Name or service not known")
        return real(host, *a, **kw)
    monkeypatch.setattr(R.socket, "getaddrinfo", no_dns)
    assert R.main(["--listen", "127.0.0.1:0", "--vehicle", "drone.example:14580"]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "--vehicle" in err and "drone.example" in err


def test_per_direction_options_override_the_plain_ones():
    args = build_parser().parse_args(["--listen", "127.0.0.1:0", "--vehicle", "127.0.0.1:9", "--up-drop", "0.5",
                                      "--drop", "0.1", "--delay", "20", "--down-delay", "5", "--cut", "1:2",
                                      "--down-cut", "5:1", "--allow-overtake", "--jitter-dist", "gaussian"])
    cfg = config_from_args(args)
    assert (cfg.up.drop, cfg.down.drop, cfg.up.delay_ms, cfg.down.delay_ms) == (0.5, 0.1, 20.0, 5.0)
    assert cfg.up.cuts == ((1.0, 2.0),) and cfg.down.cuts == ((1.0, 2.0), (5.0, 1.0))
    assert cfg.up.allow_overtake and cfg.down.allow_overtake and cfg.down.jitter_dist == "gaussian"
    with pytest.raises(RelayConfigError, match="drop"):
        Faults(drop=2)
    with pytest.raises(RelayConfigError, match="delay"):
        Faults(delay_ms=float("inf"))


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_cli_runs_and_ends_cleanly_on_a_signal(tmp_path, sig):
    vehicle, client = udp(), udp()
    port = free_udp_port()
    stats = tmp_path / "stats.json"
    p = subprocess.Popen(_cli("--listen", f"127.0.0.1:{port}", "--vehicle", "%s:%d" % vehicle.getsockname(),
                              "--seed", "3", "--stats", str(stats), "--down-delay", "10"),
                         cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        vehicle.settimeout(0.05)
        end = time.monotonic() + 10
        while True:                               # until the relay is up
            client.sendto(b"ping", ("127.0.0.1", port))
            try:
                data, relay_side = vehicle.recvfrom(100)
                break
            except socket.timeout:
                assert time.monotonic() < end and p.poll() is None, p.stderr.read() if p.poll() else ""
        for i in range(20):
            vehicle.sendto(b"pong%d" % i, relay_side)
        got = recv_all(client)
        assert got == [b"pong%d" % i for i in range(20)]
        wait_for(lambda: stats.exists())
        p.send_signal(sig)
        out, err = p.communicate(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    lines = out.strip().splitlines()
    assert len(lines) == 1
    doc = json.loads(lines[0])
    assert doc["seed"] == 3
    assert set(doc[UP]) >= set(COUNTERS) | {"pending"}
    assert doc[DOWN]["received"] == doc[DOWN]["forwarded"] == 20
    assert doc[UP]["forwarded"] == doc[UP]["received"] >= 1
    assert json.loads(stats.read_text()) == doc
    assert "Traceback" not in err


# --------------------------------------------------------------------------- real MAVLink

def test_pymavlink_heartbeats_end_to_end():
    os.environ.setdefault("MAVLINK20", "1")
    from pymavlink import mavutil
    from pymavlink.dialects.v20 import common as mav

    veh = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1, dialect="common")
    vport = veh.port.getsockname()[1]
    faults = Faults(delay_ms=5, jitter_ms=3, duplicate=0.3)
    relay = Relay(RelayConfig(listen=(LOCAL, 0), vehicle=(LOCAL, vport), up=faults, down=faults, seed=1)).start()
    cli = mavutil.mavlink_connection("udpout:%s:%d" % relay.listen_address, source_system=245,
                                     source_component=191, dialect="common")
    try:
        hb_v = hb_c = None
        end = time.monotonic() + 5
        while (hb_v is None or hb_c is None) and time.monotonic() < end:
            cli.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            m = veh.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if m is not None:
                hb_v = m
                veh.mav.heartbeat_send(mav.MAV_TYPE_QUADROTOR, mav.MAV_AUTOPILOT_PX4,
                                       mav.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 0, mav.MAV_STATE_STANDBY)
            m = cli.recv_match(type="HEARTBEAT", blocking=True, timeout=0.1)
            if m is not None:
                hb_c = m
        assert hb_v is not None and (hb_v.get_srcSystem(), hb_v.get_srcComponent()) == (245, 191)
        assert hb_v.type == mav.MAV_TYPE_ONBOARD_CONTROLLER and hb_v.autopilot == mav.MAV_AUTOPILOT_INVALID
        assert hb_c is not None and (hb_c.get_srcSystem(), hb_c.get_srcComponent()) == (1, 1)
        assert hb_c.type == mav.MAV_TYPE_QUADROTOR and hb_c.autopilot == mav.MAV_AUTOPILOT_PX4
    finally:
        relay.stop()
        cli.close()
        veh.close()

    # corrupted bytes reach the vehicle corrupted: the parser rejects them, nothing is "repaired"
    veh = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=1, source_component=1, dialect="common")
    vport = veh.port.getsockname()[1]
    relay = Relay(RelayConfig(listen=(LOCAL, 0), vehicle=(LOCAL, vport), up=Faults(corrupt=1.0), seed=1)).start()
    cli = mavutil.mavlink_connection("udpout:%s:%d" % relay.listen_address, source_system=245,
                                     source_component=191, dialect="common")
    try:
        for _ in range(20):
            cli.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        wait_for(lambda: relay.stats[UP]["forwarded"] == 20)
        good = []
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            m = veh.recv_match(blocking=True, timeout=0.05)
            if m is not None and m.get_type() == "HEARTBEAT":
                good.append(m)
        assert relay.stats[UP]["corrupted"] == 20
        assert good == []                        # every byte but the magic is under the CRC
    finally:
        relay.stop()
        cli.close()
        veh.close()
