"""Test-suite layout: which modules fly a vehicle on the wall clock.

`make test` runs the suite in two stages on two workers (pytest-xdist, one
module per worker at a time): first everything that runs on simulated time
(pure code, in-process flights, lockstep flights, subprocesses that only
check their output), then the modules below, whose vehicles run in real time
(x --speed) against MAVSDK, MAVProxy, pymavlink scripts or a relay.  Those
judge timing in wall-clock seconds, so they never share the machine with the
first stage's flights, which keep both cores busy.
"""

import pytest

REALTIME_MODULES = {
    "test_failsafes",            # relay flights and kills, faster than real time
    "test_live_tuning",          # MAVProxy tunes a gain in flight
    "test_sim_actions",          # actions and joystick over UDP, --speed 3
    "test_sim_fuzz",             # 100k bad datagrams during a real-time flight
    "test_sim_hardening",        # real-time vehicles under floods and signals
    "test_sim_mavproxy",         # MAVProxy sessions
    "test_sim_mavsdk",           # MAVSDK offboard
    "test_sim_mavsdk_examples",  # MAVSDK's own examples, --speed
    "test_sim_mission",          # missions over pymavlink, --speed 3
    "test_sim_px4_fidelity",     # PX4 users' MAVSDK and pymavlink scripts
    "test_px4_sitl",             # the real PX4 (px4): start, stop, its speed factor against the wall clock
    "test_px4_mavsdk_examples",  # MAVSDK's examples against the real PX4 (px4), PX4_SIM_SPEED_FACTOR 3
    "test_px4_fly",              # mavctl fly against the real PX4 (px4), PX4_SIM_SPEED_FACTOR 3
    "test_conformance",          # the same scenarios on the real PX4 (px4) and sim-bridge, speed 5 both
}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.module.__name__.rpartition(".")[2] in REALTIME_MODULES:
            item.add_marker(pytest.mark.realtime)


# --------------------------------------------------------------------------- a real PX4 (marker px4)
#
# Tests marked `px4` fly the real PX4 SITL binary (PX4 with its SIH simulator;
# mavctl.px4sitl) found through PX4_SITL_DIR, a PX4 build directory (a `make
# px4_sitl` build/px4_sitl_default, or ../shared/px4-sih, which .ci/run
# exports).  Without it they are skipped, saying why.  Each PX4 gets an
# instance number of its own among PX4_INSTANCES, split between the
# pytest-xdist workers, so that no two PX4s of one test run share a port.

import os  # noqa: E402

PX4_INSTANCES = range(10, 20)
_px4_live: set[int] = set()


def px4_build_dir() -> str:
    """PX4_SITL_DIR, checked; pytest.skip with the reason when unusable."""
    from mavctl.px4sitl import Px4BuildDirError, check_build_dir
    d = os.environ.get("PX4_SITL_DIR", "")
    if not d:
        pytest.skip("PX4_SITL_DIR is not set (a PX4 SITL build directory with bin/px4 and etc/, "
                    "e.g. ../shared/px4-sih; .ci/run sets it when that exists)")
    try:
        return str(check_build_dir(d))
    except Px4BuildDirError as e:
        pytest.skip(f"PX4_SITL_DIR={d}: {e}")


def _worker_instances() -> list[int]:
    """This worker's share of PX4_INSTANCES (all of them without xdist)."""
    worker = os.environ.get("PYTEST_XDIST_WORKER", "")
    count = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1") or 1)
    index = int(worker[2:]) if worker.startswith("gw") and worker[2:].isdigit() else 0
    numbers = list(PX4_INSTANCES)
    if count <= 1:
        return numbers
    per = max(1, len(numbers) // count)
    start = (index * per) % len(numbers)
    return numbers[start:start + per]


def _free_instance() -> int:
    """This worker's first instance number that no PX4 of this session holds,
    nor any other program: another test session on the machine may run PX4s
    on the same numbers (its lock file is held, or one of its ports bound)."""
    from mavctl.px4sitl import PX4_TMP_DIR, Ports, _lock_holder, ports_free
    for n in _worker_instances():
        if n in _px4_live:
            continue
        if _lock_holder(os.path.join(PX4_TMP_DIR, f"px4_lock-{n}")) is None and ports_free(Ports(n).bound):
            _px4_live.add(n)
            return n
    raise RuntimeError(f"no free PX4 instance number for this worker ({_worker_instances()}: "
                       "all in use here or by another program)")


class Px4Factory:
    """px4(speed_factor=1.0, params=None, **kw) -> a started mavctl.px4sitl.Px4Sitl
    on a free instance number of this worker, its working directory under
    pytest's temporary directory; close() stops every one it started."""

    def __init__(self, build_dir: str, tmp_factory, name: str):
        self.build_dir, self.tmp_factory, self.name = build_dir, tmp_factory, name
        self.started: list = []

    def new(self, speed_factor: float = 1.0, params: dict | None = None, **kw):
        """Not started yet: the caller starts it (it is still stopped by close()).
        Its offboard link is claimed for a free port (client_port=0): clients
        connect to its listen_url (udpin), as many as like, one after another."""
        kw.setdefault("client_port", 0)
        from mavctl.px4sitl import Px4Sitl
        n = _free_instance()
        px4 = Px4Sitl(self.build_dir, self.tmp_factory.mktemp(f"{self.name}-px4-{n}"), instance=n,
                      speed_factor=speed_factor, params=params, **kw)
        self.started.append(px4)
        return px4

    def __call__(self, speed_factor: float = 1.0, params: dict | None = None, **kw):
        from mavctl.px4sitl import Px4SitlError
        for attempt in range(3):
            px4 = self.new(speed_factor, params, **kw)
            try:
                return px4.start()
            except Px4SitlError as e:          # taken between the look and the start: another number
                if attempt == 2 or not ("in use" in str(e) or "could not bind" in str(e)):
                    raise
                self.started.remove(px4)        # keep its number out of this session's reach
        raise AssertionError("unreachable")

    def release(self, px4) -> None:
        px4.stop()
        _px4_live.discard(px4.instance)

    def close(self) -> None:
        for px4 in self.started:
            self.release(px4)
        self.started = []


@pytest.fixture
def px4_sitl(tmp_path_factory, request):
    """A factory of real PX4 SITL instances for one test (stopped after it)."""
    f = Px4Factory(px4_build_dir(), tmp_path_factory, request.node.name[:40])
    yield f
    f.close()


@pytest.fixture(scope="module")
def px4_sitl_module(tmp_path_factory, request):
    """The same for a module's fixtures (stopped after the module)."""
    f = Px4Factory(px4_build_dir(), tmp_path_factory, request.module.__name__.rpartition(".")[2])
    yield f
    f.close()
