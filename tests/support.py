"""Helpers shared by the tests: CLI error checks, free loopback ports, async waiting."""

from __future__ import annotations

import asyncio
import socket
import subprocess
import time
from collections.abc import Callable

from comms.ports import free_port


def assert_usage_error(proc: subprocess.CompletedProcess[str], prog: str, *words: str) -> str:
    """Exit 2, nothing on stdout, one line ``<prog>: error: …`` on stderr, no traceback."""
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    line = lines[0]
    assert line.startswith(f"{prog}: error: "), line
    assert line.removeprefix(f"{prog}: error: ").strip()
    assert proc.stdout == ""
    for word in words:
        assert word in line, line
    return line


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (and no outgoing connection takes)."""
    return free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for a Zenoh listener)."""
    return free_port(socket.SOCK_STREAM)


async def wait_until(predicate: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` every 50 ms; fail naming ``what`` after ``timeout_s``."""
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)
