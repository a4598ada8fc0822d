"""``mock-px4`` as its own process: reachable on its ports; bad input exits 2 in one line."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from comms import keys, payloads
from comms.session import loopback, open_session
from tests.mavlink_gcs import Gcs
from tests.support import assert_usage_error, free_tcp_port, free_udp_port

ROOT = Path(__file__).resolve().parents[1]


def _mock(*args: str) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "mock_px4.cli", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_process_sends_heartbeats_as_its_system_id() -> None:
    gcs_port, mock_port = free_udp_port(), free_udp_port()

    async def run() -> None:
        gcs = Gcs(gcs_port, mock_port)
        await gcs.start()
        try:
            hb = await gcs.wait_for("HEARTBEAT", 15.0)
            assert hb.get_srcSystem() == 5
        finally:
            gcs.close()

    proc = _mock(
        "--id",
        "5",
        "--local-port",
        str(mock_port),
        "--remote-port",
        str(gcs_port),
        "--duration",
        "20",
    )
    try:
        asyncio.run(asyncio.wait_for(run(), 30.0))
    finally:
        proc.terminate()
        proc.wait(timeout=10)


@pytest.mark.parametrize(
    "args",
    [
        ["--id", "0"],
        ["--id", "2", "--start", "1,2"],
        ["--id", "2", "--scenario", "/nope.yaml"],
        ["--id", "2", "--local-port", "80"],
        ["--id", "2", "--attitude-law", "magic"],
        ["--id", "2", "--physics-hz", "500", "--attitude-hz", "300"],
        ["--id", "2", "--mocap-zenoh"],
        ["--id", "2", "--mocap-zenoh", "--zenoh-listen", "7000", "--mocap-dropout", "1.5"],
        ["--id", "2", "--mocap-zenoh", "--zenoh-listen", "7000", "--mocap-latency-ms", "-1"],
        ["--id", "2", "--mocap-zenoh", "--zenoh-listen", "7000", "--zenoh-connect", "a,b"],
        ["--id", "2", "--mocap-zenoh", "--zenoh-listen", "7000", "--zenoh-config", "/no.json5"],
    ],
)
def test_bad_input_is_one_line_and_exit_2(args: list[str]) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "mock_px4.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert_usage_error(proc, "mock-px4")


def test_port_in_use_is_a_clear_error() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", 0))
        port = busy.getsockname()[1]
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "mock_px4.cli",
                "--id",
                "2",
                "--local-port",
                str(port),
                "--duration",
                "1",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2
    assert "cannot open UDP" in proc.stderr.strip().splitlines()[-1]


def test_mocap_poses_on_zenoh_from_the_process() -> None:
    """``--mocap-zenoh``: 200 Hz poses of this body on its mocap key, stamped with the
    capture time, ``latency`` old on arrival, noisy around the truth (it sits at --start)."""
    mocap_port, my_port = free_tcp_port(), free_tcp_port()
    proc = _mock(
        "--id", "4", "--local-port", str(free_udp_port()), "--remote-port", str(free_udp_port()),
        "--start", "1.0,-2.0,0", "--mocap-zenoh", "--zenoh-listen", str(mocap_port),
        "--swarm", "cli", "--mocap-latency-ms", "8", "--mocap-jitter-ms", "1", "--duration", "20",
    )  # fmt: skip
    session = open_session(loopback(my_port, [mocap_port]))
    got: list[tuple[float, bytes]] = []
    try:
        sub = session.declare_subscriber(
            keys.mocap_key("cli", 4), lambda s: got.append((time.time(), s.payload.to_bytes()))
        )
        deadline = time.monotonic() + 15
        while len(got) < 20 and time.monotonic() < deadline:
            time.sleep(0.05)
        got.clear()
        time.sleep(1.0)
        sub.undeclare()
    finally:
        session.close()
        proc.terminate()
        proc.wait(timeout=10)
    assert 180 <= len(got) <= 220, len(got)
    poses = [(t, payloads.decode(d)) for t, d in got]
    assert all(h.sender == payloads.MOCAP_SENDER and p.body == 4 for _, (h, p) in poses)
    age = np.array([t - p.t_capture_s for t, (_, p) in poses])
    # 8 ± 1 ms of emulated latency, plus at most one 4 ms wake-up and the Zenoh hop.
    assert 0.0069 <= np.median(age) <= 0.014, np.median(age)
    pos = np.array([p.position_m for _, (_, p) in poses])
    np.testing.assert_allclose(pos.mean(0), [1.0, -2.0, 0.0], atol=5e-4)
    assert 0.0005 < pos[:, 0].std() < 0.002
