"""A fault-injecting UDP relay between a MAVLink client and a vehicle.

    python -m mavctl.relay --listen HOST:PORT --vehicle HOST:PORT [faults] [--seed N] [--stats FILE]

The relay binds `--listen` (the address the client talks to) and forwards every
datagram from there to `--vehicle` through a second socket (`--vehicle-bind`,
default any free port); what comes back on that socket goes to whichever client
address last sent a datagram (or `--client` until one has).  Datagrams are
opaque bytes: nothing is parsed, so corrupted bytes arrive corrupted.

Faults, per direction (`--up-X` client -> vehicle, `--down-X` vehicle -> client;
the plain `--X` sets both, a per-direction option overrides it):

    --drop P            discard the datagram
    --duplicate P       send it twice
    --reorder P         hold it back and release it right after the next datagram
                        that goes out (or after --reorder-hold MS, default 500)
    --corrupt P         XOR 1-3 distinct random bytes with a non-zero value (length kept)
    --delay MS --jitter MS [--jitter-dist uniform|gaussian]
                        delay each datagram by MS + jitter, never below 0 (uniform
                        on [-J, +J], or gaussian with sigma J); a datagram never
                        overtakes an earlier one unless --allow-overtake
    --cut START:DURATION
                        nothing passes from START to START+DURATION s after the
                        relay started (repeatable; --up-cut/--down-cut: one way)

All random draws come from numpy generators seeded from `--seed` (one per
direction, spawned from one SeedSequence), and every datagram consumes the same
number of draws whatever happens to it, so the same seed and the same datagram
sequence give the same faults.  Per datagram, in this order: cut window, drop,
corrupt, duplicate, reorder, delay.

Counters per direction (received, forwarded, dropped, duplicated, reordered,
corrupted, cut, plus unroutable, send_errors and pending) are printed as one
JSON line on stdout on exit (SIGINT/SIGTERM end the relay with status 0) and,
with `--stats FILE`, written to FILE every second and on exit.  They satisfy
received + duplicated = forwarded + dropped + cut + unroutable + send_errors + pending.

Bad arguments give one line on stderr naming the option and exit status 2.

In process: `Relay(RelayConfig(...))` binds at once; `.start()` runs it in a
thread, `.stop()` ends it, `.stats` is a snapshot of the counters.  The CLI is
`add_arguments(parser)` + `run(args)` so that `mavctl relay` can reuse it.
"""

from __future__ import annotations

import argparse
import heapq
import json
import logging
import math
import os
import select
import signal
import socket
import sys
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np

log = logging.getLogger("mavctl.relay")

PROG = "mavctl relay"
UP, DOWN = "up", "down"
DIRECTIONS = (UP, DOWN)
COUNTERS = ("received", "forwarded", "dropped", "duplicated", "reordered", "corrupted", "cut",
            "unroutable", "send_errors")
JITTER_DISTS = ("uniform", "gaussian")
RECV_MAX = 65535
SOCKET_BUFFER = 4 << 20           # ask for 4 MiB receive/send buffers (the kernel may give less)
BURST = 256                       # datagrams read from one socket before looking at the others


class RelayConfigError(ValueError):
    """A bad relay setting; str() is one line naming it."""


# --------------------------------------------------------------------------- configuration

