"""`mavctl params`: check, show, compare, export and import parameter files.

    mavctl params check FILE...          every problem, one line each ("file: key: rule"); exit 2 if any
    mavctl params show FILE              a table of every value with its unit, range and where it came from
    mavctl params diff A B               the values that differ (--exit-code: exit 1 if any)
    mavctl params export FILE --format qgc|toml [-o OUT]
                                         QGroundControl's .params (the client's PARAM names), or the
                                         file with `extends` resolved and every default written out
    mavctl params import FILE.params [--base BASE.toml] [-o OUT.toml]
                                         a .params file (QGroundControl's, or written by hand) as a params
                                         file; with --base, a file that extends BASE with what it sets
    mavctl params pull --connect URL --out FILE [--extends BASE]
                                         a live vehicle's airframe (PX4 SIH's SIH_* parameters) as a
                                         params file's [vehicle] section (mavctl.params_pull)
    mavctl params reference [-o params/README.md]
                                         the reference table of every parameter (params/README.md)

Everything comes from the one declaration, mavctl.paramdecl.  A .params file
is QGroundControl's format: `#` comment lines, then one parameter a line,
`Vehicle-Id Component-Id Name Value Type` separated by tabs, Type a
MAV_PARAM_TYPE (6 INT32, 9 REAL32).  Names are the PX4-style names of the
declaration: per-axis values as NAME_X/_Y/_Z (or _R/_P/_Y), a string as the
index of its value among its choices.  Import also takes the simulated
vehicle's names of mirrored keys (SIM_GPS_NOISE for sensors.gps_noise) and
skips, with a note, the vehicle's own parameters (COM_*, MPC_*, ...).
"""

from __future__ import annotations

import json
import math
import os
import struct
import sys
import tomllib
from pathlib import Path

from . import paramdecl
from .paramdecl import Spec, range_text
from .params import SCHEMA, SPECS

# the client's MAVLink identity (mavctl.mavlink.codec.CLIENT_SYSID / CLIENT_COMPID),
# the component whose PARAM table these names are
CLIENT_SYSID, CLIENT_COMPID = 245, 191
QGC_HEADER = "# Vehicle-Id Component-Id Name Value Type"
MAV_PARAM_TYPES = {1: "UINT8", 2: "INT8", 3: "UINT16", 4: "INT16", 5: "UINT32", 6: "INT32", 7: "UINT64",
                   8: "INT64", 9: "REAL32", 10: "REAL64"}
SUBCOMMANDS = "{check,show,diff,export,import,pull,reference}"


class ImportProblems(ValueError):
    """A .params file that cannot be imported; .problems holds one line each."""

    def __init__(self, problems: list[str]):
        super().__init__(problems[0] if problems else "")
        self.problems = problems


# --------------------------------------------------------------------------- formatting

def _num(x) -> str:
    """A number exactly (the shortest text that reads back as the same float)."""
    if isinstance(x, bool):
        return "1" if x else "0"
    if isinstance(x, int):
        return str(x)
    return repr(float(x))


def _short(v) -> str:
    """A value for a table: numbers to 6 significant digits."""
    if isinstance(v, str):
        return v
    if isinstance(v, bool):
        return "true" if v else "false"
    if hasattr(v, "__len__"):
        return "[" + ", ".join(_short(x) for x in v) + "]"
    return str(v) if isinstance(v, int) or (hasattr(v, "dtype") and v.dtype.kind in "iu") else f"{float(v):.6g}"


def _toml_value(v) -> str:
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, bool):
        return "true" if v else "false"
    if hasattr(v, "__len__"):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, int) or (hasattr(v, "dtype") and v.dtype.kind in "iu"):
        return str(int(v))
    return _num(float(v))


def toml_text(raw: dict, header: str = "", extends: str | None = None) -> str:
    """Sections -> keys -> values as a params file, each value with its unit;
    sections and keys in declaration order."""
    lines = [f"# {h}" if h else "#" for h in header.splitlines()] if header else []
    if extends is not None:
        lines += [f"extends = {json.dumps(extends)}"]
    order = [s.key for s in SCHEMA]
    sections = sorted(raw, key=lambda sec: next((i for i, k in enumerate(order) if k.startswith(sec + ".")),
                                                len(order)))
    for sec in sections:
        body = raw[sec]
        lines += ["", f"[{sec}]"]
        for k in sorted(body, key=lambda k: order.index(f"{sec}.{k}") if f"{sec}.{k}" in order else len(order)):
            text = f"{k} = {_toml_value(body[k])}"
            spec = SPECS.get(f"{sec}.{k}")
            if spec is not None and (spec.unit or spec.desc):
                note = f"{spec.unit}: {spec.desc}" if spec.unit else spec.desc
                text = f"{text:<40}# {note}" if len(text) < 40 else f"{text}  # {note}"
            lines.append(text)
    return "\n".join(lines).lstrip("\n") + "\n"


