"""Test-suite layout: which modules fly a vehicle on the wall clock.

`make test` runs the suite in two stages on two workers (pytest-xdist, one
module per worker at a time): first everything that runs on simulated time
(pure code, in-process flights, lockstep flights, subprocesses that only
check their output), then the modules below, whose vehicles run in real time
(x --speed) against MAVSDK, MAVProxy, pymavlink scripts or a relay.  Those
judge timing in wall-clock seconds, so they never share the machine with the
first stage's flights, which keep both cores busy.
"""

import pytest

REALTIME_MODULES = {
    "test_failsafes",            # relay flights and kills, faster than real time
    "test_live_tuning",          # MAVProxy tunes a gain in flight
    "test_sim_actions",          # actions and joystick over UDP, --speed 3
    "test_sim_fuzz",             # 100k bad datagrams during a real-time flight
    "test_sim_hardening",        # real-time vehicles under floods and signals
    "test_sim_mavproxy",         # MAVProxy sessions
    "test_sim_mavsdk",           # MAVSDK offboard
    "test_sim_mavsdk_examples",  # MAVSDK's own examples, --speed
    "test_sim_mission",          # missions over pymavlink, --speed 3
    "test_sim_px4_fidelity",     # PX4 users' MAVSDK and pymavlink scripts
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rpartition(".")[2] in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)
