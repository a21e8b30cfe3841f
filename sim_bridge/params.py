"""The vehicle's own parameters, as a ground station sees them over the
PARAM protocol (PARAM_REQUEST_LIST / _READ / _SET, answered by PARAM_VALUE).

Each parameter has PX4-style metadata: a name of at most 16 characters, a
type, a unit, a range (or a set of allowed values), a default and a meaning.
DEFS is built from the project's one declaration, mavctl.paramdecl (its
entries with a `vehicle` name), so the vehicle's table and the params file's
schema cannot drift apart.  A value outside its range is refused and the old
value kept (the caller reports it with a PARAM_VALUE carrying the old value
and a STATUSTEXT).  The SIM_* parameters that mirror a params file key (the
GPS delay and the disturbances of `[scenario]`, `[sensors]`, `[link]`) take
their defaults from the file (overrides_from_params), so `sim-bridge
--params X` flies what `mavctl` expects.  Pure: no sockets, no clock.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Iterable

from mavctl import paramdecl
from mavctl.paramdecl import INNER_NFTSMC, INNER_PX4, OBL_HOLD, OBL_LAND, OBL_POSCTL  # noqa: F401
from mavctl.sim.sensors import DelayKind

MAV_PARAM_TYPE_INT32 = paramdecl.MAV_PARAM_TYPE_INT32
MAV_PARAM_TYPE_REAL32 = paramdecl.MAV_PARAM_TYPE_REAL32


@dataclass(frozen=True)
class ParamDef:
    name: str                 # <= 16 characters
    kind: str                 # "int" or "float"
    default: float
    lo: float
    hi: float
    unit: str
    desc: str
    allowed: tuple = ()       # int parameters: the values implemented (empty: any in range)
    key: str | None = None    # the params file key it mirrors ("scenario.delay_max"), if any
    choices: tuple = ()       # a mirrored string key: value i is choices[i]
    lo_open: bool = False
    hi_open: bool = False
    axis: int | None = None   # a mirrored vec3 key: the component (0, 1, 2) this one is

    @property
    def mav_type(self) -> int:
        return MAV_PARAM_TYPE_INT32 if self.kind == "int" else MAV_PARAM_TYPE_REAL32

    def encode(self, value) -> float:
        """A params file value of the mirrored key as this parameter's number."""
        if self.choices:
            return self.choices.index(value)
        if self.axis is not None:
            return paramdecl.floats3(value)[self.axis]
        return int(value) if self.kind == "int" else float(value)


class ParamRefused(ValueError):
    """str() is one line saying why; the old value stays."""


def _defs(spec: paramdecl.Spec) -> tuple[ParamDef, ...]:
    """The PARAM entries of one declaration: one, or one per axis of a vec3
    (NAME_R/_P/_Y).  A mirrored key without a numeric default (a params file
    must give it) has NaN until the vehicle's params file gives it
    (overrides_from_params, which the Vehicle applies too)."""
    if spec.kind == "vec3":
        if not spec.key:
            raise ValueError(f"{spec.vehicle}: a vec3 vehicle parameter must mirror a params file key")
        # each axis a number of the vec3's range; a default that is not one number: the file's (NaN)
        number = spec.default if isinstance(spec.default, (int, float)) else None
        one = _def(replace(spec, kind="float", default=number))
        return tuple(replace(one, name=name, axis=i) for i, name in enumerate(spec.vehicle_names))
    return (_def(spec),)


def _def(spec: paramdecl.Spec) -> ParamDef:
    lo, hi = spec.vehicle_range or (spec.lo, spec.hi)
    lo = -math.inf if lo is None else lo
    hi = math.inf if hi is None else hi
    if spec.kind == "str":          # an enumeration: the index in choices
        if not spec.choices:
            raise ValueError(f"{spec.vehicle}: a string parameter needs choices")
        codes = ", ".join(f"{i} {c}" for i, c in enumerate(spec.choices))
        return ParamDef(spec.vehicle, "int", float(spec.choices.index(spec.default)), 0, len(spec.choices) - 1,
                        spec.unit, f"{spec.desc} ({codes})", key=spec.key, choices=spec.choices)
    if spec.kind not in ("float", "int", "bool"):
        raise ValueError(f"{spec.vehicle}: a {spec.kind} cannot be a vehicle parameter (one number each)")
    kind = "float" if spec.kind == "float" else "int"
    if spec.kind == "bool":
        lo, hi = 0, 1
    default = spec.default
    if default is None and spec.key:
        default = math.nan                  # required in a params file: the vehicle's file gives it
    if not isinstance(default, (int, float)):
        raise ValueError(f"{spec.vehicle}: a vehicle parameter needs a number as its default, not {default!r}")
    return ParamDef(spec.vehicle, kind, float(default), lo, hi, spec.unit, spec.desc, tuple(spec.allowed),
                    key=spec.key, lo_open=spec.lo_open and spec.vehicle_range is None,
                    hi_open=spec.hi_open and spec.vehicle_range is None)


