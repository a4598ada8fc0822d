"""``mock-px4`` as its own process: reachable on its ports; bad input exits 2 in one line."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.mavlink_gcs import Gcs
from tests.support import assert_usage_error, free_udp_port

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