def _range(spec: Spec) -> str:
    if spec.kind == "str":
        return " / ".join(spec.choices) if spec.choices else "any text"
    if spec.kind == "bool":
        return "true / false"
    lo, hi = paramdecl.bounds(spec, SPECS)
    return range_text(lo, hi, spec.lo_open, spec.hi_open)


def _default(spec: Spec) -> str:
    if spec.default is None:
        return "required"
    if spec.default == "derived":
        return "derived"
    if spec.kind == "str":
        return json.dumps(spec.default)
    return _short(spec.default)


def _table(header: list[str], rows: list[list[str]]) -> str:
    """A plain text table, columns aligned."""
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    out = [fmt.format(*header).rstrip(), fmt.format(*("-" * w for w in widths))]
    out += [fmt.format(*r).rstrip() for r in rows]
    return "\n".join(out)


# --------------------------------------------------------------------------- QGroundControl .params

def qgc_text(values: dict, source: str = "", sysid: int = CLIENT_SYSID, compid: int = CLIENT_COMPID) -> str:
    """A loaded params file's values as QGroundControl's .params file."""
    lines = [f"# Onboard parameters for Vehicle {sysid}", "#",
             "# Stack: mavctl (nftsmc-offboard), the offboard client's parameters",
             f"# Vehicle: {source}" if source else "# Vehicle: -",
             "# Version: 1", "# Git Revision: -", "#", QGC_HEADER]
    for name, x, t in sorted(paramdecl.to_px4(values)):
        lines.append("\t".join((str(sysid), str(compid), name, _num(x), str(t))))
    return "\n".join(lines) + "\n"


def _float32_clean(x: float) -> float:
    """A value written from a float32 (QGroundControl's 0.150000005960464478)
    as the shortest decimal with that float32 (0.15); others unchanged."""
    if not math.isfinite(x) or abs(x) > 3.4e38:
        return x
    as32 = struct.unpack("<f", struct.pack("<f", x))[0]
    if as32 != x:
        return x
    for digits in range(1, 10):
        y = float(f"{x:.{digits}g}")
        if struct.unpack("<f", struct.pack("<f", y))[0] == x:
            return y
    return x


def read_qgc(text: str, path: str = "<params>") -> tuple[dict[str, float], list[str], list[str]]:
    """The parameters of a .params file: (name -> number, problems, notes).
    Names are mapped to the client's (a mirrored vehicle name becomes its file
    key's); the vehicle's own parameters are left out with a note."""
    file_names = paramdecl.px4_index()
    mirror = {vn: pn for s in SCHEMA if s.vehicle for vn, pn in zip(s.vehicle_names, s.px4_names)}
    vehicle_only = {s.vehicle for s in paramdecl.DECLS if s.vehicle and not s.key}
    named: dict[str, float] = {}
    where: dict[str, int] = {}
    problems, notes = [], []
    skipped = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        fields = line.split("\t") if "\t" in line else line.split()
        fields = [f.strip() for f in fields if f.strip() != ""]
        at = f"{path}:{n}"
        if len(fields) != 5:
            problems.append(f"{at}: expected 5 fields (Vehicle-Id Component-Id Name Value Type), got {len(fields)}")
            continue
        sysid, compid, name, value, ptype = fields
        if not (sysid.isdigit() and compid.isdigit()):
            problems.append(f"{at}: {name}: Vehicle-Id and Component-Id must be integers (got {sysid!r}, {compid!r})")
            continue
        if not ptype.isdigit() or int(ptype) not in MAV_PARAM_TYPES:
            problems.append(f"{at}: {name}: Type must be a MAV_PARAM_TYPE 1..10 (got {ptype!r})")
            continue
        try:
            x = float(value)
        except ValueError:
            problems.append(f"{at}: {name}: not a number (got {value!r})")
            continue
        if not math.isfinite(x):
            problems.append(f"{at}: {name}: must be finite (got {value!r})")
            continue
        if int(ptype) == 9:
            x = _float32_clean(x)
        if name in file_names:
            key_name = name
        elif name in mirror:                  # the vehicle's name of a file key (one number: sim_bridge.params)
            key_name = mirror[name]
        elif name in vehicle_only:
            skipped.append(name)
            continue
        else:
            problems.append(f"{at}: {name}: unknown parameter (not in mavctl/paramdecl.py)")
            continue
        if key_name in named and named[key_name] != x:
            problems.append(f"{at}: {name}: given twice with different values "
                            f"({_num(named[key_name])} on line {where[key_name]}, {value} here)")
            continue
        named[key_name], where[key_name] = x, n
    if skipped:
        notes.append(f"{path}: skipped {len(skipped)} parameter(s) of the vehicle's own table, "
                     f"not of a params file: {', '.join(skipped)}")
    return named, problems, notes


