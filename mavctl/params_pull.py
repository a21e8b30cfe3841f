"""`mavctl params pull`: a live vehicle's airframe as a params file's [vehicle] section.

    mavctl params pull --connect URL --out FILE [--extends BASE] [--target SYS,COMP] [--timeout S]

Reads the airframe parameters of PX4's SIH simulator (PARAM_REQUEST_READ by
name, answered by PARAM_VALUE) and writes a params file whose [vehicle]
section is that airframe in the keys of mavctl/paramdecl.py, extending BASE
(its gains and the rest); the file passes `mavctl params check`.  Nothing here
knows about control laws: it maps one airframe description onto another.

How SIH flies a quadrotor (PX4-Autopilot src/modules/simulation/simulator_sih/
sih.cpp, generate_force_and_torques and equations_of_motion, VehicleType MC),
with u_i in [0, 1] the motor commands after a first-order lag SIH_T_TAU:

    thrust      T   = SIH_T_MAX * (u0 + u1 + u2 + u3)                 along -z body
    roll        L   = SIH_L_ROLL  * SIH_T_MAX * (-u0 + u1 + u2 - u3)
    pitch       M   = SIH_L_PITCH * SIH_T_MAX * (+u0 - u1 + u2 - u3)
    yaw         N   = SIH_Q_MAX * (+u0 + u1 - u2 - u3)
    drag        F_a = -SIH_KDV * v   (inertial frame),  M_a = -SIH_KDW * w   (body)
    weight      m g with g = CONSTANTS_ONE_G = 9.80665 m/s^2;  I = diag(SIH_IXX, SIH_IYY, SIH_IZZ)

and how this project's model reads [vehicle] (eq. 1 and 2, an X layout,
mavctl/control/vehicle.py and mavctl/sim/model.py): rotor i gives kT w_i^2 of
thrust and kM w_i^2 of yaw torque, at l/sqrt(2) from each body axis, and the
rotational drag is k l w.  Hence:

    mass        = SIH_MASS
    gravity     = 9.80665
    arm_length  = sqrt(2) * SIH_L_ROLL      (SIH_L_ROLL is the moment arm about x, l / sqrt(2))
    inertia     = SIH_IXX, SIH_IYY, SIH_IZZ (the cross terms SIH_IXY/IXZ/IYZ must be 0: the model has none)
    drag_rot    = SIH_KDW / arm_length      (each axis: k l = SIH_KDW)
    drag_lin    = SIH_KDV                   (each axis)
    omega_max   = OMEGA_MAX_RAD_S, a nominal rotor speed: SIH's thrust is linear
                  in the motor command, so only kT w_max^2 = SIH_T_MAX matters
    k_thrust    = SIH_T_MAX / omega_max^2
    k_torque    = SIH_Q_MAX / omega_max^2

SIH_L_PITCH must equal SIH_L_ROLL (one arm length), and SIH_T_TAU (the motor
lag) and MPC_THR_HOVER (PX4's hover thrust, for information) have no [vehicle]
key: they are written as comments.
"""

from __future__ import annotations

import math
import os
import sys
import textwrap
import time
from pathlib import Path

from .paramdecl import ParamError

ONE_G = 9.80665                 # PX4's CONSTANTS_ONE_G, SIH's gravity (not a parameter)
OMEGA_MAX_RAD_S = 1000.0        # nominal: SIH has no rotor speed (the x500's maxRotVelocity)
AIRFRAME = ("SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_IXY", "SIH_IXZ", "SIH_IYZ", "SIH_T_MAX",
            "SIH_Q_MAX", "SIH_L_ROLL", "SIH_L_PITCH", "SIH_KDV", "SIH_KDW")
INFO = ("SIH_T_TAU", "MPC_THR_HOVER")       # read when there, written as comments


class PullError(ParamError):
    """The vehicle did not give what a pull needs; str() is one line (exit 2)."""


