"""Loopback ports for the processes of a rehearsal or a test, each its own.

A port the kernel hands out for ``bind(0)`` comes from its ephemeral range (Linux:
32768-60999), the same range every outgoing TCP connection takes its local port from; with
a dozen Zenoh sessions connecting to each other, one of them can take a port in the moment
between choosing it and the process that is given it binding it ("Address already in
use"). So these ports come from below that range: the kernel never gives them to anyone
on its own, and each one is checked free and never handed out twice by this process.
"""

from __future__ import annotations

import os
import socket

LOW, HIGH = 20_000, 32_767  # below the ephemeral ranges of Linux, macOS and Windows
_handed: set[tuple[int, int]] = set()
_next = LOW + (os.getpid() * 389) % (HIGH - LOW)  # processes side by side start apart


class NoFreePortError(RuntimeError):
    pass


def free_block(n: int, kind: int = socket.SOCK_STREAM) -> int:
    """The first of ``n`` consecutive free ports of ``kind`` (PX4's per-instance ports are a
    base plus the instance), each checked and handed out once, as :func:`free_port`'s."""
    global _next
    if not 1 <= n <= HIGH - LOW:
        raise ValueError(f"a block of {n} ports")
    for _ in range(HIGH - LOW):
        base = _next
        _next = LOW if _next + n > HIGH else _next + 1
        block = range(base, base + n)
        if base + n - 1 > HIGH or any((kind, port) in _handed for port in block):
            continue
        if all(_bindable(kind, port) for port in block):
            _handed.update((kind, port) for port in block)
            _next = LOW if base + n > HIGH else base + n
            return base
    raise NoFreePortError(f"no {n} consecutive free 127.0.0.1 ports in {LOW}-{HIGH}")


def _bindable(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("127.0.0.1", port))
        except OSError:
            return False
    return True


def free_port(kind: int = socket.SOCK_STREAM) -> int:
    """A free 127.0.0.1 port of ``kind`` (``SOCK_STREAM`` or ``SOCK_DGRAM``)."""
    global _next
    for _ in range(HIGH - LOW):
        port = _next
        _next = LOW if _next >= HIGH else _next + 1
        if (kind, port) in _handed or not _bindable(kind, port):
            continue
        _handed.add((kind, port))
        return port
    raise NoFreePortError(f"no free 127.0.0.1 port in {LOW}-{HIGH}")


def sitl_udp_ports(system_id: int) -> tuple[int, int]:
    """``(autopilot, companion)`` UDP ports of the offboard link of PX4 SITL's vehicle with
    MAVLink system id ``system_id``: PX4 instance ``i = system_id - 1`` sends from
    ``14580 + i`` to ``14540 + i``, where MAVSDK listens (PX4's ``px4-rc.mavlink``). PX4
    sends every instance above 9 to 14549; the mock keeps ``14540 + i`` there, so that each
    of its vehicles has a port of its own."""
    if system_id < 1:
        raise ValueError(f"system id {system_id}: PX4's vehicles are 1 and up")
    return 14580 + system_id - 1, 14540 + system_id - 1