def _check_probability(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise RelayConfigError(f"{name}: {v!r} is not a probability in [0, 1]")
    return v


def _check_nonneg(name: str, v: float) -> float:
    v = float(v)
    if not math.isfinite(v) or v < 0.0:
        raise RelayConfigError(f"{name}: {v!r} must be finite and >= 0")
    return v


@dataclass(frozen=True)
class Faults:
    """The faults of one direction.  Times in ms except cut windows (s since start)."""

    drop: float = 0.0
    duplicate: float = 0.0
    reorder: float = 0.0
    corrupt: float = 0.0
    delay_ms: float = 0.0
    jitter_ms: float = 0.0
    jitter_dist: str = "uniform"
    allow_overtake: bool = False
    reorder_hold_ms: float = 500.0
    cuts: tuple = ()                  # ((start_s, duration_s), ...)

    def __post_init__(self):
        for name in ("drop", "duplicate", "reorder", "corrupt"):
            object.__setattr__(self, name, _check_probability(name, getattr(self, name)))
        for name in ("delay_ms", "jitter_ms", "reorder_hold_ms"):
            object.__setattr__(self, name, _check_nonneg(name, getattr(self, name)))
        if self.jitter_dist not in JITTER_DISTS:
            raise RelayConfigError(f"jitter_dist: {self.jitter_dist!r} is not one of {', '.join(JITTER_DISTS)}")
        cuts = []
        for c in self.cuts:
            try:
                start, duration = (float(x) for x in c)
            except (TypeError, ValueError):
                raise RelayConfigError(f"cut: {c!r} is not (start_s, duration_s)") from None
            if not (math.isfinite(start) and math.isfinite(duration)) or start < 0 or duration <= 0:
                raise RelayConfigError(f"cut: {c!r} needs start >= 0 and duration > 0, both finite")
            cuts.append((start, duration))
        object.__setattr__(self, "cuts", tuple(sorted(cuts)))
        object.__setattr__(self, "allow_overtake", bool(self.allow_overtake))

    def in_cut(self, t_since_start: float) -> bool:
        return any(s <= t_since_start < s + d for s, d in self.cuts)


@dataclass
class RelayConfig:
    listen: tuple                      # (host, port); port 0 = any free port
    vehicle: tuple                     # (host, port) the vehicle listens on
    vehicle_bind: tuple | None = None  # own address towards the vehicle (default: any free port)
    client: tuple | None = None        # where vehicle datagrams go before the client has talked
    up: Faults = field(default_factory=Faults)
    down: Faults = field(default_factory=Faults)
    seed: int | None = None
    stats_path: str | None = None
    stats_interval_s: float = 1.0
    duration_s: float | None = None    # stop by itself after this many seconds

    def __post_init__(self):
        if self.seed is not None and (int(self.seed) != self.seed or self.seed < 0):
            raise RelayConfigError(f"seed: {self.seed!r} must be an integer >= 0")
        if not (math.isfinite(self.stats_interval_s) and self.stats_interval_s > 0):
            raise RelayConfigError(f"stats_interval_s: {self.stats_interval_s!r} must be > 0")
        if self.duration_s is not None and not (math.isfinite(self.duration_s) and self.duration_s > 0):
            raise RelayConfigError(f"duration_s: {self.duration_s!r} must be finite and > 0")


# --------------------------------------------------------------------------- the fault pipeline (no sockets)

class Pipeline:
    """The faults of one direction: datagrams in, (release_time, bytes) out.

    Pure apart from its generator: time is an argument.  Every datagram draws
    exactly N_UNIFORM uniforms and 2 normals, whatever happens to it.
    """

    N_UNIFORM = 13     # drop, corrupt, duplicate, reorder, n_bytes, 3 positions, 3 xor values, 2 jitter

    def __init__(self, faults: Faults, rng: np.random.Generator):
        self.f = faults
        self.rng = rng
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.last_release = -math.inf          # keeps order when overtaking is not allowed
        self.held = None                       # (deadline, [(own_release, bytes), ...])

    # -- helpers
    def _delay_s(self, u: float, z: float) -> float:
        f = self.f
        if f.jitter_ms == 0.0:
            d = f.delay_ms
        elif f.jitter_dist == "gaussian":
            d = f.delay_ms + f.jitter_ms * z
        else:
            d = f.delay_ms + f.jitter_ms * (2.0 * u - 1.0)
        return max(0.0, d) * 1e-3

    @staticmethod
    def _corrupt(data: bytes, u_n: float, u_pos, u_xor) -> bytes:
        n = len(data)
        k = min(n, 1 + min(2, int(u_n * 3)))
        out = bytearray(data)
        chosen: list[int] = []
        for i in range(k):                     # k distinct positions, without replacement
            idx = min(int(u_pos[i] * (n - i)), n - i - 1)
            for c in sorted(chosen):
                if idx >= c:
                    idx += 1
            chosen.append(idx)
            out[idx] ^= 1 + min(254, int(u_xor[i] * 255))     # 1..255: the byte always changes
        return bytes(out)

    def _order(self, release: float) -> float:
        if not self.f.allow_overtake:
            release = max(release, self.last_release)
        self.last_release = max(self.last_release, release)
        return release

    # -- the pipeline
    def on_datagram(self, now: float, data: bytes, in_cut: bool = False) -> list:
        """One datagram received at `now`; returns [(release_time, bytes), ...] to schedule."""
        f, c = self.f, self.counts
        u = self.rng.random(self.N_UNIFORM)
        z = self.rng.standard_normal(2)
        c["received"] += 1
        if in_cut:
            c["cut"] += 1
            return []
        if u[0] < f.drop:
            c["dropped"] += 1
            return []
        if u[1] < f.corrupt and data:
            data = self._corrupt(data, u[4], u[5:8], u[8:11])
            c["corrupted"] += 1
        copies = [(now + self._delay_s(u[11], z[0]), data)]
        if u[2] < f.duplicate:
            copies.append((now + self._delay_s(u[12], z[1]), data))
            c["duplicated"] += 1
        if u[3] < f.reorder and self.held is None:
            self.held = (now + f.reorder_hold_ms * 1e-3, copies)
            c["reordered"] += 1
            return []
        out = [(self._order(r), d) for r, d in copies]
        if self.held is not None:              # the held one goes right after this one
            after = out[-1][0]
            _, held = self.held
            self.held = None
            out += [(self._order(max(r, after)), d) for r, d in held]
        return out

    def expire(self, now: float) -> list:
        """Release a held datagram whose hold time is over (no next datagram came)."""
        if self.held is None or now < self.held[0]:
            return []
        _, held = self.held
        self.held = None
        return [(self._order(max(r, now)), d) for r, d in held]

    @property
    def held_deadline(self) -> float | None:
        return None if self.held is None else self.held[0]

    @property
    def held_count(self) -> int:
        return 0 if self.held is None else len(self.held[1])


def generators(seed: int | None) -> tuple[dict, int]:
    """One numpy generator per direction from one SeedSequence; also the entropy used."""
    ss = np.random.SeedSequence(seed)
    up, down = ss.spawn(2)
    return {UP: np.random.default_rng(up), DOWN: np.random.default_rng(down)}, ss.entropy


# --------------------------------------------------------------------------- the relay

def _resolve(host: str, port: int, what: str, passive: bool = False) -> tuple:
    try:
        infos = socket.getaddrinfo(host or None, port, 0, socket.SOCK_DGRAM, 0,
                                   socket.AI_PASSIVE if passive else 0)
    except socket.gaierror as e:
        raise RelayConfigError(f"{what}: cannot resolve {host!r}: {e.strerror}") from None
    infos.sort(key=lambda i: i[0] != socket.AF_INET)   # IPv4 first, as 'localhost' is usually meant
    family, _, _, _, addr = infos[0]
    return family, addr


def _udp_socket(family, bind_addr, what: str) -> socket.socket:
    s = socket.socket(family, socket.SOCK_DGRAM)
    try:
        for opt in (socket.SO_RCVBUF, socket.SO_SNDBUF):
            try:
                s.setsockopt(socket.SOL_SOCKET, opt, SOCKET_BUFFER)
            except OSError:
                pass
        s.bind(bind_addr)
    except OSError as e:
        s.close()
        raise OSError(e.errno, f"{what}: cannot bind {_fmt(bind_addr)}: {e.strerror}") from None
    s.setblocking(False)
    return s


def _fmt(addr) -> str:
    host, port = addr[0], addr[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class Relay:
    """The relay.  Binds both sockets on construction (OSError if it cannot)."""

    def __init__(self, config: RelayConfig):
        self.config = cfg = config
        rngs, self.seed_used = generators(cfg.seed)
        self.faults = {UP: cfg.up, DOWN: cfg.down}
        self.pipes = {d: Pipeline(self.faults[d], rngs[d]) for d in DIRECTIONS}
        lfam, laddr = _resolve(cfg.listen[0], cfg.listen[1], "--listen", passive=True)
        vfam, self.vehicle_addr = _resolve(cfg.vehicle[0], cfg.vehicle[1], "--vehicle")
        if cfg.vehicle_bind is not None:
            bfam, baddr = _resolve(cfg.vehicle_bind[0], cfg.vehicle_bind[1], "--vehicle-bind", passive=True)
            if bfam != vfam:
                raise RelayConfigError("--vehicle-bind and --vehicle are not of the same address family")
        else:
            baddr = ("::", 0) if vfam == socket.AF_INET6 else ("0.0.0.0", 0)
        self.client_addr = None
        if cfg.client is not None:
            cfam, self.client_addr = _resolve(cfg.client[0], cfg.client[1], "--client")
            if cfam != lfam:
                raise RelayConfigError("--client and --listen are not of the same address family")
        self.client_sock = _udp_socket(lfam, laddr, "--listen")
        try:
            self.vehicle_sock = _udp_socket(vfam, baddr, "--vehicle-bind")
        except OSError:
            self.client_sock.close()
            raise
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._heap: list = []               # (release_time, seq, direction, bytes)
        self._seq = 0
        self._pending = {UP: 0, DOWN: 0}
        self._thread: threading.Thread | None = None
        self._closed = False
        self.started_at: float | None = None     # time.monotonic() when the loop began
        self.ended_at: float | None = None
        self.error: BaseException | None = None  # what ended run() in a thread, if anything

    # -- addresses
    @property
    def listen_address(self) -> tuple:
        return self.client_sock.getsockname()[:2]

    @property
    def vehicle_side_address(self) -> tuple:
        return self.vehicle_sock.getsockname()[:2]

    # -- stats
    @property
    def stats(self) -> dict:
        with self._lock:
            doc = {}
            for d in DIRECTIONS:
                c = dict(self.pipes[d].counts)
                c["pending"] = self._pending[d] + self.pipes[d].held_count
                doc[d] = c
        end = self.ended_at if self.ended_at is not None else time.monotonic()
        doc["elapsed_s"] = round(end - self.started_at, 3) if self.started_at is not None else 0.0
        doc["seed"] = self.seed_used
        return doc

    def _write_stats(self) -> None:
        path = self.config.stats_path
        if not path:
            return
        tmp = f"{path}.tmp{os.getpid()}"
        try:
            with open(tmp, "w") as fh:
                fh.write(json.dumps(self.stats) + "\n")
            os.replace(tmp, path)
        except OSError as e:
            log.warning("cannot write %s: %s", path, e.strerror)

    # -- control
    def start(self) -> "Relay":
        """Run the loop in a daemon thread; returns self once it is running."""
        if self._thread is not None:
            raise RuntimeError("relay already started")
        ready = threading.Event()
        self._thread = threading.Thread(target=self._thread_main, args=(ready,), name="relay", daemon=True)
        self._thread.start()
        ready.wait(5)
        return self

    def _thread_main(self, ready) -> None:
        try:
            self.run(ready)
        except BaseException as e:      # noqa: BLE001  (kept for the thread that stops us)
            self.error = e
            log.exception("relay loop failed")
            ready.set()

    def request_stop(self) -> None:
        """Ask the loop to end (safe from a signal handler or another thread)."""
        self._stop.set()
        try:
            self._wake_w.send(b"x")
        except OSError:
            pass

    def cut_now(self, duration_s: float, directions=None) -> None:
        """Cut the link from now for duration_s (both directions unless told):
        for a test that cuts when the flight has reached a point."""
        start = time.monotonic() - self.started_at
        for d in directions or DIRECTIONS:
            f = self.faults[d]
            self.faults[d] = replace(f, cuts=f.cuts + ((start, float(duration_s)),))

    def stop(self, timeout: float = 5.0) -> dict:
        """End the loop, wait for it, close the sockets; returns the final stats."""
        self.request_stop()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._thread is None or not self._thread.is_alive():
            self.close()
        return self.stats

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for s in (self.client_sock, self.vehicle_sock, self._wake_r, self._wake_w):
            s.close()

    def __enter__(self) -> "Relay":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the loop
    def _schedule(self, direction: str, items) -> None:
        for release, data in items:
            self._seq += 1
            heapq.heappush(self._heap, (release, self._seq, direction, data))
            self._pending[direction] += 1

    def _emit(self, direction: str, data: bytes) -> None:
        c = self.pipes[direction].counts
        if self.faults[direction].in_cut(time.monotonic() - self.started_at):
            c["cut"] += 1
            return
        if direction == UP:
            sock, addr = self.vehicle_sock, self.vehicle_addr
        else:
            sock, addr = self.client_sock, self.client_addr
            if addr is None:
                c["unroutable"] += 1
                return
        try:
            sock.sendto(data, addr)
        except OSError as e:
            c["send_errors"] += 1
            log.debug("%s: send to %s failed: %s", direction, _fmt(addr), e)
            return
        c["forwarded"] += 1

    def _release_due(self) -> None:
        now = time.monotonic()
        for d in DIRECTIONS:
            items = self.pipes[d].expire(now)
            if items:
                with self._lock:
                    self._schedule(d, items)
        while self._heap and self._heap[0][0] <= now:
            _, _, d, data = heapq.heappop(self._heap)
            with self._lock:
                self._pending[d] -= 1
                self._emit(d, data)

    def _receive(self, sock: socket.socket, direction: str) -> None:
        pipe, faults = self.pipes[direction], self.faults[direction]
        for _ in range(BURST):
            try:
                data, addr = sock.recvfrom(RECV_MAX)
            except (BlockingIOError, InterruptedError):
                return
            except ConnectionRefusedError:      # an ICMP port unreachable for an earlier send
                continue
            except OSError as e:
                log.debug("%s: receive failed: %s", direction, e)
                return
            now = time.monotonic()
            if direction == UP:
                self.client_addr = addr          # replies go to whoever talked last
            with self._lock:
                items = pipe.on_datagram(now, data, faults.in_cut(now - self.started_at))
                self._schedule(direction, items)
            if items and items[0][0] <= now:
                self._release_due()              # undelayed datagrams go out at once

    def _drain_wake(self) -> None:
        try:
            while self._wake_r.recv(4096):
                pass
        except (BlockingIOError, InterruptedError, OSError):
            pass

    def run(self, ready: threading.Event | None = None) -> None:
        """The loop, in the calling thread, until stop() / request_stop() or duration_s."""
        cfg = self.config
        self.started_at = time.monotonic()
        end = None if cfg.duration_s is None else self.started_at + cfg.duration_s
        next_stats = self.started_at + cfg.stats_interval_s
        self._write_stats()
        if ready is not None:
            ready.set()
        socks = {self.client_sock.fileno(): (self.client_sock, UP),
                 self.vehicle_sock.fileno(): (self.vehicle_sock, DOWN)}
        rlist = [self.client_sock, self.vehicle_sock, self._wake_r]
        try:
            while not self._stop.is_set():
                now = time.monotonic()
                if end is not None and now >= end:
                    break
                if cfg.stats_path and now >= next_stats:
                    self._write_stats()
                    next_stats += cfg.stats_interval_s * max(1, math.ceil((now - next_stats) / cfg.stats_interval_s))
                deadlines = [0.5 + now]
                if self._heap:
                    deadlines.append(self._heap[0][0])
                deadlines += [p.held_deadline for p in self.pipes.values() if p.held_deadline is not None]
                if end is not None:
                    deadlines.append(end)
                if cfg.stats_path:
                    deadlines.append(next_stats)
                timeout = max(0.0, min(deadlines) - now)
                readable, _, _ = select.select(rlist, [], [], timeout)
                for s in readable:
                    if s is self._wake_r:
                        self._drain_wake()
                    else:
                        sock, direction = socks[s.fileno()]
                        self._receive(sock, direction)
                self._release_due()
        finally:
            self.ended_at = time.monotonic()
            self._write_stats()


# --------------------------------------------------------------------------- command line

class ArgumentParser(argparse.ArgumentParser):
    """argparse with errors as one line (no usage block) and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {' '.join(str(message).split())}\n")


def one_line_errors(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give an existing parser (e.g. a `mavctl relay` subparser) one-line errors."""
    def error(message):
        parser.exit(2, f"{parser.prog}: error: {' '.join(str(message).split())}\n")
    parser.error = error
    return parser


def _float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def _probability(text: str) -> float:
    v = _float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a probability in [0, 1]")
    return v


def _milliseconds(text: str) -> float:
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} ms is negative")
    return v


def _positive(text: str) -> float:
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
    return v


def _seed(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 0")
    return v


def _cut(text: str) -> tuple:
    start, sep, duration = text.partition(":")
    if not sep:
        raise argparse.ArgumentTypeError(f"{text!r} is not START:DURATION (seconds)")
    s, d = _float(start), _float(duration)
    if s < 0 or d <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: START must be >= 0 and DURATION > 0")
    return s, d


def _hostport(text: str, allow_zero: bool) -> tuple:
    if text.startswith("["):                   # [v6]:port
        host, sep, port = text[1:].partition("]:")
    else:
        host, sep, port = text.rpartition(":")
    if not sep or not host or ":" in host and not text.startswith("["):
        raise argparse.ArgumentTypeError(f"{text!r} is not HOST:PORT")
    try:
        p = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: port {port!r} is not a number") from None
    if not (0 if allow_zero else 1) <= p <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: port {p} out of range")
    return host, p


def _bind_address(text: str) -> tuple:
    return _hostport(text, allow_zero=True)


def _peer_address(text: str) -> tuple:
    return _hostport(text, allow_zero=False)


# option, dest, type, metavar, help
_FAULTS = (
    ("drop", "drop", _probability, "P", "probability of discarding a datagram"),
    ("duplicate", "duplicate", _probability, "P", "probability of sending a datagram twice"),
    ("reorder", "reorder", _probability, "P", "probability of holding a datagram back until after the next one"),
    ("reorder-hold", "reorder_hold_ms", _milliseconds, "MS",
     "longest hold of a reordered datagram if no next one comes (default 500)"),
    ("corrupt", "corrupt", _probability, "P", "probability of altering 1-3 random bytes (length kept)"),
    ("delay", "delay_ms", _milliseconds, "MS", "delay of every datagram"),
    ("jitter", "jitter_ms", _milliseconds, "MS", "jitter added to the delay (half-width, or sigma if gaussian)"),
    ("jitter-dist", "jitter_dist", None, "DIST", "uniform (default) or gaussian"),
)


def add_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """The relay's options, on any parser (e.g. a `mavctl relay` subparser)."""
    a = parser.add_argument
    a("--listen", required=True, type=_bind_address, metavar="HOST:PORT",
      help="address the client talks to (port 0: any free port)")
    a("--vehicle", required=True, type=_peer_address, metavar="HOST:PORT", help="address of the vehicle")
    a("--vehicle-bind", type=_bind_address, default=None, metavar="HOST:PORT",
      help="own address towards the vehicle (default: any free port); e.g. the port a PX4-like vehicle "
           "sends to before it has heard from anyone")
    a("--client", type=_peer_address, default=None, metavar="HOST:PORT",
      help="where vehicle datagrams go until a client has talked (for clients that listen first)")
    g = parser.add_argument_group("faults (--X both directions, --up-X client->vehicle, --down-X vehicle->client)")
    for opt, dest, typ, metavar, hlp in _FAULTS:
        for prefix, dprefix, h in (("", "", hlp), ("up-", "up_", argparse.SUPPRESS),
                                   ("down-", "down_", argparse.SUPPRESS)):
            kw = dict(dest=dprefix + dest, default=None, metavar=metavar, help=h)
            if typ is None:
                kw.update(choices=JITTER_DISTS)
                kw.pop("metavar")
            else:
                kw.update(type=typ)
            g.add_argument(f"--{prefix}{opt}", **kw)
    for prefix, dprefix, h in (("", "", "let a delayed datagram overtake an earlier one (jitter reorders)"),
                               ("up-", "up_", argparse.SUPPRESS), ("down-", "down_", argparse.SUPPRESS)):
        g.add_argument(f"--{prefix}allow-overtake", dest=dprefix + "allow_overtake", action="store_const",
                       const=True, default=None, help=h)
    for prefix, dprefix, h in (("", "", "nothing passes from START to START+DURATION s after the relay started "
                                        "(repeatable)"),
                               ("up-", "up_", "the same, client->vehicle only"),
                               ("down-", "down_", "the same, vehicle->client only")):
        g.add_argument(f"--{prefix}cut", dest=dprefix + "cut", action="append", type=_cut, default=[],
                       metavar="START:DURATION", help=h)
    a("--seed", type=_seed, default=None, metavar="N",
      help="seed of the fault generators (default: random, reported in the stats)")
    a("--stats", default=None, metavar="FILE", help="write the counters as JSON to FILE every second and on exit")
    a("--duration", type=_positive, default=None, metavar="S", help="stop after S seconds")
    a("-q", "--quiet", action="store_true", help="no start-up line on stderr")
    a("-v", "--verbose", action="store_true", help="debug log output")
    return parser


def build_parser() -> ArgumentParser:
    p = ArgumentParser(prog=PROG, allow_abbrev=False,
                       description="A fault-injecting UDP relay between a MAVLink client and a vehicle.")
    return add_arguments(p)


def faults_from_args(args, direction: str) -> Faults:
    kw = {}
    for _, dest, *_ in _FAULTS:
        v = getattr(args, f"{direction}_{dest}", None)
        if v is None:
            v = getattr(args, dest, None)
        if v is not None:
            kw[dest] = v
    over = getattr(args, f"{direction}_allow_overtake", None)
    if over is None:
        over = getattr(args, "allow_overtake", None)
    kw["allow_overtake"] = bool(over)
    kw["cuts"] = tuple(getattr(args, "cut", []) or []) + tuple(getattr(args, f"{direction}_cut", []) or [])
    return Faults(**kw)


def config_from_args(args) -> RelayConfig:
    return RelayConfig(listen=args.listen, vehicle=args.vehicle, vehicle_bind=args.vehicle_bind,
                       client=args.client, up=faults_from_args(args, UP), down=faults_from_args(args, DOWN),
                       seed=args.seed, stats_path=args.stats, duration_s=args.duration)


def _describe(f: Faults) -> str:
    parts = [f"{k}={getattr(f, k):g}" for k in ("drop", "duplicate", "reorder", "corrupt", "delay_ms", "jitter_ms")
             if getattr(f, k)]
    if f.jitter_ms:
        parts.append(f.jitter_dist + (" overtaking" if f.allow_overtake else ""))
    parts += [f"cut {s:g}+{d:g}s" for s, d in f.cuts]
    return ", ".join(parts) or "none"


def run(args) -> int:
    """Run the relay from parsed arguments until SIGINT/SIGTERM or --duration; the exit status."""
    if getattr(args, "verbose", False):
        logging.basicConfig(level=logging.DEBUG, format="%(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    try:
        relay = Relay(config_from_args(args))
    except RelayConfigError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"{PROG}: error: {e.strerror or e}", file=sys.stderr)
        return 1
    if args.stats:
        try:
            with open(args.stats, "a"):
                pass
        except OSError as e:
            relay.close()
            print(f"{PROG}: error: --stats: cannot write {args.stats}: {e.strerror}", file=sys.stderr)
            return 2
    if not args.quiet:
        cfg = relay.config
        print(f"{PROG}: {_fmt(relay.listen_address)} <-> {_fmt(relay.vehicle_addr)} "
              f"(vehicle side {_fmt(relay.vehicle_side_address)}), seed {relay.seed_used}; "
              f"up: {_describe(cfg.up)}; down: {_describe(cfg.down)}", file=sys.stderr, flush=True)
    old = {}
    if threading.current_thread() is threading.main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, lambda signum, frame: relay.request_stop())
    try:
        relay.run()
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        relay.close()
    print(json.dumps(relay.stats), flush=True)
    return 0


def main(argv=None) -> int:
    return run(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