def import_qgc(path, base=None, out=None) -> tuple[str, list[str]]:
    """A .params file as the text of a params file, and notes.  Raises
    ImportProblems with every problem (mapping, then the params file's own
    check).  With `base`, the text extends it (its path relative to `out`'s
    directory, or to the current one) and sets only what the .params file has."""
    from . import params as P
    path = str(path)
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        raise ImportProblems([f"{path}: no such file"]) from None
    except OSError as e:
        raise ImportProblems([f"{path}: cannot read: {e.strerror}"]) from None
    if len(data) > 1 << 20:
        raise ImportProblems([f"{path}: larger than 1 MiB: not a .params file"])
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError:
        raise ImportProblems([f"{path}: not a text file (not UTF-8)"]) from None
    named, problems, notes = read_qgc(text, path)
    base_flat = base_raw = None
    if base is not None:
        try:
            base_raw = P.read_raw(base)
            base_flat = P.load(base).values
        except P.ParamError as e:
            raise ImportProblems([f"--base: {e}"]) from None
    raw, mapping = paramdecl.from_px4(named, base=base_flat)
    problems += [f"{path}: {name}: {rule}" for name, rule in mapping]
    if not named and not problems:
        problems.append(f"{path}: no parameters (expected lines of Vehicle-Id Component-Id Name Value Type)")
    if problems:
        raise ImportProblems(problems)
    extends = None
    merged = raw
    if base is not None:
        extends = os.path.relpath(os.path.abspath(base), os.path.dirname(os.path.abspath(out)) if out else os.getcwd())
        merged = {s: dict(b) if isinstance(b, dict) else b for s, b in base_raw.items()}
        for sec, body in raw.items():
            merged[sec] = {**merged.get(sec, {}), **body}
    problems = P.check_raw(merged, out or f"{path} (imported)")
    if problems:
        raise ImportProblems(problems)
    header = f"Imported from {path} by `mavctl params import`" + (f", over {base}" if base else "") + "."
    return toml_text(raw, header, extends), notes


# --------------------------------------------------------------------------- the reference

def _md(text: str) -> str:
    return str(text).replace("|", "\\|")


