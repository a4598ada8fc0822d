"""SIGINT/SIGTERM at any point: an airborne drone lands and disarms, and the app exits 0.

One mock-px4 (with the mocap emulator) and one flightapp, separate processes; the drone is
alone in its graph, so it takes off without waiting for anybody and waits at its start
point for a START that never comes.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import yaml

from flightapp.flightlog import read_flight
from tests.support import free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def solo_graph(tmp_path: Path) -> Path:
    p1 = yaml.safe_load((DEPLOY / "graphs" / "p1.yaml").read_text())
    graph = {"name": "solo", "drone_ids": [1], "adjacency": [[0]], "leader_links": [1],
             "formation": {"leader": p1["formation"]["leader"],
                           "offsets": p1["formation"]["offsets"][:1]}}  # fmt: skip
    path = tmp_path / "solo.yaml"
    path.write_text(yaml.safe_dump(graph))
    return path


def phases(log: Path) -> list[str]:
    return [r["phase"] for r in read_flight(log).topics.get("/lifecycle", [])]


def test_sigint_while_airborne_lands_disarms_and_exits_cleanly(tmp_path: Path) -> None:
    mav_mock, mav_app = free_udp_port(), free_udp_port()
    z_app, z_mock = free_tcp_port(), free_tcp_port()
    bin_dir = Path(sys.executable).parent
    mock = subprocess.Popen(
        [str(bin_dir / "mock-px4"), "--id", "1", "--start=1.3,0.2,0",
         "--local-port", str(mav_mock), "--remote-port", str(mav_app), "--mocap-zenoh",
         "--zenoh-listen", str(z_mock), "--zenoh-connect", str(z_app), "--swarm", "solo",
         "--truth-log", str(tmp_path / "truth1.mcap")],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    app = subprocess.Popen(
        [str(bin_dir / "flightapp"), "--id", "1", "--graph", str(solo_graph(tmp_path)),
         "--scenario", str(DEPLOY / "scenarios" / "p1.yaml"), "--px4",
         f"udpin://127.0.0.1:{mav_app}", "--swarm", "solo", "--zenoh-listen", str(z_app),
         "--log-dir", str(tmp_path), "--no-policy"],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    log = tmp_path / "drone1.mcap"
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            time.sleep(0.5)
            if log.exists() and "wait_start" in phases(log):
                break
        else:
            raise AssertionError("the drone never reached its start point")
        app.send_signal(signal.SIGINT)
        code = app.wait(timeout=60)
    finally:
        if app.poll() is None:
            app.kill()
        mock.terminate()  # closes its truth log
        for proc in (app, mock):
            proc.wait(timeout=10)
    assert code == 0, app.stdout.read() if app.stdout else ""
    seen = phases(log)
    assert seen[-4:] == ["wait_start", "stopping", "land", "done"], seen
    truth = read_flight(tmp_path / "truth1.mcap").topics["/truth"]
    assert max(r["pos"][2] for r in truth) > 1.5 and truth[-1]["pos"][2] == 0.0
