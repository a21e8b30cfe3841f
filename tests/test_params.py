"""Parameter files: every shipped file loads; every broken rule is named."""

import subprocess
import sys
from pathlib import Path

import pytest

from mavctl.params import SCHEMA, ParamError, load

PARAMS = sorted(Path("params").glob("*.toml"))
PAPER = Path("params/paper.toml").read_text()


def test_every_file_in_params_loads():
    assert PARAMS, "no parameter files shipped"
    for p in PARAMS:
        P = load(p)
        assert P.vehicle.thrust_max_n > P.vehicle.mass_kg * P.vehicle.gravity_m_s2


def test_schema_names_are_px4_style_and_unique():
    names = [s.name for s in SCHEMA]
    assert len(set(names)) == len(names)
    for n in names:
        assert len(n) + 2 <= 16 and n == n.upper(), n   # room for the per-axis _X suffix


def _broken(tmp_path, old, new):
    assert old in PAPER, old
    f = tmp_path / "bad.toml"
    f.write_text(PAPER.replace(old, new, 1))
    return f


@pytest.mark.parametrize("old,new,key,rule", [
    ("mass = 2.0", "mass = 2.0\nmass_typo = 1", "vehicle.mass_typo", "unknown key"),
    ("[scenario]", "[scenaro]\n[scenario]", "scenaro", "unknown section"),
    ("mass = 2.0", 'mass = "two"', "vehicle.mass", "must be a number"),
    ("K = [10.0, 10.0, 4.0]", "K = [10.0, -1.0, 4.0]", "attitude.K", "must be positive"),
    ("K = [10.0, 10.0, 4.0]", "K = [10.0, 10.0]", "attitude.K", "list of 3 numbers"),
    ("p = 7", "p = 6", "attitude.p", "positive odd integer"),
    ("p = 7", "p = 11", "attitude.p", "less than attitude.q"),
    ("q = 9", "q = 9.0", "attitude.q", "must be an integer"),
    ("varsigma = 0.01", "varsigma = 1.0", "attitude.varsigma", "must be < 1"),
    ("varsigma = 0.01", "varsigma = 0.0", "attitude.varsigma", "must be positive"),
    ("kn = [0.6, 0.6, 0.6]", "k1 = [1.2, -0.5, 1.2]\nk2 = [0.36, 0.36, 0.36]", "delay_observer.k1", "not Hurwitz"),
    ("kn = [0.6, 0.6, 0.6]", "kn = [0.6, 0.9, 0.6]", "delay_observer.kn", "unstable on y"),
    ("omega_max = 1000.0", "omega_max = 600.0", "vehicle.omega_max", "cannot lift"),
    ("delay_max = 1.0                 # s\ndelay_model", "delay_max = 1.5\ndelay_model", "scenario.delay_max",
     "exceeds delay_observer.max_delay"),
    ("max_tilt = 0.35", "max_tilt = 0.35\nlight_lambda = [1.0, 1.0, 1.0]", "position.light_K",
     "positive on every axis where position.light_lambda is"),
])
def test_a_broken_rule_names_file_key_and_rule(tmp_path, old, new, key, rule):
    f = _broken(tmp_path, old, new)
    with pytest.raises(ParamError) as e:
        load(f)
    msg = str(e.value)
    assert msg.startswith(str(f)) and f": {key}:" in msg and rule in msg, msg
    assert "\n" not in msg


def test_cli_reports_a_bad_file_in_one_line_with_status_2(tmp_path):
    f = _broken(tmp_path, "p = 7", "p = 4")
    r = subprocess.run([sys.executable, "-m", "mavctl", "compare", "--params", str(f), "--duration", "1"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "attitude.p" in lines[0] and "odd" in lines[0], r.stderr
    r = subprocess.run([sys.executable, "-m", "mavctl", "compare", "--params", str(tmp_path / "none.toml")],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "no such parameter file" in r.stderr


def test_control_package_is_pure():
    # the control library imports no MAVLink, socket, file, clock or logging module ...
    import ast
    allowed = {"__future__", "math", "enum", "dataclasses", "typing", "numpy", "scipy.linalg",
               "collections", "heapq", "bisect"}
    # ... and so is the simulated world (plant, sensors, delay lines)
    for f in [*Path("mavctl/control").glob("*.py"), *Path("mavctl/sim").glob("*.py")]:
        for node in ast.walk(ast.parse(f.read_text())):
            if isinstance(node, ast.Import):
                mods = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                mods = [] if node.level else [node.module]
            else:
                continue
            assert set(mods) <= allowed, (f, mods)
    # ... and works with pymavlink made unimportable
    code = ("import sys; sys.modules['pymavlink'] = None\n"
            "import mavctl.control.cascade, mavctl.control.reference, mavctl.control.mixer\n"
            "import mavctl.sim.world, mavctl.sim.link, mavctl.control.px4, mavctl.inprocess\n"
            "assert not [m for m, v in sys.modules.items() if v and m.startswith(('pymavlink', 'sim_bridge'))]\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
