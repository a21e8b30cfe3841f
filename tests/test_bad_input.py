"""Bad input on the command line: every case below ends with exactly one line
on stderr naming what was wrong and exit status 2, and nothing prints a
traceback.  The few legitimate inputs at the end do what they should: exit 0,
or, for a parameter file within every bound whose gains make a flight diverge,
one line naming the controller and exit status 1.

The cases run as subprocesses (`python -m mavctl ...`, `python -m sim_bridge
...`), in parallel threads, once per module; `pytest -s` prints the table of
what was tried and what happened.  None of them needs a vehicle: every `fly`
and `demo` case fails in argument checking, before anything connects or any
simulator starts (`--connect udpout:127.0.0.1:9` is a port nobody listens on,
and `--timeout 0.5` bounds the wait should a check ever be skipped).
"""

from __future__ import annotations

import math
import os
import re
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from mavctl.params import SCHEMA, SPECS, ParamError, from_dict, read_raw

ROOT = Path(__file__).resolve().parents[1]
PAPER = (ROOT / "params" / "paper.toml").read_text()
MAVCTL = ("mavctl",)
SIM = ("sim_bridge",)
NOWHERE = ("--connect", "udpout:127.0.0.1:9", "--timeout", "0.5")     # fails before connecting
FLY = ("fly", *NOWHERE)
TIMEOUT_S = 90


def _paper(old: str, new: str) -> str:
    assert old in PAPER, old
    return PAPER.replace(old, new, 1)


# name -> contents of the files the cases use ({name} in an argument is its path)
FILES = {
    "bin.toml": bytes(np.random.default_rng(1).integers(0, 256, 512, dtype=np.uint8)),
    "nul.toml": b"[vehicle]\x00\nmass = 2.0\n",
    "posK.toml": _paper("K = [2.0, 2.0, 2.0]", "K = [1e12, 1e12, 1e12]"),
    "pdobL.toml": _paper("L = [30.0, 30.0, 30.0]", "L = [1e9, 1e9, 1e9]"),
    "q23f.toml": _paper("q = 9", "q = 1e23"),
    "q23.toml": _paper("q = 9", "q = 100000000000000000000001"),
    "huge_int.toml": _paper("K = [2.0, 2.0, 2.0]", f"K = {10 ** 400}"),
    "attK.toml": _paper("K = [10.0, 10.0, 4.0]", "K = [1e9, 1e9, 4.0]"),
    "eta_inf.toml": _paper("eta = [0.2, 0.2, 0.2]", "eta = [0.2, inf, 0.2]"),
    "mass_nan.toml": _paper("mass = 2.0", "mass = nan"),
    "mass_big.toml": _paper("mass = 2.0", "mass = 1e9"),
    "adobL.toml": _paper("L = [20.0, 20.0, 20.0]", "L = 1e9"),
    "cf.toml": _paper("omega = [40.0, 40.0, 40.0]", "omega = 1e9"),
    "plant_big.toml": PAPER + "\n[plant]\nmass = 1e9\n",
    # within every bound, but far too fast for 100 Hz: c1 diverges after 3 s
    "diverges.toml": _paper("L = [30.0, 30.0, 30.0]", "L = 1000.0").replace(
        "K = [2.0, 2.0, 2.0]", "K = 100.0").replace("lambda = [1.0, 1.0, 1.0]", "lambda = 100.0"),
    "bin.csv": bytes(np.random.default_rng(2).integers(128, 256, 512, dtype=np.uint8)),
    "nul.csv": b"0,0,0,1,0\n\x00\x00\n1,0,0,1,0\n",
    "big.csv": "0,0,0,1,0\n1,1e300,0,1,0\n",
    "large.csv": "0,0,0,1,0\n1,2e6,0,1,0\n",
    "inf.csv": "0,0,0,1,0\n1,inf,0,1,0\n",
    "nan.csv": "0,0,0,1,0\n1,0,nan,1,0\n",
    "words.csv": "t,x,y,z,psi\n0,0,0,1,0\nhello,world\n",
    "short.csv": "0,0,0,1,0\n",
    "file": "not a directory\n",
    "report_bin/flight.json": bytes(range(128, 256)),
    "report_list/flight.json": "[]\n",
    "report_csv/flight.json": '{"config": {}}\n',
    "report_csv/flight.csv": bytes(range(128, 256)),
    "report_empty/.keep": "",
}