def read_params(connect: str, names, timeout_s: float = 10.0, target=None, optional=()) -> tuple[dict, tuple]:
    """name -> value of each of `names` (and of `optional` where the vehicle has
    it) read from the vehicle at `connect`; and the autopilot's (system,
    component).  Each name is asked for by PARAM_REQUEST_READ and asked again
    every 0.5 s until its PARAM_VALUE comes; PullError for one that never
    comes within timeout_s (a vehicle without it, e.g. not PX4's SIH)."""
    from .mavlink import codec, connstr
    from .mavlink.errors import LinkError, NoHeartbeat
    from .mavlink.session import Session
    from .mavlink.errors import ConnectionStringError
    try:
        endpoint = connstr.parse(connect)
    except ConnectionStringError as e:
        raise PullError(str(e)) from None
    s = Session(endpoint, target=target)
    try:
        s.open()
        try:
            tgt = s.wait_heartbeat(timeout_s)
        except NoHeartbeat as e:
            raise PullError(str(e)) from None
        want = list(dict.fromkeys([*names, *optional]))
        got: dict[str, float] = {}
        asked: dict[str, float] = {}
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            now = time.monotonic()
            missing = [n for n in want if n not in got]
            if not missing or (not [n for n in names if n not in got] and now - max(asked.values()) > 1.5):
                break                            # all there, or only optional ones missing for a while
            for n in missing:
                if now - asked.get(n, -1e9) >= 0.5:
                    s.send(codec.param_request_read(tgt[0], tgt[1], n))
                    asked[n] = now
            for m in s.recv(0.05):
                if m.get_type() == "PARAM_VALUE" and (m.get_srcSystem(), m.get_srcComponent()) == tgt:
                    name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode("ascii", "replace")
                    name = name.rstrip("\0")
                    if name in want:
                        got[name] = _value(m)
            s.service()
        lost = [n for n in names if n not in got]
        if lost:
            said = [t for _, _, t in s.state.statustexts if lost[0] in t]
            raise PullError(f"{endpoint}: system {tgt[0]} component {tgt[1]} did not answer for "
                            f"{', '.join(lost)} within {timeout_s:g} s"
                            + (f" (it said: {said[-1]})" if said else "")
                            + "; is it PX4 with its SIH simulator (airframe 10040 sihsim_quadx)?")
        return got, tgt
    except LinkError as e:
        raise PullError(str(e)) from None
    finally:
        s.close()


def _value(m) -> float:
    """PARAM_VALUE's number: a REAL32 as it is, an integer type from its bytes
    (PX4 sends them bytewise, MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE)."""
    import struct
    from .params_cli import _float32_clean
    if m.param_type == 9:
        return _float32_clean(float(m.param_value))
    raw = struct.pack("<f", m.param_value)
    fmt = {1: "<B3x", 2: "<b3x", 3: "<H2x", 4: "<h2x", 5: "<I", 6: "<i"}.get(m.param_type)
    return float(struct.unpack(fmt, raw)[0]) if fmt else float(m.param_value)


def sih_vehicle(p: dict) -> dict:
    """SIH's airframe parameters -> the [vehicle] section (the module's docstring
    says how); PullError if SIH's airframe does not fit the model."""
    for name in ("SIH_MASS", "SIH_IXX", "SIH_IYY", "SIH_IZZ", "SIH_T_MAX", "SIH_Q_MAX", "SIH_L_ROLL"):
        if not p[name] > 0:
            raise PullError(f"{name} = {p[name]:g}: must be positive for a quadrotor")
    for name in ("SIH_KDV", "SIH_KDW"):
        if not p[name] >= 0:
            raise PullError(f"{name} = {p[name]:g}: must not be negative")
    cross = {n: p[n] for n in ("SIH_IXY", "SIH_IXZ", "SIH_IYZ") if p.get(n, 0.0) != 0.0}
    if cross:
        raise PullError("the model has a diagonal inertia; the vehicle has "
                        + ", ".join(f"{n} = {v:g}" for n, v in cross.items()))
    if not math.isclose(p["SIH_L_PITCH"], p["SIH_L_ROLL"], rel_tol=1e-6):
        raise PullError(f"SIH_L_ROLL = {p['SIH_L_ROLL']:g} and SIH_L_PITCH = {p['SIH_L_PITCH']:g}: the model "
                        "has one arm length for both axes")
    arm = math.sqrt(2.0) * p["SIH_L_ROLL"]
    w2 = OMEGA_MAX_RAD_S ** 2
    kdw = p["SIH_KDW"] / arm
    return {
        "mass": p["SIH_MASS"],
        "gravity": ONE_G,
        "arm_length": _round(arm),
        "inertia": [p["SIH_IXX"], p["SIH_IYY"], p["SIH_IZZ"]],
        "drag_rot": [_round(kdw)] * 3,
        "drag_lin": [p["SIH_KDV"]] * 3,
        "k_thrust": _round(p["SIH_T_MAX"] / w2),
        "k_torque": _round(p["SIH_Q_MAX"] / w2),
        "omega_max": OMEGA_MAX_RAD_S,
    }


def _round(x: float) -> float:
    """12 significant digits: derived values without float noise (1e-7, not 1.0000000000000001e-07)."""
    return float(f"{x:.12g}")


