"""Helpers shared by the tests: CLI error checks, free loopback ports, async waiting."""

from __future__ import annotations

import asyncio
import contextlib
import io
import socket
import subprocess
from collections.abc import Callable, Coroutine, Sequence
from typing import Any, TypeVar

from comms.ports import free_port
from flightapp.app import simloop

T = TypeVar("T")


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


def run_main(
    main: Callable[[Sequence[str]], int], *args: object
) -> subprocess.CompletedProcess[str]:
    """A command's ``main(argv)`` run in this process, as a finished process would report
    it: exit status, stdout, stderr. For the many bad-input cases of a command, which are
    refused before anything starts; each command keeps a real-process test besides (an
    interpreter start with its imports costs 1–4 s of CPU, in-process a few ms)."""
    argv = [str(a) for a in args]
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code = main(argv)
        except SystemExit as exc:  # what argparse does on its own
            code = exc.code if isinstance(exc.code, int) else 1
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def free_udp_port() -> int:
    """A UDP port on 127.0.0.1 that is free right now (and no outgoing connection takes)."""
    return free_port(socket.SOCK_DGRAM)


def free_tcp_port() -> int:
    """A TCP port on 127.0.0.1 that is free right now (for a Zenoh listener)."""
    return free_port(socket.SOCK_STREAM)


def run_simulated(main: Coroutine[Any, Any, T], timeout_s: float) -> T:
    """Run ``main`` on simulated time: a loop whose clock jumps to its next timer whenever
    nothing is ready (``flightapp.app.simloop``). A mock, a ground station and every wait
    of the test then count simulated seconds, so a loaded machine makes the test slower,
    never different. Loopback UDP between them is delivered by ``sendto`` itself, so a
    datagram is ready before the clock can jump past it. ``timeout_s`` is simulated too."""
    result: T = simloop.run(asyncio.wait_for(main, timeout_s), simloop.SimTimeLoop(autojump=True))
    return result


async def wait_until(predicate: Callable[[], object], timeout_s: float, what: str) -> None:
    """Poll ``predicate`` every 50 ms of the loop's time (simulated under
    :func:`run_simulated`); fail naming ``what`` after ``timeout_s``."""
    loop = asyncio.get_running_loop()
    deadline = loop.time() + timeout_s
    while not predicate():
        if loop.time() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(0.05)
