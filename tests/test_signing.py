"""MAVLink 2 signing on both sides (`--signing-key`), over real UDP on
127.0.0.1 against a real sim-bridge process, with pymavlink's own signing on
the client, the monitor and the attacker.

With a key set the vehicle obeys only messages signed with it; unsigned,
wrongly signed and replayed ones are counted and ignored (no effect, no
answer, no lockstep tick), and the signed client flies as usual.  Each test
prints a table of what was tried and what happened (`pytest -s` shows it).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402

from mavctl.fly import Flight, FlightConfig  # noqa: E402
from mavctl.mavlink import simulator  # noqa: E402
from sim_bridge.peer import M, Peer  # noqa: E402

pytestmark = pytest.mark.network
ROOT = Path(__file__).resolve().parent.parent
PARAMS = str(ROOT / "params/paper.toml")
SIGN_EPOCH_S = 1420070400
PER_KIND = 1000                     # of each forged kind, unsigned and wrongly signed
N_PARAM = 100                       # PARAM_SETs of each, unsigned and wrongly signed
PER_DATAGRAM = 20                   # MAVLink packets per attacker datagram
LOITER, OFFBOARD, LAND = 50593792, 393216, 100925440
FORCE = 21196


def now_ts() -> int:
    return int((time.time() - SIGN_EPOCH_S) * 100_000)


def codec(sysid=245, compid=191, key: bytes | None = None, link_id=0, ts: int | None = None):
    """A pymavlink MAVLink 2 packer, signing with key if one is given."""
    c = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    if key is not None:
        c.signing.secret_key = key
        c.signing.link_id = link_id
        c.signing.sign_outgoing = True
        c.signing.timestamp = now_ts() if ts is None else ts
    return c


def pack(c, msg) -> bytes:
    b = msg.pack(c)
    c.seq = (c.seq + 1) % 256
    return b


def table(title: str, rows: list) -> str:
    head = ("tried", "sent", "what happened")
    w = [max(len(str(r[i])) for r in rows + [head]) for i in range(3)]
    line = lambda r: "  ".join(str(x).ljust(w[i]) for i, x in enumerate(r))   # noqa: E731
    out = "\n".join([title, line(head), line(["-" * n for n in w])] + [line(r) for r in rows])
    print("\n" + out)
    return out


def summary_counts(text: str) -> dict:
    """The vehicle's exit summary: signing rejects, bad input, state, ticks."""
    line = [ln for ln in text.splitlines() if ln.startswith("sim-bridge: stopped")][-1]
    sig = re.search(r"signing: ignored unsigned (\d+), badsig (\d+), replay (\d+)", line)
    assert sig, line
    bad = re.search(r"bad input: (.*)$", line).group(1)
    return {"unsigned": int(sig[1]), "badsig": int(sig[2]), "replay": int(sig[3]),
            "bad": {k: int(n) for k, n in (x.split() for x in bad.split(", "))},
            "armed": ", armed," in line, "ticks": int(re.search(r"(\d+) ticks", line)[1]), "line": line}


# ------------------------------------------------------------------ attacker
def forged_commands(i: int, target=(1, 1)):
    """Arm / force-disarm, OFFBOARD / LAND / Hold, and a full-thrust tilted setpoint."""
    arm = M.MAVLink_command_long_message(*target, 400, 0, 1.0, 0, 0, 0, 0, 0, 0) if i % 2 == 0 else \
        M.MAVLink_command_long_message(*target, 400, 0, 0.0, FORCE, 0, 0, 0, 0, 0)
    mode = M.MAVLink_command_long_message(*target, 176, 0, 1, *((6, 0), (4, 6), (4, 3))[i % 3], 0, 0, 0, 0)
    sp = M.MAVLink_set_attitude_target_message(0, *target, 7, [0.9239, 0.3827, 0.0, 0.0], 0, 0, 0, 1.0)
    return {"arm/disarm": arm, "mode": mode, "setpoint": sp}


