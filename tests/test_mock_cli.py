"""``mock-px4`` as its own process: reachable on its ports; bad input exits 2 in one line."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from comms import keys, payloads
from comms.lockstep import ClockServer, SwarmClock
from comms.payloads import Role
from comms.session import loopback, open_session
from mock_px4.cli import main as mock_main
from tests.mavlink_gcs import Gcs
from tests.support import assert_usage_error, free_tcp_port, free_udp_port, run_main

pytestmark = pytest.mark.slow  # real processes or real time, or minutes: not in make check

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
    assert_usage_error(run_main(mock_main, *args), "mock-px4")  # in this process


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
    capture time, ``latency`` old when sent, noisy around the truth (it sits at --start).
    The mock runs on the swarm clock (``--sim-time``), driven here one step at a time, so
    what it sends does not depend on how fast this machine is."""
    clock_port, mocap_port = free_tcp_port(), free_tcp_port()
    proc = _mock(
        "--id", "4", "--local-port", str(free_udp_port()), "--remote-port", str(free_udp_port()),
        "--start", "1.0,-2.0,0", "--mocap-zenoh", "--zenoh-listen", str(mocap_port),
        "--zenoh-connect", str(clock_port), "--swarm", "cli", "--mocap-latency-ms", "8",
        "--mocap-jitter-ms", "1", "--sim-time",
    )  # fmt: skip
    got: list[bytes] = []

    async def drive() -> dict[object, str]:
        session = open_session(loopback(clock_port))
        sub = session.declare_subscriber(
            keys.mocap_key("cli", 4), lambda s: got.append(s.payload.to_bytes())
        )
        clock = SwarmClock([4], roles=[Role.WORLD])
        server = ClockServer(session, "cli", clock, speed_factor=0.0)
        await server.start()
        try:
            assert await server.wait_for_members(30.0) == []
            for _ in range(150):  # 1.5 s of simulated time
                await asyncio.wait_for(server.run_step(), 10.0)
            await asyncio.sleep(0.5)
            return dict(clock.gone)
        finally:
            server.stop()
            sub.undeclare()
            session.close()

    try:
        gone = asyncio.run(drive())
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert not gone
    poses = [payloads.decode(d) for d in got]
    assert all(h.sender == payloads.MOCAP_SENDER and p.body == 4 for h, p in poses)
    captures = np.array([p.t_capture_s for _, p in poses])
    assert len(poses) == 299  # every 5 ms of 1.5 s, but the last ones still in latency
    # Captured at physics instants (500 Hz): 4 or 6 ms apart, 5 ms on average.
    assert set(np.round(np.diff(captures), 6)) <= {0.004, 0.006}
    assert np.diff(captures).mean() == pytest.approx(0.005, rel=0.01)
    # Sent at the end of the step in which its 8 ± 1 ms latency ran out.
    age = np.array([h.t_send_s - p.t_capture_s for h, p in poses])
    assert age.min() >= 0.007 - 1e-9 and age.max() <= 0.019 + 1e-9, (age.min(), age.max())
    pos = np.array([p.position_m for _, p in poses])
    np.testing.assert_allclose(pos.mean(0), [1.0, -2.0, 0.0], atol=5e-4)
    assert 0.0005 < pos[:, 0].std() < 0.002