def reference_markdown(decls=None) -> str:
    """params/README.md: every parameter of the declaration."""
    decls = paramdecl.DECLS if decls is None else list(decls)
    schema = paramdecl.file_specs(decls)
    specs = {s.key: s for s in schema}
    vehicle = {s.vehicle: s for s in paramdecl.vehicle_specs(decls)}
    out = [
        "# Parameters",
        "",
        "<!-- Generated from mavctl/paramdecl.py by `mavctl params reference -o params/README.md`;",
        "     tests/test_params_system.py fails when this file is out of date. -->",
        "",
        "Every tunable value is declared once, in `mavctl/paramdecl.py`.  The keys of",
        "a params file (`params/*.toml`, checked by `mavctl params check`) and the",
        "simulated vehicle's PARAM table (`sim_bridge/params.py`, what a ground station",
        "sees of `sim-bridge`) are both built from it.  Values are SI.  A params file may",
        "start with `extends = \"other.toml\"` (relative to it): the other file's keys, then",
        "its own over them.",
        "",
        "- *name* is the PX4-style name (at most 16 characters) of the client's parameter",
        "  and of a QGroundControl `.params` export (`mavctl params export FILE --format qgc`,",
        "  read back by `mavctl params import`); a per-axis value has one name per axis,",
        "  NAME_X/_Y/_Z or NAME_R/_P/_Y, and a string the index of its value among its",
        "  choices (0 for the first).",
        "- *range*: `[` `]` include the end, `(` `)` exclude it.  *default* `required`: the",
        "  file must give it; `derived`: computed from other keys when absent.",
        "- *vehicle*: the name of the same value in the vehicle's PARAM table (its default",
        "  comes from the params file `sim-bridge --params` loads), with the vehicle's",
        "  range where it is narrower.",
        "",
    ]
    sections = []
    for s in schema:
        sec = s.key.split(".")[0]
        if sec not in sections:
            sections.append(sec)
    for sec in sections:
        out += [f"## [{sec}]", "", "| key | name | unit | range | default | vehicle | meaning |",
                "|---|---|---|---|---|---|---|"]
        for s in schema:
            if not s.key.startswith(sec + "."):
                continue
            name = s.name if s.kind != "vec3" else f"{s.name}_{s.axes[0]}/_{s.axes[1]}/_{s.axes[2]}"
            lo, hi = paramdecl.bounds(s, specs)
            rng = (" / ".join(f"`{c}`" for c in s.choices) if s.kind == "str" else
                   range_text(lo, hi, s.lo_open, s.hi_open)) + (" (each axis)" if s.kind == "vec3" else "")
            if s.kind == "int":
                rng += ", integer"
            veh = ""
            if s.vehicle:
                vname = s.vehicle if s.kind != "vec3" else f"{s.vehicle}_{s.axes[0]}/_{s.axes[1]}/_{s.axes[2]}"
                veh = f"`{vname}`" + (f" {range_text(*s.vehicle_range)}" if s.vehicle_range else "")
            out.append(f"| `{s.key.split('.', 1)[1]}` | `{name}` | {_md(s.unit) and f'`{s.unit}`'} | {rng} | "
                       f"{_md(_default(s))} | {veh} | {_md(s.desc)} |")
        out.append("")
    out += ["## Cross-field rules", "",
            "Checked after every value is within its range (`mavctl params check` reports each",
            "one broken; a rule reading a wrong value is not applied).", ""]
    out += [f"{i}. {_md(r.doc)}" for i, r in enumerate(paramdecl.RULES, 1)]
    out += ["", "## The vehicle's own parameters", "",
            "In `sim-bridge`'s PARAM table only (not in a params file); set them with a ground",
            "station or `sim-bridge --param NAME=VALUE`.", "",
            "| name | type | unit | range | default | meaning |", "|---|---|---|---|---|---|"]
    for name, s in vehicle.items():
        if s.key:
            continue
        rng = range_text(s.lo, s.hi) + (f", one of {', '.join(str(a) for a in s.allowed)}" if s.allowed else "")
        out.append(f"| `{name}` | {s.kind} | {s.unit and f'`{s.unit}`'} | {rng} | {_short(s.default)} | "
                   f"{_md(s.desc)} |")
    order = [n for s in vehicle.values() for n in s.vehicle_names]
    out += ["", "The vehicle's PARAM index order: " + ", ".join(f"`{n}`" for n in order) + ".", ""]
    return "\n".join(out)


# --------------------------------------------------------------------------- commands

def _emit(text: str, out: str | None) -> None:
    if out:
        Path(out).write_text(text)
        print(f"wrote {out}", file=sys.stderr)
    else:
        sys.stdout.write(text)


def _check(args) -> int:
    from . import params as P
    status = 0
    for f in args.files:
        problems = P.check(f)
        for line in problems:
            print(line, file=sys.stderr)
        if problems:
            status = 2
        else:
            print(f"{f}: ok")
    return status


def _sources(path: str) -> dict[str, str]:
    """key -> "file" (set by the file itself) or the name of the file of its
    `extends` chain that set it.  The file has loaded."""
    out: dict[str, str] = {}
    chain = [Path(path)]
    while True:
        try:
            raw = tomllib.loads(chain[-1].read_text())
        except (OSError, tomllib.TOMLDecodeError, UnicodeDecodeError):
            break
        for sec, body in raw.items():
            if isinstance(body, dict):
                for k in body:
                    out.setdefault(f"{sec}.{k}", "file" if len(chain) == 1 else chain[-1].name)
        base = raw.get("extends")
        if not isinstance(base, str) or len(chain) > 32:
            break
        chain.append(chain[-1].parent / base)
    return out


def _show(args) -> int:
    from . import params as P
    loaded = P.load(args.file)
    src = _sources(args.file)
    rows = []
    for s in SCHEMA:
        if s.key not in loaded.values:
            continue
        rows.append([s.key, s.name, _short(loaded.values[s.key]), s.unit, _range(s),
                     src.get(s.key, "default")])
    print(_table(["key", "name", "value", "unit", "range", "from"], rows))
    return 0


def _same(a, b) -> bool:
    if hasattr(a, "__len__") and not isinstance(a, str) or hasattr(b, "__len__") and not isinstance(b, str):
        try:
            return list(map(float, a)) == list(map(float, b))
        except TypeError:
            return False
    return a == b