def attack_packets(wrong_key: bytes) -> dict:
    """{(category, kind): [packets]}: PER_KIND of each kind unsigned and wrongly
    signed, half of them spoofing the client's ids (245/191); a third of the
    wrongly signed ones carry a far-future timestamp (were the timestamp
    recorded before the signature is checked, they would lock the client out)."""
    unsigned = [codec(245, 191), codec(255, 190)]
    wrong = [codec(245, 191, wrong_key), codec(255, 190, wrong_key)]
    out = {}
    for i in range(PER_KIND):
        for kind, msg in forged_commands(i).items():
            out.setdefault(("unsigned", kind), []).append(pack(unsigned[i % 2], msg))
            c = wrong[i % 2]
            if i % 3 == 0:
                c.signing.timestamp = 2 ** 48 - 10_000 + i
            elif c.signing.timestamp > 2 ** 47:
                c.signing.timestamp = now_ts()
            out.setdefault(("wrongly signed", kind), []).append(pack(c, msg))
    return out


def send_all(sock, addr, packets: list, pause_s: float = 0.002) -> int:
    """Several packets to a datagram, paced so that no socket buffer overflows."""
    n = 0
    for k in range(0, len(packets), PER_DATAGRAM):
        sock.sendto(b"".join(packets[k:k + PER_DATAGRAM]), addr)
        n += len(packets[k:k + PER_DATAGRAM])
        time.sleep(pause_s)
    return n


def interleaved(by_kind: dict) -> list:
    """The packets of several kinds, round robin (arm, mode, setpoint, arm, ...)."""
    lists = list(by_kind.values())
    return [p for group in zip(*lists) for p in group]


# ------------------------------------------------------------------ fixtures
@pytest.fixture
def keys(tmp_path):
    key, wrong = os.urandom(32), os.urandom(32)
    kf = tmp_path / "signing.key"
    kf.write_bytes(key)
    hexf = tmp_path / "signing.hex"
    hexf.write_text(key.hex() + "\n")
    return {"key": key, "wrong": wrong, "file": str(kf), "hex": str(hexf)}


@pytest.fixture
def attacker():
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.setblocking(False)
    yield s
    s.close()


def received(sock) -> list:
    """The messages waiting on sock (what the vehicle sent the attacker)."""
    rx, out = M.MAVLink(None), []
    rx.robust_parsing = True
    while True:
        try:
            data, _ = sock.recvfrom(65536)
        except (BlockingIOError, InterruptedError):
            return out
        out += [m for m in rx.parse_buffer(data) or [] if m.get_type() != "BAD_DATA"]


def received_any(sock) -> int:
    return len(received(sock))


def signed_monitor(key: bytes, *args, signing=True) -> Peer:
    """A lockstep vehicle with a signed peer on its ground-station link."""
    p = Peer(keep=("HEARTBEAT", "STATUSTEXT", "COMMAND_ACK"))
    if signing:
        sg = p.mav.signing
        sg.secret_key, sg.link_id, sg.sign_outgoing, sg.timestamp = key, 0, True, now_ts()
    p.start_vehicle("--lockstep", "--lockstep-timeout", "5", *args, cwd=str(ROOT))
    return p


def heartbeat_after(peer, sp):
    """The first HEARTBEAT sent after now (lockstep: tick until one comes)."""
    n = len(peer.log["HEARTBEAT"])
    while len(peer.log["HEARTBEAT"]) == n:
        peer.step(sp)
    return peer.log["HEARTBEAT"][-1]


def command_raw(peer, msg, cmd):
    """Send a signed command and keep its bytes (for a replay); returns (ack, bytes)."""
    buf = pack(peer.mav, msg)
    peer.sock.sendto(buf, peer.vehicle_addr)
    ack = peer.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == cmd)
    return ack, buf


