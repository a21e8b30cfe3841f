"""The flight's session steps against a small real-UDP peer (no dynamics):
setpoints stream before OFFBOARD is asked for, and a refusal ends the flight
in Hold with the vehicle's reason."""

from __future__ import annotations

import json

import pytest

from mavctl.fly import Flight, FlightConfig, Phase

from mavlink_peer import Peer, free_port

pytestmark = pytest.mark.network


def fly_against_peer(tmp_path, peer_kw: dict, **cfg_kw):
    """One flight against a fresh test peer; returns (peer, flight, result)."""
    port = free_port()
    peer = Peer(port, **peer_kw)
    kw = dict(duration_s=1.0, out=str(tmp_path), timeout_s=3.0, report=False)
    kw.update(cfg_kw)
    flight = Flight(FlightConfig(connect=f"udpin:127.0.0.1:{port}", **kw))
    peer.start()
    try:
        res = flight.run()
    finally:
        peer.stop()
    return peer, flight, res


def test_given_offboard_refused_then_the_flight_ends_in_hold_saying_why(tmp_path):
    peer, flight, res = fly_against_peer(tmp_path, dict(refuse={(176, 6): (2, "Offboard rejected: setpoints too slow")}),
                                         prestream_s=0.5)
    e = res.ending
    assert e.reason == "refused" and res.exit_code == 1
    assert e.refused[0]["result"] == "DENIED" and "setpoints too slow" in e.refused[0]["reason"]
    assert "asked for Hold" in e.actions
    # setpoints streamed for >= 0.5 s of vehicle time (10 ms per step) before OFFBOARD was asked for
    modes = [c for c in peer.commands if c[0] == 176]
    assert modes[0][2] == 6 and (176, 1.0, 4.0, 3.0) in modes
    assert peer.setpoints >= 50
    assert e.final_mode.startswith("AUTO.LOITER")
    info = json.loads((tmp_path / "flight.json").read_text())
    assert info["ending"]["reason"] == "refused" and (tmp_path / "flight.tlog").stat().st_size > 1000
    assert flight.phase is Phase.OFFBOARD


def test_given_arming_refused_then_no_controller_output_is_sent_and_hold_is_asked(tmp_path):
    """TEMPORARILY_REJECTED is asked again (PX4 until EKF2 has converged),
    within ready_timeout_s; then the flight ends, refused."""
    peer, flight, res = fly_against_peer(tmp_path, dict(refuse={400: (1, "Arming denied: not ready")}),
                                         prestream_s=0.2, ready_timeout_s=1.5, ready_retry_s=0.4)
    assert res.ending.reason == "refused"
    arms = [c for c in peer.commands if c[0] == 400 and c[1] == 1.0]
    assert flight.ready_retries >= 2 and len(arms) >= 3
    assert res.ending.refused[0]["command"] == "arm" and res.ending.refused[0]["result"] == "TEMPORARILY_REJECTED"
    assert "not ready" in res.ending.refused[0]["reason"]
    assert flight.rows == 0                        # the laws never ran
    assert (176, 1.0, 4.0, 3.0) in peer.commands


def test_given_arming_refused_for_a_while_then_it_is_asked_again_and_the_flight_goes_on(tmp_path):
    """PX4 refuses arming for its first seconds ("Resolve system health failures first")."""
    peer, flight, res = fly_against_peer(tmp_path, dict(refuse={400: (1, "Arming denied: Resolve system health "
                                                                     "failures first")}, refuse_for_s=1.0),
                                         prestream_s=0.2, duration_s=1.0, ready_retry_s=0.3)
    assert flight.ready_retries >= 1 and peer.was_armed
    assert res.ending.reason != "refused" and flight.phase > Phase.ARM, res.ending


def test_given_the_heartbeat_stops_then_the_link_is_lost_and_land_is_sent(tmp_path):
    peer, flight, res = fly_against_peer(tmp_path, dict(silent_after_s=0.8), duration_s=30.0, prestream_s=600.0,
                                         link_timeout_s=0.5)
    assert res.ending.reason == "link lost" and "no HEARTBEAT" in res.ending.detail
    # lost before arming: the vehicle was last seen disarmed, so there is nothing to land
    assert any("nothing to land" in a for a in res.ending.actions)


def test_given_attitude_stops_while_heartbeats_go_on_then_the_telemetry_is_stale(tmp_path):
    """The landed project waited for ever for ATTITUDE while heartbeats arrived."""
    peer, flight, res = fly_against_peer(tmp_path, dict(no_attitude_after_s=0.8), duration_s=30.0,
                                         prestream_s=600.0, attitude_timeout_s=1.0)
    assert res.ending.reason == "stale telemetry" and "no new ATTITUDE" in res.ending.detail
    assert "heartbeats still arrive" in res.ending.detail
    assert res.wall_s < 10.0


def test_given_positions_stop_in_flight_it_flies_on_the_estimate_then_ends_saying_why(tmp_path):
    traj = tmp_path / "ground.csv"
    traj.write_text("".join(f"{t},0,0,0,0\n" for t in range(0, 40)))
    peer, flight, res = fly_against_peer(tmp_path, dict(no_position_after_s=8.0), duration_s=30.0,
                                         prestream_s=0.5, trajectory=str(traj))
    assert res.ending.reason == "diverged" and "stale position" in res.ending.detail, res.ending
    age = float(res.ending.detail.split("sample ")[1].split(" s old")[0])
    assert 2.0 <= age < 2.2                                 # the delay bound plus position_gap_s, then at once
