"""MAVSDK (PyPI `mavsdk` 4.x, the native binding) against sim-bridge in real
time over UDP on 127.0.0.1: connect, read position and attitude, arm, start
offboard with set_attitude, see OFFBOARD, stop offboard, disarm."""

import asyncio
import os
import subprocess
import sys

import pytest

mavsdk = pytest.importorskip("mavsdk")
pytestmark = pytest.mark.network
ROOT = os.path.join(os.path.dirname(__file__), "..")


from mavctl.mavlink.simulator import free_udp_port  # noqa: E402


async def scenario(port: int) -> dict:
    from mavsdk.asyncio import ComponentType, Configuration, Mavsdk
    from mavsdk.asyncio.plugins.action import ActionAsync
    from mavsdk.asyncio.plugins.offboard import Attitude, OffboardAsync
    from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

    seen = {}
    cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
    async with Mavsdk(cfg) as sdk:
        await sdk.add_any_connection(f"udpin://127.0.0.1:{port}")
        system = await sdk.first_autopilot(timeout_s=10.0)
        assert system is not None, "no autopilot seen"
        tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
        await asyncio.sleep(1.0)                            # first position and attitude samples
        seen["position"] = await tel.position_velocity_ned()
        seen["attitude"] = await tel.attitude_euler()
        await act.arm()
        await off.set_attitude(Attitude(0.0, 0.0, 0.0, 0.0))
        await asyncio.sleep(1.3)                            # PX4 wants ~1 s of setpoints first
        await off.start()
        for _ in range(40):
            seen["mode_offboard"] = await tel.flight_mode()
            if seen["mode_offboard"].name == "OFFBOARD":
                break
            await asyncio.sleep(0.1)
        await off.stop()
        for _ in range(40):
            seen["mode_after"] = await tel.flight_mode()
            if seen["mode_after"].name != "OFFBOARD":
                break
            await asyncio.sleep(0.1)
        await act.disarm()
        for _ in range(40):
            seen["armed_after"] = await tel.armed()
            if not seen["armed_after"]:
                break
            await asyncio.sleep(0.1)
    return seen


def test_mavsdk_flies_offboard_attitude():
    port = free_udp_port()
    proc = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--gcs-port", str(port),
                             "--api-port", "off", "-q", "--ready-after", "0"], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        seen = asyncio.run(asyncio.wait_for(scenario(port), 60))
    finally:
        proc.terminate()
        out, err = proc.communicate(timeout=10)
    assert seen["position"].position.down_m == pytest.approx(0.0, abs=0.01)    # on the ground
    assert abs(seen["attitude"].roll_deg) < 1.0
    assert seen["mode_offboard"].name == "OFFBOARD"
    assert seen["mode_after"].name == "HOLD"
    assert seen["armed_after"] is False
    assert proc.returncode == 0 and "sim-bridge: stopped" in out, err
