"""Telemetry logs (.tlog) as pymavlink, mavlogdump and MAVExplorer read them:
each record is an 8-byte big-endian timestamp in microseconds since the Unix
epoch followed by one raw MAVLink packet, both directions in one file."""

from __future__ import annotations

import struct
import time
from pathlib import Path

_STAMP = struct.Struct(">Q")


def record(packet: bytes, t_us: int) -> bytes:
    """One tlog record (pure)."""
    return _STAMP.pack(int(t_us)) + bytes(packet)


class TlogWriter:
    def __init__(self, path, clock=time.time):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = open(self.path, "wb")
        self._clock = clock
        self.records = 0

    def write(self, packet: bytes, t_us: int | None = None) -> None:
        if self._f is None or not packet:
            return
        self._f.write(record(packet, int(self._clock() * 1e6) if t_us is None else t_us))
        self.records += 1

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