def build_defs(decls: Iterable[paramdecl.Spec] | None = None) -> tuple[ParamDef, ...]:
    """The vehicle's PARAM table from the declaration, in PARAM index order."""
    defs = tuple(d for s in paramdecl.vehicle_specs(decls) for d in _defs(s))
    names = [d.name for d in defs]
    bad = [n for n in names if len(n) > 16 or names.count(n) > 1]
    if bad:
        raise ValueError(f"vehicle parameter names longer than 16 characters or repeated: {', '.join(bad)}")
    return defs


def build_order_rules(defs: Iterable[ParamDef], rules=None) -> tuple[tuple[str, str], ...]:
    """(lo, hi) name pairs the table keeps lo <= hi for: the declaration's
    ordering rules between two mirrored keys."""
    by_key = {d.key: d.name for d in defs if d.key}
    return tuple((by_key[r.order[0]], by_key[r.order[1]]) for r in (paramdecl.RULES if rules is None else rules)
                 if r.order and r.order[0] in by_key and r.order[1] in by_key)


DEFS: tuple[ParamDef, ...] = build_defs()
ORDER_RULES = build_order_rules(DEFS)            # (("SIM_GPS_DLY_MIN", "SIM_GPS_DLY_MAX"),)

assert all(len(d.name) <= 16 for d in DEFS)
# SIM_GPS_DLY_MODE is mavctl.sim.sensors.DelayKind
assert all(DelayKind(i).label == c for d in DEFS if d.key == "scenario.delay_model" for i, c in enumerate(d.choices))


class ParamTable:
    """Name -> value with checks; the order of DEFS is the PARAM index."""

    def __init__(self, overrides: dict | None = None):
        self.defs = {d.name: d for d in DEFS}
        self.names = [d.name for d in DEFS]
        self.values = {d.name: float(d.default) for d in DEFS}
        self.order_rules = build_order_rules(DEFS)
        self._listeners = []
        self._checks = []
        self.explicit: set[str] = set()      # the names set() has stored (the rest hold their defaults)
        for name, value in (overrides or {}).items():
            self.set(name, value)

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, name: str) -> float:
        return self.values[name]

    def get_int(self, name: str) -> int:
        return int(round(self.values[name]))

    def index(self, name: str) -> int:
        return self.names.index(name)

    def on_change(self, fn) -> None:
        """fn(name, value) after every accepted set."""
        self._listeners.append(fn)

    def add_check(self, fn) -> None:
        """fn(name, value) before a set, after the range checks; it raises
        ParamRefused to refuse it (the owner's cross-field rules)."""
        self._checks.append(fn)

    def check(self, name: str, value: float) -> float:
        d = self.defs.get(name)
        if d is None:
            raise ParamRefused(f"unknown parameter {name}")
        try:
            v = float(value)
        except (TypeError, ValueError):
            raise ParamRefused(f"{name}: not a number: {value!r}") from None
        if not math.isfinite(v):
            raise ParamRefused(f"{name}: must be finite")
        if d.kind == "int":
            if v != round(v):
                raise ParamRefused(f"{name}: must be an integer, got {v:g}")
            v = float(round(v))
        if v < d.lo or v > d.hi or (d.lo_open and v == d.lo) or (d.hi_open and v == d.hi):
            raise ParamRefused(f"{name}: {v:g} out of range {paramdecl.range_text(d.lo, d.hi, d.lo_open, d.hi_open)}")
        if d.allowed and int(v) not in d.allowed:
            raise ParamRefused(f"{name}: {int(v)} not supported; use one of "
                               f"{', '.join(str(a) for a in d.allowed)}")
        for lo, hi in self.order_rules:
            if name == lo and v > self.values[hi]:
                raise ParamRefused(f"{name}: {v:g} above {hi} = {self.values[hi]:g}")
            if name == hi and v < self.values[lo]:
                raise ParamRefused(f"{name}: {v:g} below {lo} = {self.values[lo]:g}")
        for fn in self._checks:
            fn(name, v)
        return v

    def set(self, name: str, value: float) -> float:
        """Check and store; raises ParamRefused (old value kept)."""
        v = self.check(name, value)
        self.values[name] = v
        self.explicit.add(name)
        for fn in self._listeners:
            fn(name, v)
        return v


def overrides_from_params(params) -> dict:
    """PARAM defaults taken from a loaded mavctl params file: every parameter
    that mirrors a file key ([scenario]'s delay and disturbances, [sensors],
    [link]).  The upper end of an ordered pair comes first (max before min),
    so that setting them in this order keeps min <= max on the way."""
    values = params.values
    over = {d.name: d.encode(values[d.key]) for d in DEFS if d.key and d.key in values}
    his = {hi for _, hi in build_order_rules(DEFS)}
    return dict(sorted(over.items(), key=lambda kv: kv[0] not in his))
