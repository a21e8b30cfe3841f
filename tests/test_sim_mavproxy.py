"""MAVProxy (a ground station) against sim-bridge in real time over UDP on
127.0.0.1: it connects, shows the mode, reads and sets a vehicle parameter
(after its MAVLink FTP request was refused with a NAK)."""

import os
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


def test_mavproxy_shows_mode_reads_and_sets_a_parameter(tmp_path):
    probe = Peer()                 # only to hold a free port until MAVProxy takes it
    port = probe.port
    probe.close()
    vehicle = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--bind", "127.0.0.1:0", "--gcs-port", str(port),
                                "--api-port", "off", "-q"], cwd=ROOT, stdout=subprocess.PIPE,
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
        mp.terminate()
        try:
            mp.wait(timeout=5)
        except subprocess.TimeoutExpired:
            mp.kill()
            mp.wait()
        vehicle.terminate()
        vout, verr = vehicle.communicate(timeout=10)
    assert fetched < 8.0               # the FTP NAK let it fall back to the PARAM protocol at once
    assert vehicle.returncode == 0 and "sim-bridge: stopped" in vout, verr