# (argv, expected exit status, a word the one stderr line must contain)
CASES = [
    # argparse: one line, naming the option
    ((*MAVCTL,), 2, "required"),
    ((*MAVCTL, "bogus"), 2, "invalid choice"),
    ((*MAVCTL, "compare", "--bogus"), 2, "--bogus"),
    ((*MAVCTL, "compare", "--duration"), 2, "--duration"),
    ((*MAVCTL, "compare", "--trajectory", "square"), 2, "--trajectory"),
    ((*MAVCTL, "compare", "--seed", "x"), 2, "--seed"),
    ((*MAVCTL, "compare", "--seed", "-1"), 2, "--seed"),
    ((*MAVCTL, *FLY, "--controller", "c9"), 2, "--controller"),
    ((*MAVCTL, *FLY, "--setpoint", "rate"), 2, "--setpoint"),
    ((*MAVCTL, *FLY, "--target", "1"), 2, "--target"),
    ((*MAVCTL, *FLY, "--target", "1,999"), 2, "--target"),
    ((*MAVCTL, "fly", "--connect", "bogus:1"), 2, "--connect"),
    ((*MAVCTL, *FLY, "--truth", "bogus:1"), 2, "--truth"),
    ((*MAVCTL, *FLY, "--ready-timeout", "-1"), 2, "--ready-timeout"),
    ((*MAVCTL, *FLY, "--controller", "autopilot", "--setpoint", "torque"), 2, "autopilot"),
    ((*MAVCTL, "px4", "table", "--controllers", "c9"), 2, "--controllers"),
    ((*MAVCTL, "px4", "table", "--controllers", "autopilot:gps_raw"), 2, "--controllers"),
    ((*MAVCTL, "px4", "table", "--px4-dir", "/nonexistent"), 2, "/nonexistent"),
    ((*MAVCTL, "px4", "table", "--px4-param", "EKF2_GPS_DELAY"), 2, "--px4-param"),
    ((*MAVCTL, "demo", "--port", "70000"), 2, "--port"),
    ((*MAVCTL, "report"), 2, "dir"),
    ((*MAVCTL, "oracle", "--controller", "c9"), 2, "--controller"),
    ((*MAVCTL, "oracle", "--trajectory", "square"), 2, "--trajectory"),
    ((*MAVCTL, "oracle", "--duration", "3"), 2, "--duration"),
    ((*MAVCTL, "oracle", "--seeds", "x"), 2, "--seeds"),
    ((*MAVCTL, "relay"), 2, "--listen"),
    ((*MAVCTL, "relay", "--listen", "127.0.0.1:0", "--vehicle", "127.0.0.1:9", "--drop", "2"), 2, "--drop"),
    ((*MAVCTL, "relay", "--listen", "x", "--vehicle", "127.0.0.1:9"), 2, "--listen"),
    ((*MAVCTL, "relay", "--listen", "127.0.0.1:0", "--vehicle", "127.0.0.1:9", "-q", "--stats", "{file}/sub"), 2,
     "--stats"),
    ((*SIM, "--bogus"), 2, "--bogus"),
    ((*SIM, "--gps-delay", "sometimes"), 2, "--gps-delay"),
    ((*SIM, "--bind", "127.0.0.1:99999"), 2, "--bind"),
    ((*SIM, "--param", "SIM_GPS_NOISE"), 2, "--param"),
    # numbers: finite, positive where a duration or a rate is meant, bounded
    ((*MAVCTL, "compare", "--duration", "0"), 2, "--duration"),
    ((*MAVCTL, "compare", "--duration", "-1"), 2, "--duration"),
    ((*MAVCTL, "compare", "--duration", "nan"), 2, "--duration"),
    ((*MAVCTL, "compare", "--duration", "inf"), 2, "--duration"),
    ((*MAVCTL, "compare", "--duration", "1e9"), 2, "--duration"),
    ((*MAVCTL, "compare", "--duration", "abc"), 2, "--duration"),
    ((*MAVCTL, "compare", "--settle", "-1"), 2, "--settle"),
    ((*MAVCTL, "compare", "--settle", "nan"), 2, "--settle"),
    ((*MAVCTL, *FLY, "--duration", "inf"), 2, "--duration"),
    ((*MAVCTL, *FLY, "--duration", "0"), 2, "--duration"),
    ((*MAVCTL, *FLY, "--rate", "0"), 2, "--rate"),
    ((*MAVCTL, *FLY, "--rate", "1e9"), 2, "--rate"),
    ((*MAVCTL, *FLY, "--rate", "nan"), 2, "--rate"),
    ((*MAVCTL, *FLY, "--prestream", "1e9"), 2, "--prestream"),
    ((*MAVCTL, *FLY, "--prestream", "-1"), 2, "--prestream"),
    ((*MAVCTL, "fly", "--timeout", "0"), 2, "--timeout"),
    ((*MAVCTL, "fly", "--timeout", "inf"), 2, "--timeout"),
    ((*MAVCTL, *FLY, "--link-timeout", "nan"), 2, "--link-timeout"),
    ((*MAVCTL, *FLY, "--settle", "inf"), 2, "--settle"),
    ((*MAVCTL, "demo", "--duration", "inf"), 2, "--duration"),
    ((*MAVCTL, "demo", "--rate", "5000"), 2, "--rate"),
    ((*SIM, "--duration", "inf"), 2, "--duration"),
    ((*SIM, "--duration", "-1"), 2, "--duration"),
    ((*SIM, "--speed", "0"), 2, "--speed"),
    ((*SIM, "--speed", "1e9"), 2, "--speed"),
    ((*SIM, "--lockstep-timeout", "nan"), 2, "--lockstep-timeout"),
    ((*SIM, "--lockstep-spin", "11"), 2, "at most 10 ms"),
    ((*SIM, "--lockstep-spin", "-0.5"), 2, "--lockstep-spin"),
    ((*SIM, "--gps-noise", "-1"), 2, "--gps-noise"),
    ((*SIM, "--seed", "-1"), 2, "--seed"),
    ((*SIM, "--param", "SIM_GPS_NOISE=nan"), 2, "SIM_GPS_NOISE"),
    # parameter files: unreadable, or values out of the schema's bounds
    ((*MAVCTL, "compare", "--params", "{bin.toml}"), 2, "not UTF-8"),
    ((*MAVCTL, *FLY, "--params", "{bin.toml}"), 2, "not UTF-8"),
    ((*MAVCTL, "demo", "--params", "{bin.toml}"), 2, "not UTF-8"),
    ((*SIM, "--params", "{bin.toml}"), 2, "not UTF-8"),
    ((*MAVCTL, "compare", "--params", "{nul.toml}"), 2, "TOML"),
    ((*MAVCTL, "compare", "--params", "{missing.toml}"), 2, "no such"),
    ((*MAVCTL, "compare", "--params", "{report_empty}"), 2, "directory"),
    ((*MAVCTL, "compare", "--params", "{posK.toml}"), 2, "position.K"),
    ((*SIM, "--params", "{posK.toml}"), 2, "position.K"),
    ((*MAVCTL, "compare", "--params", "{pdobL.toml}"), 2, "position_dob.L"),
    ((*MAVCTL, "compare", "--params", "{q23f.toml}"), 2, "attitude.q"),
    ((*MAVCTL, "compare", "--params", "{q23.toml}"), 2, "attitude.q"),
    ((*MAVCTL, "compare", "--params", "{huge_int.toml}"), 2, "position.K"),
    ((*MAVCTL, "compare", "--params", "{attK.toml}"), 2, "attitude.K"),
    ((*MAVCTL, "compare", "--params", "{eta_inf.toml}"), 2, "attitude.eta"),
    ((*MAVCTL, "compare", "--params", "{mass_nan.toml}"), 2, "vehicle.mass"),
    ((*MAVCTL, *FLY, "--params", "{mass_big.toml}"), 2, "vehicle.mass"),
    ((*MAVCTL, "compare", "--params", "{adobL.toml}"), 2, "attitude_dob.L"),
    ((*MAVCTL, "compare", "--params", "{cf.toml}"), 2, "command_filter.omega"),
    ((*SIM, "--params", "{plant_big.toml}"), 2, "plant.mass"),
    # trajectory CSVs
    ((*MAVCTL, *FLY, "--trajectory", "{bin.csv}"), 2, "not UTF-8"),
    ((*MAVCTL, "demo", "--trajectory", "{bin.csv}"), 2, "not UTF-8"),
    ((*MAVCTL, *FLY, "--trajectory", "{nul.csv}"), 2, "NUL"),
    ((*MAVCTL, *FLY, "--trajectory", "{big.csv}"), 2, "1e+300"),
    ((*MAVCTL, *FLY, "--trajectory", "{large.csv}"), 2, "2e+06"),
    ((*MAVCTL, *FLY, "--trajectory", "{inf.csv}"), 2, "finite"),
    ((*MAVCTL, *FLY, "--trajectory", "{nan.csv}"), 2, "finite"),
    ((*MAVCTL, *FLY, "--trajectory", "{words.csv}"), 2, "line 3"),
    ((*MAVCTL, *FLY, "--trajectory", "{short.csv}"), 2, "two rows"),
    ((*MAVCTL, *FLY, "--trajectory", "{report_empty}"), 2, "directory"),
    ((*MAVCTL, *FLY, "--trajectory", "{missing.csv}"), 2, "no such file"),
    ((*MAVCTL, *FLY, "--trajectory", "/dev/zero"), 2, "not a regular file"),
    # --out: an existing file, a path under a file, a path that cannot be made
    ((*MAVCTL, *FLY, "--out", "{file}"), 2, "--out"),
    ((*MAVCTL, *FLY, "--out", "{file}/sub"), 2, "--out"),
    ((*MAVCTL, *FLY, "--out", "/proc/mavctl-no-such-dir/out"), 2, "--out"),
    ((*MAVCTL, "compare", "--duration", "1", "--out", "{file}"), 2, "--out"),
    ((*MAVCTL, "compare", "--duration", "1", "--out", "{file}/sub"), 2, "--out"),
    ((*MAVCTL, "compare", "--over-mavlink", "--duration", "1", "--out", "{file}"), 2, "--out"),
    ((*MAVCTL, "demo", "--out", "{file}"), 2, "--out"),
    # report on what is not a flight's output directory
    ((*MAVCTL, "report", "{file}"), 2, "not a directory"),
    ((*MAVCTL, "report", "{missing_dir}"), 2, "no such directory"),
    ((*MAVCTL, "report", "{report_empty}"), 2, "flight.json"),
    ((*MAVCTL, "report", "{report_bin}"), 2, "flight.json"),
    ((*MAVCTL, "report", "{report_list}"), 2, "flight.json"),
    ((*MAVCTL, "report", "{report_csv}"), 2, "flight.csv"),
    # legitimate inputs: they work, or fail in one line (no traceback either)
    # L dt >= 2: the schema's cross-field rule refuses it before flying
    ((*MAVCTL, "compare", "--params", "{diverges.toml}", "--duration", "5"), 2, "position_dob.L"),
    ((*MAVCTL, "--help"), 0, None),
    ((*MAVCTL, "relay", "--help"), 0, None),
    ((*SIM, "--help"), 0, None),
    ((*MAVCTL, "compare", "--trajectory", "hover", "--duration", "0.3", "--settle", "0"), 0, None),
]


