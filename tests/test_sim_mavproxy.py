"""MAVProxy (a ground station) against sim-bridge in real time over UDP on
127.0.0.1: it connects, shows the mode, reads and sets a vehicle parameter
(after its MAVLink FTP request was refused with a NAK)."""

import os
import re
import shutil
import subprocess
import sys
import time

import pytest

from sim_bridge.params import ParamTable
from mavlink_peer import Lines
from sim_bridge.peer import Peer

pytestmark = pytest.mark.network
ROOT = os.path.join(os.path.dirname(__file__), "..")
MAVPROXY = shutil.which("mavproxy.py") or os.path.join(os.path.dirname(sys.executable), "mavproxy.py")
if not os.path.exists(MAVPROXY):
    pytest.skip("MAVProxy is not installed", allow_module_level=True)


def _stop(mp, vehicle) -> tuple[str, str]:
    """End MAVProxy, then the vehicle; the vehicle's output."""
    mp.terminate()
    try:
        mp.wait(timeout=5)
    except subprocess.TimeoutExpired:
        mp.kill()
        mp.wait()
    vehicle.terminate()
    return vehicle.communicate(timeout=10)


def test_mavproxy_shows_mode_reads_and_sets_a_parameter(tmp_path):
    probe = Peer()                 # only to hold a free port until MAVProxy takes it
    port = probe.port
    probe.close()
    vehicle = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--gcs-port", str(port),
                                "--api-port", "off", "-q", "--ready-after", "0"], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    mp = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
                           f"--state-basedir={tmp_path}", f"--logfile={tmp_path}/flight.tlog"],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=tmp_path)
    out = Lines(mp.stdout)
    t0 = time.monotonic()
    try:
        out.wait("Mode LOITER")
        out.wait(f"Received {len(ParamTable())} parameters")
        fetched = time.monotonic() - t0
        mp.stdin.write("param show COM_OF_LOSS_T\n")
        mp.stdin.flush()
        assert out.wait("COM_OF_LOSS_T").split()[-1] == "1.0"
        mp.stdin.write("param set COM_OF_LOSS_T 2.5\n")
        mp.stdin.flush()
        time.sleep(0.5)
        mp.stdin.write("param show COM_OF_LOSS_T\n")
        mp.stdin.flush()
        line = out.wait("COM_OF_LOSS_T")
        while line.split()[-1] != "2.5":
            line = out.wait("COM_OF_LOSS_T", timeout=5)
        mp.stdin.write("long DO_SET_MODE 1 3 0\n")
        mp.stdin.flush()
        out.wait("Mode POSCTL")
    finally:
        vout, verr = _stop(mp, vehicle)
    assert fetched < 8.0               # the FTP NAK let it fall back to the PARAM protocol at once
    assert vehicle.returncode == 0 and "sim-bridge: stopped" in vout, verr


# pymavlink 2.4.50's mavfile.set_mode_px4 sends the (base, main, sub) tuple its own
# mode_mapping() gives for PX4 as param1, so MAVProxy 1.8.75's `mode RTL` / `mode TAKEOFF`
# fail inside MAVProxy ("ERROR in command ['RTL']: required argument is not a float")
# before anything reaches the vehicle; measured against stock MAVProxy on 2026-12-14.
# This shim (imported at start-up through PYTHONPATH) unpacks the tuple and changes
# nothing else: the vehicle then sees exactly the DO_SET_MODE a fixed pymavlink sends.
SET_MODE_SHIM = '''
from pymavlink import mavutil
_set_mode_px4 = mavutil.mavfile.set_mode_px4
def set_mode_px4(self, mode, custom_mode=0, custom_sub_mode=0):
    if isinstance(mode, tuple):
        mode, custom_mode, custom_sub_mode = mode
    return _set_mode_px4(self, mode, custom_mode, custom_sub_mode)
mavutil.mavfile.set_mode_px4 = set_mode_px4
'''

# QGC WPL 110, as MAVProxy's `wp save` writes it: seq current frame command p1..p4 lat lon alt autocontinue
MISSION_FILE = """QGC WPL 110
0\t1\t3\t16\t0\t0\t0\t0\t47.3978320\t8.5455940\t4.000000\t1
1\t0\t3\t16\t0\t0\t0\t0\t47.3978320\t8.5457270\t4.000000\t1
2\t0\t3\t178\t1\t3\t-1\t0\t0\t0\t0\t1
3\t0\t3\t20\t0\t0\t0\t0\t0\t0\t0\t1
"""


def test_mavproxy_mode_takeoff_rtl_wp_load_and_list(tmp_path):
    """MAVProxy: `wp load FILE` uploads a mission (MISSION_COUNT, REQUEST_INT,
    ITEM_INT, ACK), `wp list` downloads it back, `arm throttle`, `mode TAKEOFF`
    climbs to MIS_TAKEOFF_ALT and holds, `mode RTL` flies home and lands."""
    (tmp_path / "mission.txt").write_text(MISSION_FILE)
    (tmp_path / "shim").mkdir()
    (tmp_path / "shim" / "sitecustomize.py").write_text(SET_MODE_SHIM)
    probe = Peer()
    port = probe.port
    probe.close()
    vehicle = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--gcs-port", str(port),
                                "--api-port", "off", "-q", "--ready-after", "0", "--speed", "2", "--param", "RTL_RETURN_ALT=4",
                                "--param", "RTL_DESCEND_ALT=3"], cwd=ROOT, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(tmp_path / "shim"), os.environ.get("PYTHONPATH", "")]))
    mp = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpin:127.0.0.1:{port}", "--nowait",
                           f"--state-basedir={tmp_path}", f"--logfile={tmp_path}/flight.tlog"],
                          stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          cwd=tmp_path, env=env)
    out = Lines(mp.stdout)

    def say(line):
        mp.stdin.write(line + "\n")
        mp.stdin.flush()
    try:
        out.wait("Mode LOITER")
        out.wait("parameters")
        say(f"wp load {tmp_path / 'mission.txt'}")
        out.wait("Loaded 4 waypoints in")
        say("wp list")
        # a line may follow MAVProxy's prompt ("LOITER> 16 0 ..."): the prompt is not the item's
        listed = [re.sub(r"^(\S+> )+", "", out.wait("p1=")).split() for _ in range(4)]
        assert [int(x[0]) for x in listed] == [16, 16, 178, 20]
        assert float(listed[1][3]) == pytest.approx(8.545727, abs=1e-6)
        say("arm throttle")
        out.wait("ARMED")
        say("mode TAKEOFF")
        out.wait("Mode TAKEOFF")
        out.wait("Takeoff complete", timeout=20)
        out.wait("Mode LOITER")
        say("mode RTL")
        out.wait("Mode RTL")
        out.wait("RTL: landed", timeout=40)
        out.wait("DISARMED", timeout=20)
    finally:
        vout, verr = _stop(mp, vehicle)
    assert vehicle.returncode == 0 and "sim-bridge: stopped" in vout, verr
    assert "Traceback" not in verr, verr
