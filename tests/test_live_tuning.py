"""Live tuning: MAVProxy, connected to the running client's own component,
lists its parameters, changes a position gain in flight and reads it back;
the change is in the flight log at the time it was made, the tracking after
it differs as the gain predicts, and a refused value leaves the flight as it
was."""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from mavctl import paramdecl, params as P
from mavctl.mavlink.simulator import free_udp_port, start as start_sim

from mavlink_peer import Lines

pytestmark = [pytest.mark.network, pytest.mark.slow]
ROOT = Path(__file__).resolve().parents[1]
PAPER = str(ROOT / "params" / "paper.toml")
MAVPROXY = shutil.which("mavproxy.py") or os.path.join(os.path.dirname(sys.executable), "mavproxy.py")


def _show(mp, out, name) -> float:
    mp.stdin.write(f"param show {name}\n")
    mp.stdin.flush()
    return float(out.wait(name).split()[-1])


@pytest.mark.skipif(not os.path.exists(MAVPROXY), reason="MAVProxy is not installed")
def test_mavproxy_tunes_a_position_gain_in_flight(tmp_path):
    n_params = len(paramdecl.to_px4(P.load(PAPER).values))
    plink = free_udp_port()
    with start_sim(PAPER, seed=1, lockstep=True, log_path=tmp_path / "sim.log") as sim:
        fly = subprocess.Popen([sys.executable, "-m", "mavctl", "fly", "--connect", sim.connect, "--params", PAPER,
                                "--duration", "40", "--prestream", "30", "--out", str(tmp_path / "fly"),
                                "--no-report", "-v", "--param-link", f"udpin:127.0.0.1:{plink}",
                                "--save-params", str(tmp_path / "tuned.toml")],
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        fout = Lines(fly.stdout)
        mp = subprocess.Popen([sys.executable, MAVPROXY, f"--master=udpout:127.0.0.1:{plink}", "--nowait",
                               "--target-system=245", "--target-component=191", f"--state-basedir={tmp_path}",
                               f"--logfile={tmp_path}/mp.tlog"], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                              stderr=subprocess.STDOUT, text=True, cwd=tmp_path)
        out = Lines(mp.stdout)
        try:
            out.wait(f"Received {n_params} parameters")             # the whole table, during the prestream
            assert _show(mp, out, "PSMC_K_X") == 2.0
            fout.wait("flying infinity", timeout=60)
            time.sleep(0.8)                                          # some of the trajectory with K 2
            mp.stdin.write("param set PSMC_K_X 0.3\n")
            mp.stdin.write("param set PSMC_LAM_Y 1e9\n")             # out of range: refused
            mp.stdin.flush()
            time.sleep(0.5)
            assert _show(mp, out, "PSMC_K_X") == pytest.approx(0.3, rel=1e-6)
            assert _show(mp, out, "PSMC_LAM_Y") == 1.0                # the old value came back
            code = fly.wait(timeout=120)
        finally:
            mp.kill()
            mp.wait(10)
            if fly.poll() is None:
                fly.kill()
    assert code == 0
    info = json.loads((tmp_path / "fly" / "flight.json").read_text())
    ch = info["param_changes"]
    assert [(c["name"], c["old"], c["new"]) for c in ch] == [("PSMC_K_X", 2.0, 0.3)]
    assert info["param_refused"] and all(r["name"] == "PSMC_LAM_Y" for r in info["param_refused"])
    # the tracking: the same lockstep flight without the change is the same flight
    # up to the change, and tracks x better after it (K 2 -> 0.3: the residual
    # disturbance is rejected about lambda K times less, 2 against 0.3)
    with start_sim(PAPER, seed=1, lockstep=True) as sim:
        subprocess.run([sys.executable, "-m", "mavctl", "fly", "--connect", sim.connect, "--params", PAPER,
                        "--duration", "40", "--prestream", "30", "--out", str(tmp_path / "base"), "--no-report"],
                       capture_output=True, text=True, timeout=180, check=True)

    def errors(d):
        rows = [r for r in csv.DictReader(open(tmp_path / d / "flight.csv")) if r["phase"] == "4"]
        return {round(float(r["t_vehicle"]), 3): abs(float(r["x"]) - float(r["x_ref"])) for r in rows}
    tuned, base = errors("fly"), errors("base")
    t_change = ch[0]["t"]
    common = sorted(set(tuned) & set(base))
    pre = [abs(tuned[t] - base[t]) for t in common if t < t_change - 0.05]
    post_t = [t for t in common if t > t_change + 5.0]
    e_tuned, e_base = np.mean([tuned[t] for t in post_t]), np.mean([base[t] for t in post_t])
    print(f"change at t = {t_change:.2f} s: before it the flights differ by {max(pre, default=0):.2e} m; "
          f"after it mean |e_x| {e_tuned:.4f} m with K_x 0.3, {e_base:.4f} m with 2.0")
    assert pre and max(pre) < 1e-6
    # what the gain predicts: the in-process flight with K_x = 0.3 from the start, settled
    from mavctl import inprocess
    raw = P.read_raw(PAPER)
    raw["position"]["K"] = [0.3, 2.0, 2.0]
    log = inprocess.fly(P.from_dict(raw, PAPER), "c4", "infinity", 60.0, 1)
    e_pred = float(np.mean(np.abs(log["x"] - log["x_ref"])[log["t"] > 20.0]))
    print(f"predicted by the in-process flight with K_x 0.3: {e_pred:.4f} m")
    assert len(post_t) > 100 and e_tuned > 1.2 * e_base
    assert e_tuned == pytest.approx(e_pred, rel=0.25)
    tuned = P.load(tmp_path / "tuned.toml")                # --save-params extends the file flown
    assert tuned.controller.position.K[0] == pytest.approx(0.3) and tuned.controller.position.K[1] == 2.0
