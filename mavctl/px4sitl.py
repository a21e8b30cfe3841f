"""Start and stop a real PX4 SITL (PX4 with its built-in SIH simulator), headless.

    with Px4Sitl("../shared/px4-sih", instance=10, speed_factor=3, client_port=0) as px4:
        px4.listen_url            # "udpin:127.0.0.1:P": what pymavlink / mavctl --connect use
        px4.client_url            # "udpout:127.0.0.1:14590": the same without a claimed port (once)
        px4.truth_url             # "udpin:127.0.0.1:19420": SIH's true state (HIL_STATE_QUATERNION)
        px4.ulogs()               # the flight logs, once there are any

A build directory is what `make px4_sitl` leaves in build/px4_sitl_default (and
what ../shared/px4-sih is): `bin/px4`, its `px4-<module>` links and `etc/`.  It
is only read (it may be read-only).  Each start lays out a clean working
directory as PX4's own launch scripts do: `bin/` with `px4` and one
`px4-<module>` link to it per module (PX4's startup script runs its modules as
those commands, found next to the binary), PX4's console in `px4.log`, and PX4
writes its parameters, dataman and `log/` (ULog files) there.  Every parameter
is PX4's default for airframe 10040 (SIH quadrotor x), except those given in
`params`: PX4's startup script (etc/init.d-posix/rcS) sets a parameter NAME from
an environment variable PX4_PARAM_NAME before the airframe's defaults and before
any module starts, so a study's EKF2_GPS_DELAY or COM_ARM_WO_GPS applies from
the first sample.

Instance N shifts every port (PX4 talks only to 127.0.0.1):

    offboard link   PX4 listens on 14580+N, sends to 14540+N (to 14549 for every N > 9)
    GCS link        PX4 listens on 18570+N, sends to 14550 (every instance)
    SIH truth       PX4 sends HIL_STATE_QUATERNION from 19450+N to 19410+N (25 Hz, time_usec 0)
    MAV_SYS_ID      N+1

PX4 streams to the first address that sends it a datagram on a link, and keeps
it for as long as it runs (seen on this build): a client that talks first
(`udpout:127.0.0.1:14580+N`, which sends our HEARTBEAT at once) needs no port
of its own, but only the first such client of a start is heard.  With
`client_port` (0: a free one) the launcher claims the offboard link for that
port once PX4 is ready, so that any number of clients, one after another, can
listen there (`listen_url`): that is also how several PX4s with N > 9, which
all send to 14549 at first, are told apart.  PX4 also keeps a lock file and a
socket per instance in /tmp (`px4_lock-N`, `px4-sock-N`).

Nothing here knows about control laws; this module needs only the standard
library.
"""

from __future__ import annotations

import fcntl
import os
import re
import shutil
import signal
import socket
import struct
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

__all__ = ["Px4Sitl", "Px4SitlError", "Px4BuildDirError", "Ports", "check_build_dir", "PX4_TMP_DIR",
           "HOME_LAT_DEG", "HOME_LON_DEG", "HOME_ALT_M"]

# PX4's posix daemon keeps its per-instance lock and socket here (a fixed path
# in PX4: platforms/posix/src/px4/common/px4_daemon; the binary has "/tmp/px4-sock-")
PX4_TMP_DIR = "/tmp"
AIRFRAME = 10040                    # SIH quadrotor x (ROMFS init.d-posix/airframes/10040_sihsim_quadx)
READY_TEXT = "Ready for takeoff"    # commander, once the preflight checks pass (EKF2 converged)
BIND_FAILED_TEXT = "bind failed"    # mavlink: "WARN [mavlink] bind failed: Address already in use"
CONSOLE = "px4.log"
# SIH's home (PX4's defaults SIH_LOC_LAT0, SIH_LOC_LON0, SIH_LOC_H0 in this build)
HOME_LAT_DEG, HOME_LON_DEG, HOME_ALT_M = 47.397742, 8.545594, 489.4

_PARAM_NAME = re.compile(r"[A-Z][A-Z0-9_]{0,15}")
_ANSI = re.compile(r"\x1b\[[0-9;]*m")
_MAVLINK_LINE = re.compile(r"\[mavlink\] mode: (\w+), data rate: \d+ B/s on udp port (\d+) remote port (\d+)")