def _diff(args) -> int:
    from . import params as P
    a, b = P.load(args.a).values, P.load(args.b).values
    rows = []
    for s in SCHEMA:
        va, vb = a.get(s.key), b.get(s.key)
        if va is None and vb is None:
            continue
        if va is None or vb is None or not _same(va, vb):
            rows.append([s.key, s.name, "-" if va is None else _short(va), "-" if vb is None else _short(vb), s.unit])
    if not rows:
        print(f"{args.a} and {args.b} give the same values")
        return 0
    print(_table(["key", "name", args.a, args.b, "unit"], rows))
    return 1 if args.exit_code else 0


def _export(args) -> int:
    from . import params as P
    loaded = P.load(args.file)
    if args.format == "qgc":
        text = qgc_text(loaded.values, str(args.file), args.sysid, args.compid)
    else:
        raw: dict[str, dict] = {}
        for s in SCHEMA:
            if s.key in loaded.values:
                sec, k = s.key.split(".")
                raw.setdefault(sec, {})[k] = loaded.values[s.key]
        text = toml_text(raw, f"{args.file} with `extends` resolved and every default written out "
                              "(`mavctl params export --format toml`).")
    _emit(text, args.out)
    return 0


def _import(args) -> int:
    try:
        text, notes = import_qgc(args.file, args.base, args.out)
    except ImportProblems as e:
        for line in e.problems:
            print(line, file=sys.stderr)
        return 2
    for line in notes:
        print(line, file=sys.stderr)
    _emit(text, args.out)
    return 0


def _reference(args) -> int:
    _emit(reference_markdown(), args.out)
    return 0


def _sys_id(text: str) -> int:
    import argparse
    if not text.isdigit() or not 0 < int(text) < 256:
        raise argparse.ArgumentTypeError(f"{text!r}: a MAVLink system or component id is 1..255")
    return int(text)


def add_commands(sub) -> None:
    """Register `params` and its subcommands on the mavctl parser's subparsers."""
    p = sub.add_parser("params", help="check, show, diff, export and import parameter files",
                       description=__doc__.splitlines()[0])
    add_subcommands(p.add_subparsers(dest="params_cmd", required=True, metavar=SUBCOMMANDS))


def main(argv=None) -> int:
    """`python -m mavctl.params_cli SUBCOMMAND ...`: the same commands without
    the rest of mavctl; a bad file is one line on stderr and exit 2."""
    from . import params as P
    from .cli import OneLineParser
    p = OneLineParser(prog="mavctl params", description=__doc__.splitlines()[0])
    add_subcommands(p.add_subparsers(dest="params_cmd", required=True, metavar=SUBCOMMANDS))
    args = p.parse_args(argv)
    try:
        return args.func(args)
    except P.ParamError as e:
        print(f"mavctl: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except OSError as e:
        print(f"mavctl: {e.filename + ': ' if e.filename else ''}{e.strerror or e}", file=sys.stderr)
        return 1


def add_subcommands(ps) -> None:
    """check, show, diff, export, import, reference on a subparsers object."""

    c = ps.add_parser("check", help="every problem of each file, one line each (exit 2 if any)")
    c.add_argument("files", nargs="+", metavar="FILE")
    c.set_defaults(func=_check)

    s = ps.add_parser("show", help="every value with its unit, range and where it came from")
    s.add_argument("file", metavar="FILE")
    s.set_defaults(func=_show)

    d = ps.add_parser("diff", help="the values that differ between two files")
    d.add_argument("a", metavar="A")
    d.add_argument("b", metavar="B")
    d.add_argument("--exit-code", action="store_true", help="exit 1 if they differ")
    d.set_defaults(func=_diff)

    e = ps.add_parser("export", help="a file as QGroundControl's .params, or as one resolved TOML file")
    e.add_argument("file", metavar="FILE")
    e.add_argument("--format", choices=("qgc", "toml"), default="qgc")
    e.add_argument("-o", "--out", default=None, help="write here instead of stdout")
    e.add_argument("--sysid", type=_sys_id, default=CLIENT_SYSID, help="Vehicle-Id column (qgc; the client's)")
    e.add_argument("--compid", type=_sys_id, default=CLIENT_COMPID, help="Component-Id column (qgc; the client's)")
    e.set_defaults(func=_export)

    i = ps.add_parser("import", help="a QGroundControl .params file as a params file")
    i.add_argument("file", metavar="FILE.params")
    i.add_argument("--base", default=None, help="write a file that extends this one with what FILE.params sets")
    i.add_argument("-o", "--out", default=None, help="write here instead of stdout")
    i.set_defaults(func=_import)

    from . import params_pull
    params_pull.add_subcommand(ps)

    r = ps.add_parser("reference", help="the reference table of every parameter (params/README.md)")
    r.add_argument("-o", "--out", default=None, help="write here instead of stdout")
    r.set_defaults(func=_reference)


if __name__ == "__main__":
    sys.exit(main())
