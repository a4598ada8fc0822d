"""A small asyncio ground station for tests: pymavlink encoding over a UDP socket."""

from __future__ import annotations

import asyncio
import os
from collections import defaultdict
from typing import Any

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink

from flightapp.model import frames
from mock_px4.endpoint import MockPx4


class _Wire:
    def __init__(self) -> None:
        self.transport: asyncio.DatagramTransport | None = None
        self.peer: tuple[str, int] | None = None

    def write(self, data: bytes) -> None:
        if self.transport is not None and self.peer is not None:
            self.transport.sendto(data, self.peer)


class Gcs(asyncio.DatagramProtocol):
    """Listens where the mock sends telemetry; answers go back to the mock's port."""

    def __init__(self, port: int, mock_port: int, system_id: int = 255) -> None:
        self.port, self.wire = port, _Wire()
        self.wire.peer = ("127.0.0.1", mock_port)
        self.mav = mavlink.MAVLink(self.wire, srcSystem=system_id, srcComponent=190)
        self.rx = mavlink.MAVLink(None)
        self.rx.robust_parsing = True
        self.inbox: dict[str, list[Any]] = defaultdict(list)
        self.arrivals: list[Any] = []  # every message, in the order it came

    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=("127.0.0.1", self.port)
        )
        self.wire.transport = transport  # type: ignore[assignment]

    def close(self) -> None:
        if self.wire.transport is not None:
            self.wire.transport.close()

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        for msg in self.rx.parse_buffer(data) or []:
            self.inbox[msg.get_type()].append(msg)
            self.arrivals.append(msg)

    def send_raw(self, data: bytes) -> None:
        self.wire.write(data)

    async def wait_for(self, kind: str, timeout_s: float = 3.0, where: Any = None) -> Any:
        loop = asyncio.get_running_loop()  # its time: simulated under run_simulated
        deadline = loop.time() + timeout_s
        while loop.time() < deadline:
            for msg in self.inbox[kind]:
                if where is None or where(msg):
                    self.inbox[kind].remove(msg)
                    return msg
            await asyncio.sleep(0.01)
        raise AssertionError(f"no {kind} within {timeout_s} s")

    async def command(
        self, target: int, command: int, *params: float, timeout_s: float = 3.0
    ) -> int:
        """COMMAND_LONG and its COMMAND_ACK result."""
        p = [*params, *([0.0] * (7 - len(params)))]
        self.inbox["COMMAND_ACK"].clear()
        self.mav.command_long_send(target, 1, command, 0, *p)
        ack = await self.wait_for("COMMAND_ACK", timeout_s, lambda m: m.command == command)
        return int(ack.result)


async def feed_vision(gcs: Gcs, mock: MockPx4, stop: asyncio.Event, period_s: float = 0.02) -> None:
    """Forward the mock's truth as VISION_POSITION_ESTIMATE, as a mocap bridge would."""
    while not stop.is_set():
        x, y, z = map(float, frames.enu_to_ned(mock.vehicle.pos))
        t_us = int(asyncio.get_running_loop().time() * 1e6)
        gcs.mav.vision_position_estimate_send(t_us, x, y, z, 0.0, 0.0, 0.0)
        await asyncio.sleep(period_s)