class Px4SitlError(RuntimeError):
    """PX4 did not start (or stop) as asked; str() is one line, .console_tail
    the last lines of PX4's console (may be empty)."""

    def __init__(self, message: str, console_tail: str = ""):
        super().__init__(message)
        self.console_tail = console_tail


class Px4BuildDirError(Px4SitlError, ValueError):
    """Bad input: the build directory, instance, speed factor, a parameter or
    the working directory."""


# --------------------------------------------------------------------------- ports

@dataclass(frozen=True)
class Ports:
    """The UDP ports of PX4 SITL instance N (etc/init.d-posix/px4-rc.mavlink)."""
    instance: int

    @property
    def offboard_px4(self) -> int:          # PX4 listens (offboard / API link)
        return 14580 + self.instance

    @property
    def offboard_client(self) -> int:       # PX4 sends until a client talks to it
        return 14540 + self.instance if self.instance <= 9 else 14549

    @property
    def gcs_px4(self) -> int:
        return 18570 + self.instance

    gcs_client = 14550                      # every instance's GCS link sends here

    @property
    def truth_px4(self) -> int:             # PX4 sends SIH's truth from here
        return 19450 + self.instance

    @property
    def truth_client(self) -> int:          # ... to here
        return 19410 + self.instance

    @property
    def bound(self) -> tuple[int, ...]:
        """Every UDP port PX4 binds (GCS, offboard, payload, gimbal, SIH truth)."""
        n = self.instance
        return (18570 + n, 14580 + n, 14280 + n, 13030 + n, 19450 + n)


def check_build_dir(path) -> Path:
    """The build directory, absolute; Px4BuildDirError (one line) if it is not one."""
    if path is None or str(path).strip() == "":
        raise Px4BuildDirError("no PX4 build directory given")
    p = Path(path).expanduser()
    what = f"PX4 build directory {str(path)!r}"
    hint = "expected a `make px4_sitl` build directory (build/px4_sitl_default) with bin/px4 and etc/"
    if not p.exists():
        raise Px4BuildDirError(f"{what}: no such directory")
    if not p.is_dir():
        raise Px4BuildDirError(f"{what}: not a directory; {hint}")
    px4 = p / "bin" / "px4"
    if not px4.is_file():
        raise Px4BuildDirError(f"{what}: no bin/px4; {hint}")
    if not os.access(px4, os.X_OK):
        raise Px4BuildDirError(f"{what}: bin/px4 is not executable")
    if not (p / "etc" / "init.d-posix" / "rcS").is_file():
        raise Px4BuildDirError(f"{what}: no etc/init.d-posix/rcS (PX4's startup script); {hint}")
    if not _modules(p):
        raise Px4BuildDirError(f"{what}: no bin/px4-<module> commands beside bin/px4; {hint}")
    return p.resolve()


def _modules(build: Path) -> list[str]:
    """The px4-<module> commands of a build (links to px4 in a build tree;
    any file of that name in a copy that lost its links)."""
    return sorted(e.name for e in (build / "bin").iterdir()
                  if e.name.startswith("px4-") and not e.name.endswith(".sh"))


