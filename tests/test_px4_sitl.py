"""mavctl.px4sitl against the real PX4 SITL binary (PX4_SITL_DIR; tests/conftest.py):
start and stop (the PID gone, the ports free, no lock left), two instances at
once, the speed factor in the vehicle's own time, parameters at start, a stale
lock of a killed PX4, and `mavctl px4 run`.  The bad-input cases need no PX4."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mavctl.px4sitl import Ports, Px4BuildDirError, Px4Sitl, Px4SitlError, check_build_dir, ports_free
from px4_link import Px4Client, Px4Truth

ROOT = Path(__file__).resolve().parents[1]
px4 = pytest.mark.px4


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _heartbeat(sitl: Px4Sitl, timeout_s: float = 10.0):
    c = Px4Client(sitl.listen_url)
    try:
        return c.first("HEARTBEAT", timeout_s, lambda m: m.autopilot == 12)
    finally:
        c.close()


# --------------------------------------------------------------------------- with PX4

@px4
def test_start_and_stop(px4_sitl):
    t0 = time.monotonic()
    sitl = px4_sitl(speed_factor=3.0)
    n = sitl.instance
    print(f"\ninstance {n} ready for takeoff after {sitl.ready_after_s:.2f} s (PID {sitl.pid}); links {sitl.links}")
    assert sitl.running and "Ready for takeoff" in sitl.console()
    assert (sitl.px4_offboard_port, sitl.gcs_port, sitl.truth_port) == (14580 + n, 18570 + n, 19410 + n)
    assert sitl.links["Onboard"] == (14580 + n, sitl.ports.offboard_client)
    assert sitl.links["Custom"] == (19450 + n, 19410 + n)
    assert sitl.client_url == f"udpout:127.0.0.1:{14580 + n}" and sitl.truth_url == f"udpin:127.0.0.1:{19410 + n}"
    assert sitl.client_port and sitl.listen_url == f"udpin:127.0.0.1:{sitl.client_port}"
    assert not ports_free(sitl.ports.bound)
    hb = _heartbeat(sitl)
    assert hb is not None and hb.get_srcSystem() == n + 1 and hb.type == 2      # MAV_SYS_ID N+1, a quadrotor
    assert os.path.exists(f"/tmp/px4_lock-{n}")
    assert sitl.ulogs() and sitl.ulogs()[0].suffix == ".ulg"                    # the logger starts at boot
    pid = sitl.pid
    t1 = time.monotonic()
    code = sitl.stop()
    print(f"stopped in {time.monotonic() - t1:.2f} s with status {code}; whole test {time.monotonic() - t0:.1f} s")
    assert _gone(pid) and not sitl.running
    assert ports_free(sitl.ports.bound)
    assert not os.path.exists(f"/tmp/px4_lock-{n}") and not os.path.exists(f"/tmp/px4-sock-{n}")
    assert sitl.stop() == code                                                  # twice is harmless


@px4
def test_two_instances_at_once(px4_sitl):
    a, b = px4_sitl.new(speed_factor=3.0), px4_sitl.new(speed_factor=3.0)
    a.start()
    b.start()
    assert a.instance != b.instance and a.running and b.running
    ha, hb = _heartbeat(a), _heartbeat(b)
    print(f"\ninstances {a.instance} and {b.instance}: heartbeats from systems {ha.get_srcSystem()}, "
          f"{hb.get_srcSystem()}; both send offboard to {a.offboard_port} until a client talks")
    assert (ha.get_srcSystem(), hb.get_srcSystem()) == (a.sys_id, b.sys_id)
    ta, tb = Px4Truth(a.truth_port).wait(), Px4Truth(b.truth_port).wait()
    try:
        assert (ta.sysid, tb.sysid) == (a.sys_id, b.sys_id)
    finally:
        ta.close()
        tb.close()
    b.stop()
    assert a.running and _heartbeat(a) is not None                              # one stopping leaves the other


@px4
def test_the_offboard_link_streams_to_its_first_client_only(px4_sitl):
    """What client_port is for: PX4 keeps the first address that talks to it."""
    sitl = px4_sitl(speed_factor=3.0, client_port=None)
    first, second = Px4Client(sitl.client_url), Px4Client(sitl.client_url)
    try:
        assert first.first("HEARTBEAT", 10) is not None
        assert second.first("HEARTBEAT", 3) is None
    finally:
        first.close()
        second.close()


@px4
def test_speed_factor_is_seen_in_vehicle_time(px4_sitl):
    sitl = px4_sitl(speed_factor=3.0)
    c = Px4Client(sitl.listen_url)
    try:
        stamps = [(t, m.time_boot_ms) for t, m in c.messages(4.0) if m.get_type() == "ATTITUDE"]
    finally:
        c.close()
    stamps = [s for s in stamps if s[0] > stamps[0][0] + 0.5]                    # once it streams to us
    (w0, v0), (w1, v1) = stamps[0], stamps[-1]
    ratio = (v1 - v0) * 1e-3 / (w1 - w0)
    print(f"\nspeed factor 3: {(v1 - v0) * 1e-3:.2f} s of vehicle time in {w1 - w0:.2f} s wall: {ratio:.2f}x "
          f"({len(stamps)} ATTITUDE)")
    assert 2.2 < ratio < 3.3


@px4
def test_parameters_at_start(px4_sitl):
    sitl = px4_sitl(speed_factor=3.0, params={"EKF2_GPS_DELAY": 150, "COM_ARM_WO_GPS": 0, "SIH_MASS": 1.25})
    c = Px4Client(sitl.listen_url)
    try:
        got = {name: c.param(name, sitl.sys_id) for name in ("EKF2_GPS_DELAY", "COM_ARM_WO_GPS", "SIH_MASS")}
    finally:
        c.close()
    print("\n" + ", ".join(f"{k} = {m.param_value:g}" for k, m in got.items()))
    assert got["EKF2_GPS_DELAY"].param_value == pytest.approx(150.0)
    assert got["SIH_MASS"].param_value == pytest.approx(1.25)
    # an INT32 parameter: PARAM_VALUE carries its bits in the float (PX4's bytewise encoding)
    import struct
    raw = struct.unpack("<i", struct.pack("<f", got["COM_ARM_WO_GPS"].param_value))[0]
    assert got["COM_ARM_WO_GPS"].param_type == 6 and raw == 0
    shown = sitl.shell("param", "show", "EKF2_GPS_DELAY")                       # the px4 shell client works too
    assert shown.returncode == 0 and re.search(r"EKF2_GPS_DELAY.*: 150", shown.stdout), shown.stdout


@px4
def test_an_unknown_parameter_is_an_error(px4_sitl):
    sitl = px4_sitl.new(speed_factor=3.0, params={"NO_SUCH_PARAM": 1})
    with pytest.raises(Px4SitlError, match="has no parameter NO_SUCH_PARAM") as e:
        sitl.start()
    assert not sitl.running and "\n" not in str(e.value)


@px4
def test_a_killed_instance_leaves_a_stale_lock_that_does_not_block_a_restart(px4_sitl):
    first = px4_sitl(speed_factor=3.0)
    n = first.instance
    os.killpg(first.pid, signal.SIGKILL)                                         # no chance to clean up
    first.proc.wait(5)
    assert os.path.exists(f"/tmp/px4_lock-{n}") and os.path.exists(f"/tmp/px4-sock-{n}")
    again = Px4Sitl(first.build_dir, first.workdir, instance=n, speed_factor=3.0,
                    client_port=0).start()          # the same directory too
    try:
        assert again.running and _heartbeat(again) is not None
        with pytest.raises(Px4SitlError, match=f"instance {n} is in use by a running PX4 \\(PID {again.pid}\\)"):
            Px4Sitl(first.build_dir, first.workdir.parent / "other", instance=n).start()
        assert again.running
    finally:
        again.stop()
    first.stop()


@px4
def test_a_port_held_by_another_program_is_an_error(px4_sitl):
    import socket
    sitl = px4_sitl.new(speed_factor=3.0)
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", sitl.ports.truth_px4))
    try:
        with pytest.raises(Px4SitlError, match="could not bind a UDP port") as e:
            sitl.start()
    finally:
        holder.close()
    print(f"\n{e.value}")
    assert not sitl.running and _gone(sitl.pid) and "bind failed" in sitl.console()


@px4
def test_not_ready_in_time_stops_px4_and_shows_its_console(px4_sitl):
    sitl = px4_sitl.new(ready_timeout_s=0.3)
    with pytest.raises(Px4SitlError, match=r"not ready for takeoff after 0.3 s; console .*px4.log") as e:
        sitl.start()
    assert not sitl.running and _gone(sitl.pid) and e.value.console_tail


@px4
def test_mavctl_px4_run(tmp_path):
    from conftest import _free_instance, _px4_live, px4_build_dir
    build = px4_build_dir()
    n = _free_instance()
    proc = subprocess.Popen([sys.executable, "-m", "mavctl", "px4", "run", "--px4-dir", build, "--instance", str(n),
                             "--speed", "2", "--workdir", str(tmp_path / "w"), "--param", "COM_ARM_WO_GPS=0",
                             "--client-port", "0"],
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        lines = []
        end = time.monotonic() + 60
        while time.monotonic() < end:
            line = proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if "Ctrl-C stops PX4" in line:
                break
        out = "".join(lines)
        print("\n" + out)
        pid = int(re.search(r"PID (\d+)", out).group(1))
        assert f"udpin:127.0.0.1:{19410 + n}" in out and "COM_ARM_WO_GPS=0" in out
        url = re.search(r"mavctl fly --connect (udpin:127.0.0.1:\d+)", out).group(1)
        c = Px4Client(url)
        try:
            hb = c.first("HEARTBEAT", 10, lambda m: m.autopilot == 12)
        finally:
            c.close()
        assert not _gone(pid) and hb is not None and hb.get_srcSystem() == n + 1
        proc.send_signal(signal.SIGTERM)
        rest, err = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
        _px4_live.discard(n)
    assert proc.returncode == 0, err
    assert f"stopped PX4 (PID {pid}" in rest and _gone(pid) and ports_free(Ports(n).bound)


# --------------------------------------------------------------------------- no PX4 needed

def test_bad_build_dirs(tmp_path):
    with pytest.raises(Px4BuildDirError, match="no such directory"):
        check_build_dir(tmp_path / "nowhere")
    with pytest.raises(Px4BuildDirError, match="no bin/px4"):
        check_build_dir(tmp_path)
    (tmp_path / "bin").mkdir()
    (tmp_path / "bin" / "px4").write_text("")
    with pytest.raises(Px4BuildDirError, match="not executable"):
        check_build_dir(tmp_path)
    (tmp_path / "bin" / "px4").chmod(0o755)
    with pytest.raises(Px4BuildDirError, match="no etc/init.d-posix/rcS"):
        check_build_dir(tmp_path)
    (tmp_path / "etc" / "init.d-posix").mkdir(parents=True)
    (tmp_path / "etc" / "init.d-posix" / "rcS").write_text("")
    with pytest.raises(Px4BuildDirError, match="no bin/px4-<module>"):
        check_build_dir(tmp_path)
    (tmp_path / "bin" / "px4-commander").symlink_to("px4")
    assert check_build_dir(tmp_path) == tmp_path.resolve()
    for kw, what in (({"instance": -1}, "instance"), ({"instance": True}, "instance"),
                     ({"speed_factor": 0}, "speed factor"), ({"speed_factor": float("nan")}, "speed factor"),
                     ({"params": {"lower": 1}}, "parameter 'lower'"), ({"params": {"A": "x"}}, "not a number"),
                     ({"params": {"THIS_NAME_IS_TOO_LONG": 1}}, "at most 16"),
                     ({"params": {"A": float("inf")}}, "not finite")):
        with pytest.raises(Px4BuildDirError, match=what):
            Px4Sitl(tmp_path, **kw)
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "keep.txt").write_text("mine")
    with pytest.raises(Px4BuildDirError, match="refusing to wipe"):
        Px4Sitl(tmp_path, workdir=junk, instance=19).start()
    assert (junk / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize("argv, needle", [
    (["--px4-dir", "/no/such/px4"], "PX4 build directory '/no/such/px4': no such directory"),
    (["--px4-dir", "/"], "no bin/px4"),
    (["--px4-dir", "/", "--instance", "x"], "--instance: 'x'"),
    (["--px4-dir", "/", "--speed", "0"], "--speed: '0'"),
    (["--px4-dir", "/", "--param", "EKF2_GPS_DELAY"], "--param: 'EKF2_GPS_DELAY': expected NAME=VALUE"),
])
def test_mavctl_px4_run_bad_input_is_one_line(argv, needle):
    env = {k: v for k, v in os.environ.items() if k != "PX4_SITL_DIR"}
    r = subprocess.run([sys.executable, "-m", "mavctl", "px4", "run", *argv], cwd=ROOT, capture_output=True,
                       text=True, timeout=60, env=env)
    assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and needle in r.stderr, r.stderr
    assert "Traceback" not in r.stderr
