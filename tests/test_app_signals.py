"""The flight app's life cycle under signals, failures and a missing autopilot: it always
ends with the drone landed and disarmed (or never armed) and a clear exit.

One mock-px4 (with the mocap emulator) and one flightapp, separate processes; the drone is
alone in its graph, so it takes off without waiting for anybody and waits at its start
point for START. Faults are planted with ``tests/inject.py`` (the real CLI, one method
replaced).

* SIGINT at the start point, SIGTERM in formation: land, disarm, exit 0.
* SIGTERM armed on the ground: disarm, exit 0; at the start barrier: exit 0, never armed.
* a neighbour that never comes: the start barrier times out, exit 1, never armed.
* an exception in the control cycle, in a background task or in a Zenoh input callback:
  the drone lands, exit 1.
* no PX4: one line per try, then one error line, exit 1; SIGTERM while connecting: exit 0.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from flightapp.flightlog import read_flight
from tests.support import free_tcp_port, free_udp_port

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
BIN = Path(sys.executable).parent


def solo_graph(tmp_path: Path, n: int = 1) -> Path:
    """Drone 1 of p1 alone (n = 1), or with drone 2 as its neighbour (n = 2)."""
    p1 = yaml.safe_load((DEPLOY / "graphs" / "p1.yaml").read_text())
    adjacency = [[0]] if n == 1 else [[0, 1], [1, 0]]
    graph = {"name": "solo", "drone_ids": list(range(1, n + 1)), "adjacency": adjacency,
             "leader_links": [1] + [0] * (n - 1),
             "formation": {"leader": p1["formation"]["leader"],
                           "offsets": p1["formation"]["offsets"][:n]}}  # fmt: skip
    path = tmp_path / f"solo{n}.yaml"
    path.write_text(yaml.safe_dump(graph))
    return path


def phases(log: Path) -> list[str]:
    if not log.exists():
        return []
    return [r["phase"] for r in read_flight(log).topics.get("/lifecycle", [])]


class Solo:
    """One mock and one app (``fault``: planted by tests/inject.py); the flight log is
    ``self.log``, the mock's true states ``self.truth``."""

    def __init__(self, tmp_path: Path, fault: str | None = None, *flags: str, n: int = 1) -> None:
        mav_mock, mav_app = free_udp_port(), free_udp_port()
        self.z_app, z_mock = free_tcp_port(), free_tcp_port()
        self.log, self.truth = tmp_path / "drone1.mcap", tmp_path / "truth1.mcap"
        self.mock = subprocess.Popen(
            [str(BIN / "mock-px4"), "--id", "1", "--start=1.3,0.2,0",
             "--local-port", str(mav_mock), "--remote-port", str(mav_app), "--mocap-zenoh",
             "--zenoh-listen", str(z_mock), "--zenoh-connect", str(self.z_app),
             "--swarm", "solo", "--truth-log", str(self.truth)],
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        )  # fmt: skip
        app = [str(BIN / "flightapp")]
        if fault is not None:
            app = [sys.executable, "-m", "tests.inject", fault, "--"]
        self.app = subprocess.Popen(
            [*app, "--id", "1", "--graph", str(solo_graph(tmp_path, n)),
             "--scenario", str(DEPLOY / "scenarios" / "p1.yaml"), "--px4",
             f"udpin://127.0.0.1:{mav_app}", "--swarm", "solo", "--zenoh-listen",
             str(self.z_app), "--log-dir", str(tmp_path), "--no-policy", "--duration", "30",
             *flags],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
        )  # fmt: skip

    def wait_phase(self, phase: str, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and self.app.poll() is None:
            time.sleep(0.5)
            if phase in phases(self.log):
                return
        raise AssertionError(f"never reached {phase}: {phases(self.log)}")

    def start(self) -> None:
        """The operator's START, mission time 0 in 1 s."""
        subprocess.run(
            [str(BIN / "flightapp-command"), "start", "--swarm", "solo",
             "--connect", str(self.z_app)],
            check=True, timeout=30, capture_output=True,
        )  # fmt: skip

    def finish(self, timeout_s: float = 60.0) -> tuple[int, str]:
        """The app's exit status and output; the mock stopped, its truth log closed."""
        try:
            code = self.app.wait(timeout=timeout_s)
        finally:
            if self.app.poll() is None:
                self.app.kill()
            self.mock.terminate()
            for proc in (self.app, self.mock):
                proc.wait(timeout=10)
        return code, self.app.stdout.read() if self.app.stdout else ""

    def heights(self) -> list[float]:
        return [r["pos"][2] for r in read_flight(self.truth).topics["/truth"]]


def test_sigint_while_airborne_lands_disarms_and_exits_cleanly(tmp_path: Path) -> None:
    solo = Solo(tmp_path)
    solo.wait_phase("wait_start")
    solo.app.send_signal(signal.SIGINT)
    code, out = solo.finish()
    assert code == 0, out
    seen = phases(solo.log)
    assert seen[-4:] == ["wait_start", "stopping", "land", "done"], seen
    z = solo.heights()
    assert max(z) > 1.5 and z[-1] == 0.0


def test_sigterm_in_formation_lands_disarms_and_exits_cleanly(tmp_path: Path) -> None:
    solo = Solo(tmp_path)
    solo.wait_phase("wait_start")
    solo.start()
    solo.wait_phase("formation")
    time.sleep(2.0)
    solo.app.send_signal(signal.SIGTERM)
    code, out = solo.finish()
    assert code == 0, out
    seen = phases(solo.log)
    assert seen[-4:] == ["formation", "stopping", "land", "done"], seen
    assert len(read_flight(solo.log).topics["/setpoint"]) > 150  # it did fly the formation
    assert solo.heights()[-1] == 0.0
    assert "Traceback" not in out


def test_a_neighbour_that_never_comes_stops_the_app_at_the_barrier(tmp_path: Path) -> None:
    """Drone 2 of a pair never starts: drone 1 gives up at the start barrier, unarmed."""
    solo = Solo(tmp_path, None, "--barrier-timeout", "2", n=2)
    code, out = solo.finish()
    assert code == 1, out
    lifecycle = read_flight(solo.log).topics["/lifecycle"]
    assert [r["phase"] for r in lifecycle][-2:] == ["barrier", "abort"], lifecycle
    assert lifecycle[-1]["detail"] == "neighbours [2] not seen within 2 s"
    assert max(solo.heights()) < 0.05


def test_sigterm_at_the_barrier_exits_unarmed(tmp_path: Path) -> None:
    solo = Solo(tmp_path, None, n=2)
    solo.wait_phase("barrier")
    solo.app.send_signal(signal.SIGTERM)
    code, out = solo.finish()
    assert code == 0, out
    assert phases(solo.log)[-3:] == ["barrier", "stopping", "done"], phases(solo.log)
    assert max(solo.heights()) < 0.05


def test_sigterm_armed_on_the_ground_disarms(tmp_path: Path) -> None:
    solo = Solo(tmp_path, fault="term_armed")
    code, out = solo.finish()
    assert code == 0, out
    seen = phases(solo.log)
    assert seen[-5:] == ["barrier", "arm", "stopping", "disarm", "done"], seen
    assert max(solo.heights()) < 0.05  # never left the ground


@pytest.mark.parametrize(
    ("fault", "error"),
    [
        ("cycle_raises", "FloatingPointError: injected: control cycle"),
        ("vision_raises", "ConnectionError: injected: vision task"),
        ("mocap_raises", "callback failed: KeyError: 'injected: mocap handler'"),
    ],
)
def test_an_exception_in_any_task_lands_the_drone(tmp_path: Path, fault: str, error: str) -> None:
    """Not a silent death: the task group cancels the others, the app logs why and lands."""
    solo = Solo(tmp_path, fault=fault)
    solo.wait_phase("wait_start")
    solo.start()
    code, out = solo.finish()
    assert code == 1, out
    lifecycle = read_flight(solo.log).topics["/lifecycle"]
    assert [r["phase"] for r in lifecycle][-3:] == ["formation", "abort", "land"], lifecycle
    assert lifecycle[-2]["detail"] == error
    assert f"drone 1: abort {error}" in out
    z = solo.heights()
    assert max(z) > 1.5 and z[-1] == 0.0


def no_px4(tmp_path: Path, url: str, *flags: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [str(BIN / "flightapp"), "--id", "1", "--graph", str(solo_graph(tmp_path)),
         "--scenario", str(DEPLOY / "scenarios" / "p1.yaml"), "--px4", url, "--swarm", "solo",
         "--zenoh-listen", str(free_tcp_port()), "--log-dir", str(tmp_path), *flags],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_no_px4_retries_with_one_line_each_then_exits_1(tmp_path: Path) -> None:
    url = f"udpin://127.0.0.1:{free_udp_port()}"
    proc = no_px4(tmp_path, url, "--connect-timeout", "1", "--connect-attempts", "2")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 1, err
    assert "Traceback" not in err
    lines = [line for line in err.splitlines() if " flightapp." in line]  # not MAVSDK's own
    assert len(lines) == 3, err
    assert lines[0].endswith(f"no autopilot on {url} after 1 s (try 1/2)"), lines
    assert lines[1].endswith(f"no autopilot on {url} after 1 s (try 2/2)"), lines
    assert lines[2].endswith(f"drone 1: abort no PX4 heartbeat on {url} after 2 × 1 s"), lines
    assert phases(tmp_path / "drone1.mcap")[-1] == "abort"


def test_sigterm_while_connecting_exits_0_at_once(tmp_path: Path) -> None:
    proc = no_px4(tmp_path, f"udpin://127.0.0.1:{free_udp_port()}", "--connect-timeout", "300")
    time.sleep(3.0)  # MAVSDK is up and waiting for a heartbeat
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)  # long before the 300 s try would end
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    assert phases(tmp_path / "drone1.mcap")[-1] == "done"