def _lock_holder(path: str) -> int | None:
    """The PID holding PX4's record lock on `path` (0 if held but unknown), or
    None if nobody holds it.  PX4 takes an fcntl write lock on px4_lock-N for
    as long as it runs; the kernel drops it when PX4 dies, however it dies."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        # struct flock: l_type, l_whence (short), l_start, l_len (off_t), l_pid (pid_t)
        fmt = "hhqqi4x" if struct.calcsize("P") == 8 else "hhlli"
        try:
            res = fcntl.fcntl(fd, fcntl.F_GETLK, struct.pack(fmt, fcntl.F_WRLCK, os.SEEK_SET, 0, 0, 0))
            l_type, _, _, _, pid = struct.unpack(fmt, res)
            return None if l_type == fcntl.F_UNLCK else pid
        except OSError:
            return 0
    finally:
        os.close(fd)


def _tail(text: str, n: int = 8) -> str:
    lines = [ln.rstrip() for ln in _ANSI.sub("", text).splitlines() if ln.strip()]
    return "\n".join(lines[-n:])


def _port_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()


# --------------------------------------------------------------------------- the launcher

class Px4Sitl:
    """One PX4 SITL process (SIH quadrotor x).  start() returns once PX4 says
    "Ready for takeoff!"; stop() ends it by its PID (and its process group)."""

    def __init__(self, build_dir, workdir=None, instance: int = 0, speed_factor: float = 1.0,
                 ready_timeout_s: float = 60.0, env: dict | None = None, params: dict | None = None,
                 stop_timeout_s: float = 5.0, client_port: int | None = None):
        self.build_dir = check_build_dir(build_dir)
        if isinstance(instance, bool) or not isinstance(instance, int) or not 0 <= instance <= 255:
            raise Px4BuildDirError(f"PX4 instance {instance!r}: an integer 0..255 (MAV_SYS_ID is N+1)")
        try:
            speed = float(speed_factor)
        except (TypeError, ValueError):
            raise Px4BuildDirError(f"PX4 speed factor {speed_factor!r}: not a number") from None
        if not 0.01 <= speed <= 100.0:        # not NaN either
            raise Px4BuildDirError(f"PX4 speed factor {speed_factor!r}: outside 0.01..100")
        if not float(ready_timeout_s) > 0:
            raise Px4BuildDirError(f"ready timeout {ready_timeout_s!r}: must be positive")
        self.instance = instance
        self.speed_factor = speed
        self.ready_timeout_s = float(ready_timeout_s)
        self.stop_timeout_s = float(stop_timeout_s)
        self.env = dict(env or {})
        self.params = {str(k): self._param_value(k, v) for k, v in (params or {}).items()}
        if client_port is not None and (isinstance(client_port, bool) or not isinstance(client_port, int)
                                        or not 0 <= client_port <= 65535 or client_port == Ports.gcs_client):
            raise Px4BuildDirError(f"client port {client_port!r}: 1..65535 but not 14550 (0: a free one)")
        self.ports = Ports(instance)
        self._want_client_port = client_port
        self.client_port: int | None = None             # the port PX4's offboard link streams to, once claimed
        self._given_workdir = workdir
        self.workdir: Path | None = Path(workdir).expanduser().absolute() if workdir is not None else None
        self.proc: subprocess.Popen | None = None
        self._console = None
        self.links: dict[str, tuple[int, int]] = {}    # mode -> (PX4's port, remote port), from the console
        self.ready_after_s: float | None = None

    @staticmethod
    def _param_value(name, value) -> str:
        if not isinstance(name, str) or not _PARAM_NAME.fullmatch(name):
            raise Px4BuildDirError(f"PX4 parameter {name!r}: a name of capitals, digits and _, "
                                   "at most 16 characters")
        if isinstance(value, bool):
            return "1" if value else "0"
        if isinstance(value, (int, float)):
            if value != value or value in (float("inf"), float("-inf")):
                raise Px4BuildDirError(f"PX4 parameter {name}: {value!r} is not finite")
            return repr(value) if isinstance(value, float) else str(value)
        text = str(value).strip()
        try:
            x = float(text)
        except ValueError:
            raise Px4BuildDirError(f"PX4 parameter {name}: {value!r} is not a number") from None
        if x != x or x in (float("inf"), float("-inf")):
            raise Px4BuildDirError(f"PX4 parameter {name}: {value!r} is not finite")
        return text

    # ------------------------------------------------------------ what a client uses
    @property
    def sys_id(self) -> int:
        return self.instance + 1

    @property
    def pid(self) -> int | None:
        return self.proc.pid if self.proc is not None else None

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    @property
    def offboard_port(self) -> int:
        """Where PX4's offboard link sends until a client talks to it (14540+N; 14549 for N > 9)."""
        return self.links.get("Onboard", (0, self.ports.offboard_client))[1] if self.links else \
            self.ports.offboard_client

    @property
    def px4_offboard_port(self) -> int:
        """Where PX4 listens for an offboard client (14580+N)."""
        return self.ports.offboard_px4

    @property
    def gcs_port(self) -> int:
        """Where PX4 listens for a ground station (18570+N); it sends to 14550."""
        return self.ports.gcs_px4

    @property
    def truth_port(self) -> int:
        """Where SIH's truth (HIL_STATE_QUATERNION) arrives (19410+N)."""
        return self.ports.truth_client

    @property
    def client_url(self) -> str:
        """pymavlink / `mavctl --connect` string of the offboard link that talks
        first: works for every instance and needs no fixed port of the client's."""
        return f"udpout:127.0.0.1:{self.ports.offboard_px4}"

    @property
    def listen_url(self) -> str:
        """The client string that waits for PX4 to talk: udpin on the port
        claimed at start (client_port), else where PX4 sends by itself (14540+N,
        or 14549 for N > 9, which every such instance shares).  Any number of
        clients, one after another, may listen there."""
        return f"udpin:127.0.0.1:{self.client_port or self.offboard_port}"

    @property
    def mavsdk_listen_url(self) -> str:
        return f"udpin://127.0.0.1:{self.client_port or self.offboard_port}"

    @property
    def mavsdk_url(self) -> str:
        """MAVSDK's URL of the offboard link (it talks first too)."""
        return f"udpout://127.0.0.1:{self.ports.offboard_px4}"

    @property
    def truth_url(self) -> str:
        return f"udpin:127.0.0.1:{self.ports.truth_client}"

    @property
    def console_path(self) -> Path | None:
        return self.workdir / CONSOLE if self.workdir is not None else None

    def console(self) -> str:
        """PX4's console so far ("" before a start)."""
        try:
            return self.console_path.read_text(errors="replace") if self.console_path else ""
        except OSError:
            return ""

    def ulogs(self) -> list[Path]:
        """PX4's flight logs (.ulg) under workdir/log, oldest first."""
        if self.workdir is None or not (self.workdir / "log").is_dir():
            return []
        return sorted((self.workdir / "log").rglob("*.ulg"), key=lambda p: (p.stat().st_mtime, str(p)))

    def describe(self) -> str:
        """The ports and connection strings, a few lines."""
        p = self.ports
        return "\n".join([
            f"PX4 SITL instance {self.instance} (MAV_SYS_ID {self.sys_id}), SIH quadrotor x, "
            f"speed factor {self.speed_factor:g}, PID {self.pid}",
            f"  offboard link: PX4 listens on {p.offboard_px4}, sends to {self.offboard_port} until a client "
            f"talks to it",
            f"  GCS link:      PX4 listens on {p.gcs_px4}, sends to {p.gcs_client}",
            f"  SIH truth:     HIL_STATE_QUATERNION to {p.truth_client} (25 Hz)",
            (f"  client:        --connect {self.listen_url}   (PX4 streams to {self.client_port}, claimed at start; "
             f"MAVSDK: {self.mavsdk_listen_url})" if self.client_port else
             f"  client:        --connect {self.client_url}   (or {self.listen_url}; MAVSDK: {self.mavsdk_url})"),
            f"  truth:         {self.truth_url}",
            f"  console:       {self.console_path}",
            f"  flight logs:   {self.workdir / 'log'}",
        ])

    # ------------------------------------------------------------ start
    def _lock_path(self) -> str:
        return os.path.join(PX4_TMP_DIR, f"px4_lock-{self.instance}")

    def _sock_path(self) -> str:
        return os.path.join(PX4_TMP_DIR, f"px4-sock-{self.instance}")

    def _clear_stale(self) -> None:
        """A lock file and socket of this instance whose PX4 is gone are removed;
        a PX4 that still runs with this instance number is an error."""
        holder = _lock_holder(self._lock_path())
        if holder is not None:
            who = f" (PID {holder})" if holder else ""
            raise Px4SitlError(f"PX4 instance {self.instance} is in use by a running PX4{who}: "
                               f"{self._lock_path()} is locked; use another instance number")
        for path in (self._lock_path(), self._sock_path()):
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass
            except OSError as e:
                raise Px4SitlError(f"cannot remove PX4's stale {path}: {e.strerror}") from None

    def _prepare_workdir(self) -> None:
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix=f"px4sitl-{self.instance}-"))
        w = self.workdir
        if w.exists() and not w.is_dir():
            raise Px4BuildDirError(f"PX4 working directory {str(w)!r} is not a directory")
        if w.is_dir() and any(w.iterdir()) and not (w / CONSOLE).exists():
            raise Px4BuildDirError(f"refusing to wipe PX4 working directory {str(w)!r}: it is not empty "
                                   f"and holds no earlier PX4 run ({CONSOLE})")
        if w.resolve() == self.build_dir or self.build_dir in w.resolve().parents:
            raise Px4BuildDirError(f"PX4 working directory {str(w)!r} is inside the build directory")
        if w.exists():
            shutil.rmtree(w)
        (w / "bin").mkdir(parents=True)
        src = self.build_dir / "bin"
        os.symlink(src / "px4", w / "bin" / "px4")
        if (src / "px4-alias.sh").is_file():
            os.symlink(src / "px4-alias.sh", w / "bin" / "px4-alias.sh")
        for name in _modules(self.build_dir):
            os.symlink("px4", w / "bin" / name)

    def _environment(self) -> dict:
        env = dict(os.environ)
        for k in [k for k in env if k.startswith("PX4_PARAM_")]:
            del env[k]                               # only the parameters asked for here
        env.pop("PX4_SIM_SPEED_FACTOR", None)
        env.update(PX4_SYS_AUTOSTART=str(AIRFRAME), PX4_SIM_MODEL="sihsim_quadx", PX4_SIMULATOR="sihsim",
                   HEADLESS="1")
        if self.speed_factor != 1.0:
            env["PX4_SIM_SPEED_FACTOR"] = f"{self.speed_factor:g}"
        env.update({f"PX4_PARAM_{k}": v for k, v in self.params.items()})
        env.update({str(k): str(v) for k, v in self.env.items()})
        return env

    def start(self) -> "Px4Sitl":
        """Start PX4; return once it is ready for takeoff.  Raises Px4SitlError
        (with the last lines of its console) when it exits, cannot bind a port
        or is not ready within ready_timeout_s; PX4 is stopped then."""
        if self.running:
            raise Px4SitlError(f"PX4 instance {self.instance} is already running (PID {self.pid})")
        self._clear_stale()
        self._prepare_workdir()
        w = self.workdir
        self.links = {}
        self.client_port = None
        self._console = open(w / CONSOLE, "wb")
        t0 = time.monotonic()
        try:
            self.proc = subprocess.Popen(
                [str(w / "bin" / "px4"), "-d", "-i", str(self.instance), "-w", str(w), str(self.build_dir / "etc")],
                cwd=w, env=self._environment(), stdin=subprocess.DEVNULL, stdout=self._console,
                stderr=subprocess.STDOUT, start_new_session=True)
        except OSError as e:
            self._close_console()
            raise Px4SitlError(f"cannot run {w / 'bin' / 'px4'}: {e.strerror}") from None
        try:
            self._wait_ready(t0)
        except BaseException:
            self.stop()
            raise
        if self._want_client_port is not None:
            try:
                self._claim(self._want_client_port)
            except BaseException:
                self.stop()
                raise
        self.ready_after_s = time.monotonic() - t0
        return self

    def _claim(self, port: int, timeout_s: float = 5.0) -> None:
        """Make PX4's offboard link stream to 127.0.0.1:port (0: a free port).
        PX4 takes the address of the first datagram it receives on a link as its
        partner there, for as long as it runs (seen on this build: a client on
        another port afterwards hears nothing); one byte that is no MAVLink, which
        its parser drops, is enough.  Confirmed by the first datagram back."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            try:
                s.bind(("127.0.0.1", port))
            except OSError as e:
                raise Px4SitlError(f"cannot claim PX4's offboard link for 127.0.0.1:{port}: {e.strerror}") from None
            s.settimeout(0.2)
            end = time.monotonic() + timeout_s
            while True:
                s.sendto(b"\0", ("127.0.0.1", self.ports.offboard_px4))
                try:
                    s.recv(65536)
                    break
                except (socket.timeout, ConnectionRefusedError):
                    if time.monotonic() > end:
                        raise self._fail(f"sent nothing to 127.0.0.1:{s.getsockname()[1]} within {timeout_s:g} s "
                                         "of being asked (another client talked to it first?)") from None
            self.client_port = s.getsockname()[1]
        finally:
            s.close()

    def _fail(self, why: str) -> Px4SitlError:
        tail = _tail(self.console())
        shown = " | ".join(tail.splitlines()[-4:])
        return Px4SitlError(f"PX4 instance {self.instance} {why}; console {self.console_path}"
                            + (f": ... {shown}" if shown else ""), tail)

    def _wait_ready(self, t0: float) -> None:
        deadline = t0 + self.ready_timeout_s
        while True:
            text = self.console()
            self._read_links(text)
            if BIND_FAILED_TEXT in text:
                raise self._fail("could not bind a UDP port (another program holds one of "
                                 f"{', '.join(map(str, self.ports.bound))}?); use another instance")
            if "already running for instance" in text:
                raise self._fail("is in use by another PX4")
            code = self.proc.poll()
            if code is not None:
                raise self._fail(f"exited during startup (status {code})")
            if READY_TEXT in text:
                self._check_params(text)
                return
            if time.monotonic() > deadline:
                raise self._fail(f"not ready for takeoff after {self.ready_timeout_s:g} s")
            time.sleep(0.05)

    def _read_links(self, text: str) -> None:
        for mode, local, remote in _MAVLINK_LINE.findall(_ANSI.sub("", text)):
            if int(local) == self.ports.offboard_px4:
                self.links["Onboard"] = (int(local), int(remote))
            else:
                self.links.setdefault(mode, (int(local), int(remote)))

    def _check_params(self, text: str) -> None:
        for name in self.params:
            if f"Parameter {name} not found" in text:
                raise self._fail(f"has no parameter {name}")

    # ------------------------------------------------------------ the px4 shell
    def shell(self, module: str, *args: str, timeout_s: float = 10.0) -> subprocess.CompletedProcess:
        """Run `px4-<module> --instance N args...` against the running PX4
        (e.g. shell("param", "show", "SIH_MASS")); its output is text in .stdout."""
        if not self.running:
            raise Px4SitlError(f"PX4 instance {self.instance} is not running")
        cmd = self.workdir / "bin" / f"px4-{module}"
        if not re.fullmatch(r"[a-z0-9_]+", module) or not cmd.exists():
            raise Px4BuildDirError(f"this PX4 build has no module {module!r}")
        return subprocess.run([str(cmd), "--instance", str(self.instance), *map(str, args)], cwd=self.workdir,
                              capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL)

    # ------------------------------------------------------------ stop
    def stop(self) -> int | None:
        """SIGTERM to PX4 and its process group, wait, then SIGKILL; returns its
        exit status (None if it was never started).  Leaves no lock or socket."""
        proc = self.proc
        if proc is None:
            return None
        if proc.poll() is None:
            self._signal(proc.pid, signal.SIGTERM)
            try:
                proc.wait(self.stop_timeout_s)
            except subprocess.TimeoutExpired:
                self._signal(proc.pid, signal.SIGKILL)
                proc.wait(5.0)
        else:
            self._signal(proc.pid, signal.SIGKILL)   # what of its group is left (its shells), if any
        self._close_console()
        if _lock_holder(self._lock_path()) is None:
            for path in (self._lock_path(), self._sock_path()):
                try:
                    os.unlink(path)
                except OSError:
                    pass
        return proc.returncode

    @staticmethod
    def _signal(pid: int, sig: int) -> None:
        """PX4 was started in a session of its own: its PID is its process
        group's, which holds the shells and px4-<module> clients it runs."""
        try:
            os.killpg(pid, sig)
        except ProcessLookupError:
            pass

    def _close_console(self) -> None:
        if self._console is not None:
            self._console.close()
            self._console = None

    def __enter__(self) -> "Px4Sitl":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def __del__(self):
        try:
            if self.running:
                self.stop()
        except Exception:
            pass

    def __repr__(self) -> str:
        state = f"PID {self.pid}" if self.running else "stopped"
        return f"Px4Sitl({str(self.build_dir)!r}, instance={self.instance}, {state})"


def ports_free(ports) -> bool:
    """Whether every one of these UDP ports on 127.0.0.1 can be bound."""
    return all(_port_free(p) for p in ports)