# ------------------------------------------------------------------ tests
def test_unsigned_wrongly_signed_and_replayed_commands_are_ignored_and_counted(keys, attacker):
    key = keys["key"]
    peer = signed_monitor(key, "--signing-key", keys["file"])
    rows = []
    try:
        hb = peer.recv_until(lambda m: m.get_type() == "HEARTBEAT")
        assert hb.get_signed(), "the vehicle signs what it sends"
        sp = peer.attitude_target(thrust=0.0)
        for _ in range(20):                         # setpoints flow: OFFBOARD would be allowed
            att = peer.step(sp)
        t_before = att.time_boot_ms
        vehicle = peer.vehicle_addr

        # 1 000 of each kind unsigned, then 1 000 of each wrongly signed, plus unsigned HEARTBEATs
        # (let through for discovery) that must not make the attacker the vehicle's peer
        pk = attack_packets(keys["wrong"])
        hbs = [pack(codec(245, 191), M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)) for _ in range(10)]
        sent = {}
        for cat in ("unsigned", "wrongly signed"):
            sent[cat] = send_all(attacker, vehicle, interleaved({k: v for (c, k), v in pk.items() if c == cat}))
        send_all(attacker, vehicle, hbs)
        assert sent == {"unsigned": 3 * PER_KIND, "wrongly signed": 3 * PER_KIND}

        att = peer.step(sp)                         # behind the attack on the same socket: all of it judged
        assert att.time_boot_ms == t_before + 10, "forged setpoints ticked the lockstep vehicle"
        hb = heartbeat_after(peer, sp)
        assert hb.get_signed() and hb.custom_mode == LOITER and not hb.base_mode & 128
        assert peer.log["COMMAND_ACK"] == [], "a forged command was answered"
        for cat in ("unsigned", "wrongly signed"):
            for kind in ("arm/disarm", "mode", "setpoint"):
                rows.append((f"{cat} {kind}", PER_KIND, "ignored: still disarmed, AUTO.LOITER, no ACK, no tick"))
        rows.append(("unsigned HEARTBEAT (attacker)", len(hbs), "let through, changes nothing, not made the peer"))

        # parameter changes: COM_OF_LOSS_T (offboard loss timeout) set to 60 s, unsigned and wrongly signed
        pset = M.MAVLink_param_set_message(1, 1, b"COM_OF_LOSS_T", 60.0, 9)
        psets = [pack(codec(245, 191), pset) for _ in range(N_PARAM)] + \
            [pack(codec(245, 191, keys["wrong"]), pset) for _ in range(N_PARAM)]
        send_all(attacker, vehicle, psets)
        peer.send(M.MAVLink_param_request_read_message(1, 1, b"COM_OF_LOSS_T", -1))
        pv = peer.recv_until(lambda m: m.get_type() == "PARAM_VALUE" and m.param_id == "COM_OF_LOSS_T")
        assert pv.param_value == 1.0 and pv.get_signed()
        rows.append(("unsigned + wrongly signed PARAM_SET COM_OF_LOSS_T=60", len(psets), "ignored: still 1 s"))

        # the real client's own signed commands still work (forged far-future stamps locked nothing)
        arm, arm_buf = command_raw(peer, M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0), 400)
        assert arm.result == 0 and arm.get_signed()
        disarm, _ = command_raw(peer, M.MAVLink_command_long_message(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0), 400)
        assert disarm.result == 0
        for _ in range(5):
            att = peer.step(sp)
        off, off_buf = command_raw(peer, M.MAVLink_command_long_message(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0), 176)
        assert off.result == 0
        hold, _ = command_raw(peer, M.MAVLink_command_long_message(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0), 176)
        assert hold.result == 0
        sp_buf = pack(peer.mav, sp)
        peer.sock.sendto(sp_buf, vehicle)            # one signed tick, kept for a replay
        att = peer.recv_until(lambda m: m.get_type() == "ATTITUDE" and m.time_boot_ms > att.time_boot_ms)
        rows.append(("signed arm, disarm, OFFBOARD, Hold", 4, "all ACCEPTED"))

        # replays of those signed packets (the same timestamps), from the attacker and from the client's port
        n_acks = len(peer.log["COMMAND_ACK"])
        t_before = att.time_boot_ms
        replays = [arm_buf] * 50 + [off_buf] * 50 + [sp_buf] * 50
        send_all(attacker, vehicle, replays)
        send_all(peer.sock, vehicle, [arm_buf, off_buf, sp_buf] * 10)
        # a correctly signed recording more than a minute old, on a stream the vehicle has not seen
        old = codec(245, 191, key, link_id=5, ts=now_ts() - 120 * 100_000)
        stale = [pack(old, M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)) for _ in range(10)]
        send_all(attacker, vehicle, stale)
        # while a fresh stream signed with the key (another link of the client) is obeyed
        fresh = codec(245, 191, key, link_id=6)
        req = pack(fresh, M.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0))
        peer.sock.sendto(req, vehicle)
        ack = peer.recv_until(lambda m: m.get_type() == "COMMAND_ACK" and m.command == 512)
        assert ack.result == 0
        att = peer.step(sp)
        assert att.time_boot_ms == t_before + 10, "a replayed setpoint ticked the vehicle"
        hb = heartbeat_after(peer, sp)
        assert hb.custom_mode == LOITER and not hb.base_mode & 128
        assert len(peer.log["COMMAND_ACK"]) == n_acks + 1        # only the fresh stream's request
        rows.append(("replayed signed arm / OFFBOARD / tick", len(replays) + 30,
                     "ignored: disarmed, AUTO.LOITER, no tick"))
        rows.append(("signed, 2 min old, new stream", len(stale), "ignored (more than a minute behind)"))
        rows.append(("signed, fresh stream (link id 6)", 1, "ACCEPTED"))

        assert received_any(attacker) == 0, "the vehicle answered the attacker"
        code, out, err = peer.stop_vehicle()
    finally:
        peer.close()
    assert code == 0 and "Traceback" not in err, err
    c = summary_counts(out)
    print(c["line"])
    assert (c["unsigned"], c["badsig"]) == (3 * PER_KIND + N_PARAM, 3 * PER_KIND + N_PARAM)
    assert c["replay"] == len(replays) + 30 + len(stale)
    assert not c["armed"] and "AUTO.LOITER" in c["line"]
    assert set(c["bad"].values()) == {0}
    assert "unsigned" in " ".join(m.text for m in peer.log["STATUSTEXT"])    # the client is told
    rows.append(("vehicle counters on exit", "", f"unsigned {c['unsigned']}, badsig {c['badsig']}, "
                                                 f"replay {c['replay']}; bad input all 0"))
    table("signing on (sim-bridge --signing-key), vehicle at rest in lockstep:", rows)


