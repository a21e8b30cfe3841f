"""Live tuning: the client's own PARAM table over MAVLink, on a link of its
own (`mavctl fly --param-link udpin:0.0.0.0:14560`; a ground station such as
MAVProxy or QGroundControl connects to it).

The client is a MAVLink component of its own (system 245, component 191,
MAV_COMP_ID_ONBOARD_COMPUTER): it sends its HEARTBEAT there, answers
PARAM_REQUEST_LIST, PARAM_REQUEST_READ and PARAM_SET with PARAM_VALUE (index
and count), and NAKs MAVLink FTP so that a ground station falls back to the
PARAM protocol at once.  The table is the declaration's (paramdecl.to_px4):
the same names as `mavctl params export --format qgc`.

A PARAM_SET is checked as a whole params file would be (paramdecl's ranges
and cross-field rules, e.g. eq. 18's delay margin): a valid change is returned
by poll() and takes effect at the next control step; a refused one gets the
old value back and a STATUSTEXT that says why.  Only the outer loop's gains
and the guard's bounds change in flight (LIVE); the rest is refused as not
tunable in flight.
"""

from __future__ import annotations

import logging
import math
import os
import time

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as mav  # noqa: E402

from . import paramdecl  # noqa: E402
from .mavlink import codec, connstr  # noqa: E402
from .params import Params, check_raw, from_dict, read_raw  # noqa: E402

log = logging.getLogger("mavctl.params")

LIVE = ("position.lambda", "position.K", "position_dob.L", "position_dob.filter",
        "delay_observer.kn", "delay_observer.kv", "delay_observer.kb", "guard.")


def _live(key: str) -> bool:
    return any(key == k or (k.endswith(".") and key.startswith(k)) for k in LIVE)


class ParamServer:
    def __init__(self, connect: str, params: Params, sysid: int = codec.CLIENT_SYSID,
                 compid: int = codec.CLIENT_COMPID):
        self.endpoint = connstr.parse(connect)
        self.params = params
        self.raw = read_raw(params.path)
        self.sysid, self.compid = sysid, compid
        self.changes: list = []          # {"t", "name", "key", "old", "new"}
        self.refused: list = []          # {"t", "name", "value", "why"}
        self.conn = self.mav = None
        self._t_hb = -1e9
        self._index = paramdecl.px4_index()

    def open(self) -> "ParamServer":
        self.conn = mavutil.mavlink_connection(self.endpoint.pymavlink, source_system=self.sysid,
                                               source_component=self.compid, dialect="common")
        self.mav = mav.MAVLink(self.conn, srcSystem=self.sysid, srcComponent=self.compid)
        self.mav.robust_parsing = True
        return self

    def close(self) -> None:
        if self.conn is not None:
            self.conn.close()
            self.conn = None

    def _rows(self) -> list:
        return paramdecl.to_px4(self.params.values)

    def _send_value(self, rows, k: int) -> None:
        name, value, ptype = rows[k]
        self.mav.param_value_send(name.encode(), float(value), ptype, len(rows), k)

    def _say(self, text: str) -> None:
        self.mav.statustext_send(mav.MAV_SEVERITY_WARNING, text.encode("ascii", "replace")[:50])

    def poll(self, t: float) -> Params | None:
        """Answer what has arrived; returns the new Params after an accepted change."""
        if self.conn is None:
            return None
        now = time.monotonic()
        if now - self._t_hb >= 1.0:
            self._t_hb = now
            self.mav.heartbeat_send(mav.MAV_TYPE_ONBOARD_CONTROLLER, mav.MAV_AUTOPILOT_INVALID, 0, 0,
                                    mav.MAV_STATE_ACTIVE)
        changed = None
        while True:
            data = self.conn.recv()
            if not data:
                break
            codec.reset_parser(self.mav)
            try:
                msgs = self.mav.parse_buffer(data) or []
            except Exception:          # garbage: nothing to answer
                msgs = []
            for m in msgs:
                new = self._handle(t, m)
                changed = new or changed
        return changed

    def _for_us(self, m) -> bool:
        return getattr(m, "target_system", 0) in (0, self.sysid) and \
            getattr(m, "target_component", 0) in (0, self.compid)

    def _handle(self, t: float, m) -> Params | None:
        kind = m.get_type()
        if kind == "BAD_DATA" or not self._for_us(m):
            return None
        rows = self._rows()
        if kind == "PARAM_REQUEST_LIST":
            for k in range(len(rows)):
                self._send_value(rows, k)
        elif kind == "PARAM_REQUEST_READ":
            names = [r[0] for r in rows]
            k = m.param_index if 0 <= m.param_index < len(rows) else \
                (names.index(m.param_id) if m.param_id in names else None)
            if k is not None:
                self._send_value(rows, k)
        elif kind == "PARAM_SET":
            v = float(m.param_value)
            return self._set(t, rows, m.param_id, float(f"{v:.7g}") if math.isfinite(v) else v)  # float32 noise off
        elif kind == "FILE_TRANSFER_PROTOCOL":
            reply = codec.ftp_reply(m.payload)
            if reply is not None:
                self.mav.file_transfer_protocol_send(0, m.get_srcSystem(), m.get_srcComponent(), reply)
        return None

    def _set(self, t: float, rows, name: str, value: float) -> Params | None:
        names = [r[0] for r in rows]
        if name not in names:
            self._say(f"no parameter {name}")
            return None
        k = names.index(name)
        old = rows[k][1]
        spec = self._index[name][0]
        why = None
        if not math.isfinite(value):
            why = "not finite"
        elif not _live(spec.key):
            why = "not tunable in flight"
        else:
            sections, problems = paramdecl.from_px4({name: value}, base=self.params.values)
            if problems:
                why = problems[0][1]
            else:
                raw = {s: dict(b) if isinstance(b, dict) else b for s, b in self.raw.items()}
                for sec, body in sections.items():
                    raw.setdefault(sec, {}).update(body)
                problems = check_raw(raw, self.params.path)
                if problems:
                    why = problems[0].split(": ", 1)[-1]
                else:
                    new = from_dict(raw, self.params.path)
                    self.raw, self.params = raw, new
                    rows = self._rows()
                    self.changes.append({"t": t, "name": name, "key": spec.key, "old": old, "new": rows[k][1]})
                    log.info("t = %.2f s: %s (%s) %g -> %g", t, name, spec.key, old, rows[k][1])
                    self._send_value(rows, k)
                    return new
        self.refused.append({"t": t, "name": name, "value": value, "why": why})
        log.warning("t = %.2f s: %s = %g refused: %s", t, name, value, why)
        self._say(f"{name}: {why}")
        self._send_value(rows, k)                       # the old value back
        return None

    def save(self, path: str) -> None:
        """--save-params: a params file that extends the one flown, with the changed keys."""
        from .study import toml_value
        lines = [f'extends = "{os.path.abspath(self.params.path)}"']
        by_sec: dict = {}
        for c in self.changes:
            sec, key = c["key"].split(".", 1)
            by_sec.setdefault(sec, {})[key] = self.params.values[c["key"]]
        for sec, body in by_sec.items():
            lines.append(f"\n[{sec}]")
            lines += [f"{k} = {toml_value(v)}" for k, v in body.items()]
        with open(path, "w") as f:
            f.write("# written by mavctl fly --save-params: the values at the end of the flight\n")
            f.write("\n".join(lines) + "\n")