def _ids():
    return [f"{n:02d}:" + " ".join(a[1:] if a[0] == "mavctl" else ("sim-bridge", *a[1:]))[:60]
            for n, (a, _, _) in enumerate(CASES)]


@pytest.fixture(scope="module")
def outcomes(tmp_path_factory):
    d = tmp_path_factory.mktemp("bad_input")
    for name, body in FILES.items():
        f = d / name
        f.parent.mkdir(parents=True, exist_ok=True)
        f.write_bytes(body if isinstance(body, bytes) else body.encode())
    names = {n: str(d / n) for n in FILES}
    names.update({n.split("/")[0]: str(d / n.split("/")[0]) for n in FILES if "/" in n})
    names.update({"missing.toml": str(d / "missing.toml"), "missing.csv": str(d / "missing.csv"),
                  "missing_dir": str(d / "missing_dir")})

    def run(case):
        argv, _, _ = case
        module, *rest = argv
        args = [re.sub(r"\{([^}]+)\}", lambda m: names[m.group(1)], a) for a in rest]
        t0 = time.monotonic()
        r = subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, capture_output=True, text=True,
                           timeout=TIMEOUT_S)
        return r.returncode, r.stdout, r.stderr, time.monotonic() - t0

    with ThreadPoolExecutor(max_workers=max(2, min(8, 2 * (os.cpu_count() or 2)))) as ex:
        results = list(ex.map(run, CASES))
    print(f"\n{'exit':>4} {'want':>4} {'s':>5}  command -> stderr")
    for (argv, want, _), (rc, out, err, dt) in zip(CASES, results):
        line = err.strip().splitlines()
        shown = line[0] if len(line) == 1 else f"<{len(line)} lines>" if line else "<nothing>"
        cmd = " ".join(("sim-bridge" if argv[0] == "sim_bridge" else "mavctl", *argv[1:]))
        print(f"{rc:>4} {want:>4} {dt:5.1f}  {cmd}\n{'':17}-> {shown}")
    return results


