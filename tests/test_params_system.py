"""One parameter system: one declaration (mavctl/paramdecl.py) behind the
params files' schema, the vehicle's PARAM table and params/README.md; a
checker that reports every problem; `mavctl params check/show/diff/export/
import`, with QGroundControl's .params format."""

from __future__ import annotations

import math

import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from mavctl import paramdecl, params_cli
from mavctl.cli import OneLineParser
from mavctl.params import SCHEMA, SPECS, ParamError, check, load
from sim_bridge import params as simparams

ROOT = Path(__file__).resolve().parents[1]
FILES = sorted((ROOT / "params").glob("*.toml"))
PAPER = (ROOT / "params" / "paper.toml").read_text()


def run(argv, capsys):
    """`mavctl params ARGV` through add_commands (what mavctl.cli hooks in);
    a ParamError is the one line mavctl.cli.main prints."""
    p = OneLineParser(prog="mavctl")
    params_cli.add_commands(p.add_subparsers(dest="cmd", required=True))
    args = p.parse_args(["params", *map(str, argv)])
    try:
        rc = args.func(args)
    except ParamError as e:
        print(f"mavctl: {e}", file=sys.stderr)
        rc = 2
    out = capsys.readouterr()
    return rc, out.out, out.err


def same_values(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    return all(np.array_equal(np.asarray(a[k]), np.asarray(b[k])) if not isinstance(a[k], str) else a[k] == b[k]
               for k in a)


# --------------------------------------------------------------------------- check

def test_every_file_in_params_passes_check(capsys):
    assert FILES
    for f in FILES:
        assert check(f) == [], f
    rc, out, err = run(["check", *FILES], capsys)
    assert rc == 0 and err == "" and out.count(": ok") == len(FILES)


FIVE = [  # (old, new, key, rule): five different kinds of mistake
    ("mass = 2.0", "mass = 2.0\nmass_typo = 1", "vehicle.mass_typo", "unknown key"),
    ("gravity = 9.8                   # m/s^2\n", "", "vehicle.gravity", "missing"),
    ("K = [10.0, 10.0, 4.0]", "K = [10.0, 10.0]", "attitude.K", "list of 3 numbers"),
    ("max_tilt = 0.35", "max_tilt = 2.0", "position.max_tilt", "must be < 1.5708"),
    ("p = 7", "p = 11", "attitude.p", "less than attitude.q"),
]


def test_a_file_with_five_mistakes_reports_all_five(tmp_path, capsys):
    text = PAPER
    for old, new, _, _ in FIVE:
        assert old in text, old
        text = text.replace(old, new, 1)
    f = tmp_path / "five.toml"
    f.write_text(text)
    lines = check(f)
    assert len(lines) == 5, lines
    for _, _, key, rule in FIVE:
        mine = [ln for ln in lines if ln.startswith(f"{f}: {key}: ")]
        assert len(mine) == 1 and rule in mine[0], (key, rule, lines)
    # load still raises the first of them, in the same words
    with pytest.raises(ParamError) as e:
        load(f)
    assert str(e.value) == lines[0]
    rc, out, err = run(["check", f], capsys)
    assert rc == 2 and err.splitlines() == lines and out == ""


def test_check_reports_independent_rules_and_skips_those_reading_a_wrong_value(tmp_path):
    f = tmp_path / "rules.toml"
    f.write_text(PAPER.replace("p = 7", "p = 6").replace("q = 9", "q = 8")
                 .replace("delay_max = 1.0                 # s\ndelay_model", "delay_max = 2.0\ndelay_model")
                 + "\n[link]\nlatency = 0.0\njitter = 0.001\n[plant]\nmass = 2.1\nmass_scale = 1.1\n")
    lines = check(f)
    keys = [ln.split(": ")[1] for ln in lines]
    assert keys == ["attitude.p", "attitude.q", "scenario.delay_max", "link.jitter", "plant.mass"], lines
    # a wrong value is one line, not also every rule that reads it
    f.write_text(PAPER.replace("kn = [0.6, 0.6, 0.6]", 'kn = "fast"'))
    assert [ln.split(": ")[1] for ln in check(f)] == ["delay_observer.kn"]
    f.write_text("[vehicle\n")
    assert len(check(f)) == 1 and "not valid TOML" in check(f)[0]


# --------------------------------------------------------------------------- QGroundControl

@pytest.mark.parametrize("name", [f.name for f in FILES])
def test_qgc_export_reads_back_the_same_values(tmp_path, capsys, name):
    src = ROOT / "params" / name
    out = tmp_path / f"{src.stem}.params"
    rc, _, _ = run(["export", src, "--format", "qgc", "-o", out], capsys)
    assert rc == 0
    text = out.read_text()
    assert text.startswith("# Onboard parameters for Vehicle 245\n") and params_cli.QGC_HEADER in text
    rows = [ln.split("\t") for ln in text.splitlines() if not ln.startswith("#")]
    assert rows and all(len(r) == 5 and r[:2] == ["245", "191"] and r[4] in ("6", "9") for r in rows)
    assert len({r[2] for r in rows}) == len(rows) and all(len(r[2]) <= 16 for r in rows)
    back = tmp_path / f"{src.stem}.toml"
    rc, _, err = run(["import", out, "-o", back], capsys)
    assert rc == 0, err
    assert "extends =" not in back.read_text()
    assert same_values(load(src).values, load(back).values)


def test_toml_export_resolves_extends_and_defaults(tmp_path, capsys):
    out = tmp_path / "flat.toml"
    rc, _, _ = run(["export", ROOT / "params" / "sitl.toml", "--format", "toml", "-o", out], capsys)
    assert rc == 0 and "extends =" not in out.read_text()
    assert same_values(load(ROOT / "params" / "sitl.toml").values, load(out).values)
    rc, out_text, _ = run(["diff", ROOT / "params" / "sitl.toml", out, "--exit-code"], capsys)
    assert rc == 0 and "same values" in out_text


HAND = """\
# Onboard parameters for Vehicle 1
#
# Vehicle-Id Component-Id Name Value Type
1\t1\tPSMC_LAM_X\t1.2\t9
1\t1\tPSMC_LAM_Y\t1.2\t9
1\t1\tPSMC_LAM_Z\t1.5\t9
1\t1\tASMC_LAM_Y\t0.800000011920928955\t9
1\t1\tASMC_P\t5\t6
1\t1\tSCN_DLY_MODEL\t4\t6
1    1    SNS_GPS_RATE    20    9
1\t1\tSIM_GPS_NOISE\t0.019999999552965164\t9
1\t1\tCOM_OF_LOSS_T\t2.5\t9
"""


def test_a_hand_written_qgc_file_imports(tmp_path, capsys):
    f = tmp_path / "tuned.params"
    f.write_text(HAND)
    out = tmp_path / "sub" / "tuned.toml"
    out.parent.mkdir()
    rc, _, err = run(["import", f, "--base", ROOT / "params" / "paper.toml", "-o", out], capsys)
    assert rc == 0, err
    assert "COM_OF_LOSS_T" in err and "skipped" in err          # the vehicle's own parameter
    assert 'extends = "../' in out.read_text()
    v = load(out).values
    base = load(ROOT / "params" / "paper.toml").values
    np.testing.assert_array_equal(v["position.lambda"], [1.2, 1.2, 1.5])
    # attitude gains are per roll, pitch, yaw: ASMC_LAM_Y is the yaw's; roll and pitch stay paper.toml's
    np.testing.assert_array_equal(v["attitude.lambda"], [*base["attitude.lambda"][:2], 0.8])
    assert v["attitude.p"] == 5 and v["scenario.delay_model"] == "paper"
    assert v["sensors.gps_rate"] == 20.0 and v["sensors.gps_noise"] == 0.02     # a float32 read as written
    changed = {k for k in v if not np.array_equal(np.asarray(v[k]), np.asarray(base[k]))}
    assert changed == {"position.lambda", "attitude.lambda", "attitude.p", "scenario.delay_model",
                       "sensors.gps_rate", "sensors.gps_noise"}


def test_the_vehicles_per_axis_names_import_as_their_file_keys():
    # a ground station's save of sim-bridge's table: the inner loop's SIM_ATT_K_R is attitude.K's roll
    named, problems, _ = params_cli.read_qgc("1\t1\tSIM_ATT_K_R\t9.0\t9\n1\t1\tSIM_ACF_ZETA\t0.9\t9\n")
    assert named == {"ASMC_K_R": 9.0, "ACF_ZETA": 0.9} and not problems


def test_a_bad_qgc_file_reports_every_problem(tmp_path, capsys):
    f = tmp_path / "bad.params"
    f.write_text(textwrap.dedent("""\
        # Vehicle-Id Component-Id Name Value Type
        1\t1\tPSMC_LAM_X\t1.2\t9
        1\t1\tNO_SUCH_PARAM\t1\t9
        1\t1\tASMC_DELTA\tfast\t9
        1\t1\tASMC_Q\t9.5\t6
        1\t1\tSCN_TRAJ\t7\t6
        1\t1\tASMC_VSIG
        """))
    rc, out, err = run(["import", f], capsys)
    lines = err.splitlines()
    assert rc == 2 and out == "", err
    for word in ("NO_SUCH_PARAM: unknown parameter", "ASMC_DELTA: not a number", "expected 5 fields",
                 "ASMC_Q: must be an integer", "SCN_TRAJ: must be 0..3", "PSMC_LAM_Y: position.lambda needs all three"):
        assert sum(word in ln for ln in lines) == 1, (word, lines)
    assert len(lines) == 6
    # mapped, but the params file it makes is incomplete: the checker's lines
    f.write_text("1\t1\tPSMC_LAM_X\t1.2\t9\n1\t1\tPSMC_LAM_Y\t1.2\t9\n1\t1\tPSMC_LAM_Z\t1.2\t9\n")
    rc, _, err = run(["import", f], capsys)
    assert rc == 2 and "vehicle.mass: missing" in err and len(err.splitlines()) > 5


def test_float32_values_are_read_as_written():
    assert params_cli._float32_clean(0.150000005960464478) == 0.15
    assert params_cli._float32_clean(1.0471975511965976) == 1.0471975511965976     # a double: kept
    assert params_cli._float32_clean(9.8e-06) == 9.8e-06


# --------------------------------------------------------------------------- one declaration

def test_the_vehicle_table_and_the_file_schema_come_from_the_declaration():
    assert SCHEMA == paramdecl.file_specs() and SCHEMA == tuple(d for d in paramdecl.DECLS if d.key)
    assert [d.name for d in simparams.DEFS] == [n for s in paramdecl.vehicle_specs() for n in s.vehicle_names]
    assert [d.name for d in simparams.DEFS][:len(paramdecl.VEHICLE_ORDER)] == list(paramdecl.VEHICLE_ORDER)
    # a mirrored key is declared once: the vehicle's unit, range, default and meaning are the file's
    mirrored = [d for d in simparams.DEFS if d.key]
    # 17 (SIM_VEL_BIAS_Z with them), the px4 estimator mode's nine (SIM_EST_*, EKF2_GPS_DELAY), and the NFTSMC inner loop's five
    # vec3 (SIM_ATT_LAM/K/ETA, SIM_ADOB_L, SIM_ACF_OMEGA: _R/_P/_Y each), three SIM_ACF_* numbers and
    # [autopilot]'s eleven MPC_* and its inner_loop (SIM_INNER_LOOP)
    assert len(mirrored) == 26 + 15 + 3 + 11 + 1
    for d in mirrored:
        s = SPECS[d.key]
        assert d.unit == s.unit and d.desc.startswith(s.desc)
        assert (d.lo, d.hi) == (s.vehicle_range or ((0, len(s.choices) - 1) if s.choices else (s.lo, s.hi)))
        want = s.choices.index(s.default) if s.choices else s.default
        assert math.isnan(d.default) if want is None else d.default == want      # NaN: the file must give it
        assert (d.axis is not None) == (s.kind == "vec3")
    over = simparams.overrides_from_params(load(ROOT / "params" / "x500.toml"))
    assert [over[f"SIM_ATT_K_{a}"] for a in "RPY"] == [15.0, 15.0, 10.0]        # x500.toml's attitude.K
    # the vehicle's GPS delay mode is the index of scenario.delay_model's choices
    from mavctl.sim.sensors import DelayKind
    for i, label in enumerate(SPECS["scenario.delay_model"].choices):
        assert DelayKind(i).label == label
    over = simparams.overrides_from_params(load(ROOT / "params" / "sitl.toml"))
    assert over["SIM_GPS_DLY_MODE"] == int(DelayKind.PAPER) and over["SIM_LINK_LAT"] == 0.025
    assert list(over)[0] == "SIM_GPS_DLY_MAX"               # max before min
    # the client's PARAM names: unique, PX4-style, distinct from the vehicle's
    names = [n for s in SCHEMA for n in s.px4_names]
    assert len(set(names)) == len(names) and all(len(n) <= 16 and n == n.upper() for n in names)
    assert not set(names) & {d.name for d in simparams.DEFS}


EXTRA = """
import numpy as np
from mavctl import paramdecl as D
D.DECLS.append(D.Spec("sensors.baro_noise", "SNS_BARO_NOISE", "m", "float", lo=0.0, hi=5.0, default=0.0,
                      desc="barometer noise std", vehicle="SIM_BARO_NOISE"))
D.DECLS.append(D.vehicle_param("SIM_WIND", "float", 0.0, 0.0, 20.0, "m/s", "wind speed"))
from mavctl import params as P, params_cli
from sim_bridge import params as S
assert "sensors.baro_noise" in P.SPECS and "SIM_WIND" not in [s.name for s in P.SCHEMA]
names = [d.name for d in S.DEFS]
assert names[-2:] == ["SIM_BARO_NOISE", "SIM_WIND"] and names[:len(D.VEHICLE_ORDER)] == list(D.VEHICLE_ORDER), names
d = S.DEFS[-2]
assert (d.key, d.lo, d.hi, d.default, d.unit) == ("sensors.baro_noise", 0.0, 5.0, 0.0, "m")
raw = P.read_raw("params/paper.toml")
raw["sensors"]["baro_noise"] = 0.3
loaded = P.from_dict(raw)
assert loaded.values["sensors.baro_noise"] == 0.3
assert S.overrides_from_params(loaded)["SIM_BARO_NOISE"] == 0.3
t = S.ParamTable(S.overrides_from_params(loaded))
assert t["SIM_BARO_NOISE"] == 0.3 and t["SIM_WIND"] == 0.0
try:
    t.set("SIM_BARO_NOISE", 6.0)
    raise SystemExit("not refused")
except S.ParamRefused:
    pass
raw["sensors"]["baro_noise"] = 6.0
assert any("sensors.baro_noise: must be <= 5 m" in ln for ln in P.check_raw(raw))
md = params_cli.reference_markdown()
assert "`SNS_BARO_NOISE`" in md and "`SIM_BARO_NOISE`" in md and "`SIM_WIND`" in md
assert ("SNS_BARO_NOISE", 0.3, 9) in D.to_px4(loaded.values)
print("ok")
"""


def test_adding_one_declaration_makes_it_appear_in_both_tables():
    # before mavctl.params and sim_bridge.params are imported, one entry added to the declaration
    r = subprocess.run([sys.executable, "-c", EXTRA], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode == 0 and r.stdout.strip() == "ok", r.stderr
    # and without a new process: the builders over a longer declaration
    extra = paramdecl.Spec("link.loss", "LNK_LOSS", "", "float", lo=0.0, hi=0.5, default=0.0,
                           desc="datagram loss", vehicle="SIM_LINK_LOSS")
    decls = [*paramdecl.DECLS, extra]
    assert extra in paramdecl.file_specs(decls)
    assert simparams.build_defs(decls)[-1].name == "SIM_LINK_LOSS"
    assert "`LNK_LOSS`" in params_cli.reference_markdown(decls)


def test_a_vec3_vehicle_parameter_is_one_per_axis_and_must_mirror_a_file_key():
    vec = paramdecl.Spec("position.extra", "PSMC_EXTRA", "", "vec3", lo=0.0, hi=1.0, default=0.5, vehicle="SIM_X")
    defs = simparams.build_defs([*paramdecl.DECLS, vec])[-3:]
    assert [(d.name, d.key, d.axis, d.default) for d in defs] == \
        [(f"SIM_X_{a}", "position.extra", i, 0.5) for i, a in enumerate("XYZ")]
    assert [d.encode([0.1, 0.2, 0.3]) for d in defs] == [0.1, 0.2, 0.3] and defs[1].encode(0.7) == 0.7
    own = paramdecl.Spec(None, "SIM_Y", "", "vec3", lo=0.0, hi=1.0, default=0.0, vehicle="SIM_Y")
    with pytest.raises(ValueError, match="must mirror a params file key"):
        simparams.build_defs([*paramdecl.DECLS, own])


# --------------------------------------------------------------------------- reference, show, diff

def test_params_readme_is_generated_from_the_declaration():
    committed = (ROOT / "params" / "README.md").read_text()
    assert committed == params_cli.reference_markdown(), \
        "params/README.md is out of date: run `python -m mavctl.params_cli reference -o params/README.md`"
    for s in SCHEMA:
        assert f"`{s.key.split('.', 1)[1]}`" in committed
    for d in simparams.DEFS:
        assert f"`{d.name}`" in committed


def test_show_and_diff(capsys):
    rc, out, _ = run(["show", ROOT / "params" / "sitl.toml"], capsys)
    assert rc == 0
    row = next(ln for ln in out.splitlines() if ln.startswith("sensors.gps_noise "))
    assert "SNS_GPS_NOISE" in row and "0.02" in row and " m " in row and "[0, 10]" in row and row.endswith("file")
    row = next(ln for ln in out.splitlines() if ln.startswith("vehicle.mass "))
    assert row.endswith("paper.toml") and "(0, 1000]" in row
    assert next(ln for ln in out.splitlines() if ln.startswith("guard.grace ")).endswith("default")
    rc, out, _ = run(["diff", ROOT / "params" / "paper.toml", ROOT / "params" / "sitl.toml", "--exit-code"], capsys)
    assert rc == 1
    keys = {ln.split()[0] for ln in out.splitlines()[2:]}
    assert {"sensors.gps_rate", "link.latency", "plant.mass_scale", "delay_observer.kv"} <= keys
    assert "vehicle.mass" not in keys
    rc, _, err = run(["show", ROOT / "params" / "none.toml"], capsys)
    assert rc == 2 and "no such parameter file" in err