def pull_text(p: dict, source: str, base: str | None, out: str | None, when: str | None = None) -> str:
    """The params file: [vehicle] from SIH's parameters, `extends` BASE (its path
    relative to OUT's directory); PullError if the result fails `params check`."""
    from . import params as P
    from .params_cli import _num, toml_text
    vehicle = sih_vehicle(p)
    raw = {"vehicle": vehicle}
    extends = None
    merged = raw
    if base is not None:
        try:
            base_raw = P.read_raw(base)
            P.load(base)
        except ParamError as e:
            raise PullError(f"--extends: {e}") from None
        extends = os.path.relpath(os.path.abspath(base), os.path.dirname(os.path.abspath(out)) if out else os.getcwd())
        merged = {s: dict(b) if isinstance(b, dict) else b for s, b in base_raw.items()}
        merged["vehicle"] = {**merged.get("vehicle", {}), **vehicle}
    problems = P.check_raw(merged, out or "<pulled>")
    if problems:
        raise PullError(problems[0] + ("" if base else "; give --extends BASE for everything but [vehicle]"))
    pulled = ", ".join(f"{n} = {_num(p[n])}" for n in AIRFRAME if n in p)
    info = ", ".join(f"{n} = {_num(p[n])}" for n in INFO if n in p)
    header = "\n".join([
        f"Pulled from a live vehicle by `mavctl params pull --connect {source}`" + (f" on {when}" if when else "")
        + (f", extending {base}" if base else "") + ".",
        "The [vehicle] section is PX4 SIH's airframe (simulator_sih/sih.cpp) in this project's keys:",
        "  mass = SIH_MASS; gravity = 9.80665 (PX4's CONSTANTS_ONE_G);",
        "  arm_length = sqrt(2) * SIH_L_ROLL (SIH's roll moment is SIH_L_ROLL * SIH_T_MAX per unit of",
        "    motor command, the moment arm about x; an X layout's rotors are l / sqrt(2) from each axis);",
        "  inertia = SIH_IXX, SIH_IYY, SIH_IZZ; drag_lin = SIH_KDV (F = -SIH_KDV v);",
        "  drag_rot = SIH_KDW / arm_length (M = -SIH_KDW w, and eq. 1 damps with k l w);",
        f"  omega_max = {_num(OMEGA_MAX_RAD_S)} rad/s, nominal: SIH's thrust is linear in the motor command, so",
        "    k_thrust = SIH_T_MAX / omega_max^2 and k_torque = SIH_Q_MAX / omega_max^2 give its",
        "    full thrust and yaw torque at omega_max (only their products with omega_max^2 matter).",
        *textwrap.wrap(f"Pulled: {pulled}.", 96, subsequent_indent="  "),
        *(textwrap.wrap(f"Not in [vehicle] (for information): {info}.", 96, subsequent_indent="  ")
          if info else []),
    ])
    return toml_text(raw, header, extends)


def _pull(args) -> int:
    UsageError = PullError
    if not args.out:
        raise UsageError("params pull: give --out FILE")
    out = Path(args.out)
    if out.exists() and out.is_dir():
        raise UsageError(f"params pull: --out {args.out} is a directory")
    if not out.parent.exists():
        raise UsageError(f"params pull: --out {args.out}: no such directory {out.parent}")
    if args.extends is not None and not Path(args.extends).is_file():
        raise UsageError(f"params pull: --extends {args.extends}: no such file")
    import logging
    logging.getLogger("mavctl.session").setLevel(logging.ERROR)     # its STATUSTEXTs: the error says what matters
    got, tgt = read_params(args.connect, AIRFRAME, args.timeout, args.target, optional=INFO)
    text = pull_text(got, args.connect, args.extends, args.out, time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()))
    out.write_text(text)
    print(f"wrote {args.out}: the [vehicle] of system {tgt[0]} component {tgt[1]} "
          f"({len(got)} parameters read)", file=sys.stderr)
    return 0


def add_subcommand(ps) -> None:
    """`pull` on the `mavctl params` subparsers."""
    from .fly_cli import MAX_WAIT_S, _target, seconds
    p = ps.add_parser("pull", help="a live vehicle's airframe (PX4 SIH) as a params file's [vehicle] section",
                      description=__doc__.splitlines()[0])
    p.add_argument("--connect", required=True,
                   help="the vehicle (udpin:127.0.0.1:PORT, udpout:127.0.0.1:14580 for a PX4 SITL, ...)")
    p.add_argument("--out", required=True, metavar="FILE", help="the params file to write")
    p.add_argument("--extends", default=None, metavar="BASE", help="a params file it extends (for the gains)")
    p.add_argument("--target", type=_target, default=None, help="SYSTEM,COMPONENT (default: from the heartbeat)")
    p.add_argument("--timeout", type=seconds(MAX_WAIT_S), default=10.0,
                   help="s to wait for the heartbeat, then for the parameters")
    p.set_defaults(func=_pull)