def test_without_a_key_the_same_unsigned_flood_takes_effect(keys, attacker):
    """The control: the attack above is a real one."""
    peer = signed_monitor(keys["key"], signing=False)
    try:
        sp = peer.attitude_target(thrust=0.0)
        for _ in range(20):
            att = peer.step(sp)
        t0 = att.time_boot_ms
        pk = attack_packets(keys["wrong"])
        send_all(attacker, peer.vehicle_addr, interleaved({k: v[:30] for (c, k), v in pk.items() if c == "unsigned"}))
        time.sleep(0.3)
        att = peer.step(sp)
        heartbeat_after(peer, sp)
        code, out, err = peer.stop_vehicle()
    finally:
        peer.close()
    got = received(attacker)
    acks = [m for m in got if m.get_type() == "COMMAND_ACK" and m.result == 0]
    assert att.time_boot_ms > t0 + 10               # the forged setpoints ticked it
    assert {a.command for a in acks} == {400, 176}  # forged arm and mode changes ACCEPTED, answered to the attacker
    assert "signing off" in out
    table("control, no key:", [("unsigned arm / mode / setpoint", 90,
                                f"taken: {att.time_boot_ms - t0 - 10} ms of forged ticks, {len(acks)} forged "
                                f"commands ACCEPTED, {len(got)} messages sent to the attacker")])


