"""--connect strings -> pymavlink connection strings.

Accepted (SPEC.md section 3):
  udp:PORT                 listen on every address (MAVSDK's udpin://0.0.0.0:PORT);
                           pymavlink refuses a bare port, so it is rewritten here
  udp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT, udpbcast:HOST:PORT,
  tcp:HOST:PORT, tcpin:HOST:PORT          as pymavlink reads them
  udpin://HOST:PORT, udp://[HOST]:PORT    MAVSDK URLs that listen
  udpout://HOST:PORT, tcp://HOST:PORT, tcpin://HOST:PORT
  serial:///dev/ttyX[:BAUD], /dev/ttyX[:BAUD], /dev/ttyX,BAUD, COMn[:BAUD]
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from .errors import ConnectionStringError

DEFAULT_BAUD = 57600

_FORMS = ("udp:PORT, udpin:HOST:PORT, udpout:HOST:PORT, tcp:HOST:PORT, udpin://HOST:PORT, "
          "udp://:PORT, tcp://HOST:PORT, serial:///dev/ttyX:BAUD or /dev/ttyX:BAUD")

_PREFIX = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "udpbcast": "udpbcast",
           "tcp": "tcp", "tcpin": "tcpin"}
_URL = {"udp": "udpin", "udpin": "udpin", "udpout": "udpout", "tcp": "tcp", "tcpin": "tcpin"}


@dataclass(frozen=True)
class Endpoint:
    pymavlink: str          # what mavutil.mavlink_connection takes
    baud: int | None = None  # serial only
    listens: bool = False   # we wait for the peer to talk first

    def __str__(self) -> str:
        return self.pymavlink + (f" at {self.baud} baud" if self.baud else "")


def _bad(text: str, why: str) -> ConnectionStringError:
    return ConnectionStringError(f"--connect {text!r}: {why}; expected one of: {_FORMS}")


def _port(text: str, value: str) -> int:
    if not value.isdigit():
        raise _bad(text, f"port {value!r} is not a number")
    port = int(value)
    if not 1 <= port <= 65535:
        raise _bad(text, f"port {port} is outside 1..65535")
    return port


def _host_port(text: str, rest: str, default_host: str | None) -> tuple[str, int]:
    host, sep, port = rest.rpartition(":")
    if not sep:
        raise _bad(text, "missing :PORT")
    if not host:
        if default_host is None:
            raise _bad(text, "missing host")
        host = default_host
    if not re.fullmatch(r"[A-Za-z0-9_.\-\[\]:]+", host):
        raise _bad(text, f"host {host!r} is not a host name or address")
    return host, _port(text, port)


def _serial(text: str, rest: str) -> Endpoint:
    dev, baud = rest, None
    for sep in (",", ":"):
        head, s, tail = rest.rpartition(sep)
        if s and tail.isdigit() and head:
            dev, baud = head, int(tail)
            break
    if not dev or not (dev.startswith("/") or re.fullmatch(r"COM\d+", dev, re.I)):
        raise _bad(text, f"{dev!r} is not a serial device")
    baud = DEFAULT_BAUD if baud is None else baud
    if not 300 <= baud <= 10_000_000:
        raise _bad(text, f"baud rate {baud} is not plausible")
    return Endpoint(dev, baud, listens=False)


def parse(text: str) -> Endpoint:
    """Turn a user's --connect string into an Endpoint; ConnectionStringError if unusable."""
    if not isinstance(text, str) or not text.strip():
        raise _bad(str(text), "empty")
    s = text.strip()
    m = re.fullmatch(r"([a-z]+)://(.*)", s)
    if m:
        scheme, rest = m.groups()
        if scheme == "serial":
            return _serial(text, rest)
        if scheme not in _URL:
            raise _bad(text, f"unknown scheme {scheme}://")
        kind = _URL[scheme]
        listens = kind in ("udpin", "tcpin")
        host, port = _host_port(text, rest, "0.0.0.0" if listens else None)
        return Endpoint(f"{kind}:{host}:{port}", None, listens)
    if s.startswith("/") or re.match(r"COM\d+", s, re.I):
        return _serial(text, s)
    prefix, sep, rest = s.partition(":")
    if not sep or prefix not in _PREFIX:
        raise _bad(text, f"unknown transport {prefix!r}")
    kind = _PREFIX[prefix]
    if prefix == "udp" and rest.isdigit():
        return Endpoint(f"udpin:0.0.0.0:{_port(text, rest)}", None, True)
    host, port = _host_port(text, rest, None)
    return Endpoint(f"{kind}:{host}:{port}", None, kind in ("udpin", "tcpin"))