@pytest.mark.parametrize("n", range(len(CASES)), ids=_ids())
def test_bad_input_is_one_line_and_status_2(outcomes, n):
    argv, want, word = CASES[n]
    rc, out, err, _ = outcomes[n]
    assert "Traceback" not in out + err, err
    assert rc == want, (rc, err)
    if want == 0:
        return
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert word in lines[0], (word, lines[0])
    assert lines[0].startswith(("mavctl", "sim-bridge")), lines[0]


# --------------------------------------------------------------------------- the schema's bounds

GAINS = ("position.lambda", "position.K", "position_dob.L", "delay_observer.kv", "delay_observer.kb",
         "attitude.lambda", "attitude.K", "attitude.eta", "attitude.delta", "attitude_dob.L",
         "command_filter.omega", "command_filter.zeta", "position_dob.filter")


def test_every_number_in_the_schema_has_an_upper_bound():
    # [plant] constants take the bound of their [vehicle] counterpart (params._check_value)
    unbounded = [s.key for s in SCHEMA if s.kind in ("float", "vec3", "int") and s.hi is None
                 and not (s.key.startswith("plant.") and f"vehicle.{s.key[6:]}" in SPECS)]
    assert not unbounded, unbounded


@pytest.mark.parametrize("key", GAINS)
def test_a_gain_at_its_bound_loads_and_above_it_is_refused(key):
    spec = SPECS[key]
    section, name = key.split(".")
    for value, ok in ((spec.hi, True), (spec.hi * 1.01, False), (math.inf, False), (1e300, False)):
        raw = read_raw(ROOT / "params" / "paper.toml")
        raw[section][name] = value
        if key.endswith("dob.L"):
            raw["scenario"]["control_rate"] = 2000.0      # L dt < 2 (the cross-field rule) holds at the bound
        if ok:
            from_dict(raw, "paper.toml")
            continue
        with pytest.raises(ParamError) as e:
            from_dict(raw, "paper.toml")
        assert f": {key}:" in str(e.value) and "\n" not in str(e.value), str(e.value)


def test_integer_exponents_are_bounded_without_overflow():
    for value in (99, 101, 10 ** 23 + 1, 10 ** 400 + 1):
        raw = read_raw(ROOT / "params" / "paper.toml")
        raw["attitude"]["q"] = value
        if value <= 99:
            assert from_dict(raw).controller.attitude is not None
            continue
        with pytest.raises(ParamError, match=r"attitude\.q: must be <= 99") as e:
            from_dict(raw)
        assert len(str(e.value)) < 200