def test_signed_demo_flies_normally(keys, tmp_path):
    out = tmp_path / "demo"
    r = subprocess.run([sys.executable, "-m", "mavctl", "demo", "--signing-key", keys["hex"], "--duration", "10",
                        "--out", str(out), "--no-report", "--port", str(simulator.free_udp_port())],
                       cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "flight ended: completed" in r.stdout
    assert "signing: on; ignored 0 messages" in r.stdout
    c = summary_counts((out / "sim_bridge.log").read_text())
    assert (c["unsigned"], c["badsig"], c["replay"]) == (0, 0, 0) and not c["armed"]
    # every message both ways is signed
    mlog = mavutil.mavlink_connection(str(out / "flight.tlog"))
    n = unsigned = 0
    while (m := mlog.recv_match()) is not None:
        b = m.get_msgbuf()
        n += 1
        unsigned += not (b[0] == 0xFD and b[2] & 1)
    assert n > 5000 and unsigned == 0
    table("mavctl demo --signing-key K --duration 10:", [
        ("signed lockstep flight", n, "completed; all messages signed; vehicle ignored 0")])


def test_signed_flight_under_attack_flies_normally(keys, tmp_path):
    """A signed Flight while an attacker floods the vehicle with forged
    commands and setpoints and the client with forged vehicle messages."""
    vport = simulator.free_udp_port()
    sim_log = tmp_path / "sim_bridge.log"
    pk = attack_packets(keys["wrong"])
    to_vehicle = interleaved({f"{c} {k}": v for (c, k), v in pk.items()})
    # forged vehicle messages for the client: unsigned and wrongly signed, as system 1 component 1
    fake_hb = M.MAVLink_heartbeat_message(2, 12, 1, LAND, 3, 3)          # "disarmed, AUTO.LAND"
    deny = M.MAVLink_command_ack_message(400, 2, 0, 0, 245, 191)           # "arm DENIED"
    text = M.MAVLink_statustext_message(2, b"Arming denied: forged")
    att = M.MAVLink_attitude_message(1, 1.0, 1.0, 1.0, 0, 0, 0)
    u, w = codec(1, 1), codec(1, 1, keys["wrong"])
    to_client = [pack(u, fake_hb) for _ in range(50)] + \
        [pack(cd, m) for _ in range(100) for cd in (u, w) for m in (deny, text, att)]
    n_client_forged = len(to_client) - 50
    sent = {"vehicle": 0, "client": 0}

    def attack(flight, client_port):
        """Once the client is connected: the vehicle's flood in 30 parts, each
        followed by a part of the client's, paced over a few seconds."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            end = time.monotonic() + 20
            while time.monotonic() < end and getattr(getattr(flight, "session", None), "target", None) is None:
                time.sleep(0.01)
            parts = 30
            for j in range(parts):
                part = to_vehicle[j * len(to_vehicle) // parts:(j + 1) * len(to_vehicle) // parts]
                sent["vehicle"] += send_all(s, ("127.0.0.1", vport), part, 0.005)
                part = to_client[j * len(to_client) // parts:(j + 1) * len(to_client) // parts]
                sent["client"] += send_all(s, ("127.0.0.1", client_port), part, 0.005)
        finally:
            s.close()

    with simulator.start(PARAMS, seed=1, lockstep=True, log_path=sim_log,
                         extra=["--signing-key", keys["file"], "--api-bind", f"127.0.0.1:{vport}"]) as sim:
        flight = Flight(FlightConfig(connect=sim.connect, params_path=PARAMS, duration_s=10.0, seed=1,
                                     out=str(tmp_path / "fly"), report=False, signing_key=keys["file"]))
        th = threading.Thread(target=attack, args=(flight, sim.port), daemon=True)
        th.start()
        res = flight.run()
        th.join(30)
    assert sent == {"vehicle": 6 * PER_KIND, "client": len(to_client)}
    e = res.ending
    assert e.reason == "completed" and res.exit_code == 0, e
    s = flight.session
    # the client talks to the vehicle's address alone: the forgeries, sent from another
    # address, are dropped before any signature is checked (counted as foreign)
    # (those that arrive while it flies: the lockstep flight may end before the flood does)
    assert 0 < s.foreign <= len(to_client) and s.unsigned_rejected == 0 and s.unsigned_heartbeats == {}
    c = summary_counts(sim_log.read_text())
    assert (c["unsigned"], c["badsig"], c["replay"]) == (3 * PER_KIND, 3 * PER_KIND, 0), c["line"]
    assert set(c["bad"].values()) == {0} and not c["armed"] and "disarmed, AUTO.LOITER" in c["line"]   # Hold after a landing, as PX4
    # the vehicle's own heartbeats: one arm, one disarm, OFFBOARD -> Hold -> Land, nothing forged
    mlog = mavutil.mavlink_connection(str(tmp_path / "fly" / "flight.tlog"))
    states, ticks = [], 0
    while (m := mlog.recv_match()) is not None:
        if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1:
            st = (m.custom_mode, bool(m.base_mode & 128))
            if not states or states[-1] != st:
                states.append(st)
        elif m.get_type() == "SET_ATTITUDE_TARGET" and m.get_srcSystem() == 245:
            ticks += 1
    order = [(LOITER, False), (OFFBOARD, False), (OFFBOARD, True), (LOITER, True), (LAND, True), (LAND, False)]
    assert all(st in order for st in states), states
    idx = [order.index(st) for st in states]
    assert idx == sorted(set(idx)) and (OFFBOARD, True) in states, states
    # every tick was one of the client's (its last may still be on the way when the vehicle stops)
    assert ticks - 2 <= c["ticks"] <= ticks, (c["ticks"], ticks)
    names = {LOITER: "Hold", OFFBOARD: "OFFBOARD", LAND: "Land"}
    path = " -> ".join(f"{names.get(m, m)}{' armed' if a else ''}" for m, a in states)
    table("signed Flight (c4, infinity, 10 s, lockstep) under attack:", [
        ("to the vehicle: unsigned arm/disarm, mode, setpoint", 3 * PER_KIND, f"ignored (counted {c['unsigned']})"),
        ("to the vehicle: wrongly signed, same kinds", 3 * PER_KIND, f"ignored (counted {c['badsig']})"),
        ("to the client: unsigned / wrongly signed ACK DENIED, STATUSTEXT, ATTITUDE", n_client_forged,
         f"dropped: not from the vehicle's address (counted {s.foreign} with the heartbeats)"),
        ("to the client: unsigned HEARTBEAT 'disarmed, Land'", 50, "dropped: not from the vehicle's address"),
        ("the flight", "", f"{e.reason}; vehicle {path}; {c['ticks']} ticks, client sent {ticks} setpoints"),
    ])


@pytest.mark.parametrize("content,needle", [(b"short", "32 bytes"), (None, "cannot read"), (b"z" * 64, "32 bytes")])
def test_a_bad_key_file_gives_one_line_and_status_2(tmp_path, content, needle):
    path = tmp_path / "k"
    if content is not None:
        path.write_bytes(content)
    for argv in ([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--api-port", "off",
                  "--signing-key", str(path)],
                 [sys.executable, "-m", "mavctl", "demo", "--signing-key", str(path), "--out", str(tmp_path / "o")],
                 [sys.executable, "-m", "mavctl", "fly", "--signing-key", str(path), "--out", str(tmp_path / "o")]):
        r = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=30)
        assert r.returncode == 2, (argv, r.stdout, r.stderr)
        assert needle in r.stderr and "--signing-key" in r.stderr and len(r.stderr.strip().splitlines()) == 1, \
            r.stderr
