"""sim-bridge's first seconds are PX4's: arming is refused until its estimate has converged.

The real PX4 SIH (../shared/px4-sih, docs/px4-fidelity.md) answers ARM with
TEMPORARILY_REJECTED and "Arming denied: Resolve system health failures
first" (CRITICAL, in two STATUSTEXT chunks) from its first heartbeat until
3.6-3.8 s of vehicle time after its start, then accepts; "Ready for takeoff!"
is on its console only.  sim-bridge does so for --ready-after seconds
(default 3.7) of vehicle time; here over UDP in lockstep (fast, the same
every run).
"""

import os

import pytest

from sim_bridge import cli
from sim_bridge import streams as S
from sim_bridge.peer import Peer

ROOT = os.path.join(os.path.dirname(__file__), "..")
ACCEPTED, TEMPORARILY_REJECTED = 0, 1
PX4_READY_S = (3.6, 3.8)        # the real PX4: first ARM accepted, vehicle time, three starts


@pytest.fixture
def peer():
    p = Peer(keep=("STATUSTEXT", "COMMAND_ACK", "SYS_STATUS"))
    yield p
    p.close()


def test_the_default_wait_is_px4s():
    assert cli.build_parser().parse_args([]).ready_after == cli.READY_AFTER_S
    assert PX4_READY_S[0] - 0.1 <= cli.READY_AFTER_S <= PX4_READY_S[1]


def test_arming_is_refused_as_px4_refuses_it_until_the_vehicle_is_ready(peer):
    """Given a vehicle just started with its default wait, when a client asks to arm every 0.1 s
    of vehicle time, then it is TEMPORARILY_REJECTED with PX4's words until READY_AFTER_S and
    accepted on the first try after; SYS_STATUS shows the position estimate and the pre-arm
    checks unhealthy until then (MAVSDK's health waits on them); no STATUSTEXT says ready
    (sim-bridge before: accepted at t = 0)."""
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "5", "--ready-after", f"{cli.READY_AFTER_S:g}",
                       cwd=ROOT)
    sp = peer.actuator()
    results, t = [], 0.0
    health_before = None
    while t < 6.0:
        t = peer.step(sp).time_boot_ms / 1000.0
        if round(t * 100) % 10 == 0:
            res = peer.command(400, 1).result
            results.append((t, res))
            if res == ACCEPTED:
                break
            if health_before is None and peer.log["SYS_STATUS"]:
                health_before = peer.log["SYS_STATUS"][-1].onboard_control_sensors_health
    refused = [tt for tt, r in results if r == TEMPORARILY_REJECTED]
    t_ok = results[-1][0]
    print(f"\nARM refused {len(refused)} times from {refused[0]:.2f} to {refused[-1]:.2f} s, accepted at {t_ok:.2f} s")
    assert results[-1][1] == ACCEPTED and refused and refused[0] == pytest.approx(0.1, abs=0.02)
    assert all(r in (ACCEPTED, TEMPORARILY_REJECTED) for _, r in results)
    assert cli.READY_AFTER_S <= t_ok <= cli.READY_AFTER_S + 0.11
    texts = [m.text for m in peer.log["STATUSTEXT"]]
    assert "Arming denied: Resolve system health failures firs" in texts and "t" in texts   # PX4's two chunks
    chunks = [m for m in peer.log["STATUSTEXT"] if m.text == "t"]
    assert chunks[0].id != 0 and chunks[0].chunk_seq == 1 and chunks[0].severity == 2
    assert not any("Ready" in x for x in texts)
    assert health_before is not None and not health_before & (S.GPS_SENSOR | S.PREARM_CHECK)
    peer.step(sp)
    assert peer.log["SYS_STATUS"][-1].onboard_control_sensors_health & S.PREARM_CHECK


def test_a_forced_arm_is_not_refused(peer):
    peer.start_vehicle("--lockstep", "--lockstep-timeout", "5", "--ready-after", "3.7", cwd=ROOT)
    peer.step(peer.actuator())
    assert peer.command(400, 1, 21196).result == ACCEPTED
