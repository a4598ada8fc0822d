"""The mock's motion capture on Zenoh: each frame as a :class:`comms.payloads.MocapPose` on
``swarm/S/drone/N/mocap``, exactly what a real Vicon/OptiTrack bridge publishes.

Frames are captured in mock time; the capture time on the wire is the wall clock
(``time.time()``) of that instant, the clock every swarm process shares.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from comms import keys, payloads
from comms.payloads import MocapPose
from mock_px4.sensors import MocapFrame


class MocapPublisher:
    def __init__(
        self,
        session: Any,
        swarm: str,
        body: int,
        mock_now: Callable[[], float],
        wall_clock: Callable[[], float] = time.time,
    ) -> None:
        self.body = body
        self.mock_now = mock_now
        self.wall_clock = wall_clock
        self.counters: Counter[str] = Counter()
        self._seq = 0
        self._publisher = session.declare_publisher(keys.mocap_key(swarm, body))

    def __call__(self, frame: MocapFrame) -> None:
        wall_capture = self.wall_clock() - (self.mock_now() - frame.t_capture_s)
        pose = MocapPose(self.body, wall_capture, frame.position_m, frame.quat_wxyz)
        data = payloads.encode(pose, payloads.MOCAP_SENDER, self._seq, self.wall_clock())
        self._seq = (self._seq + 1) & 0xFFFFFFFF
        self._publisher.put(data)
        self.counters["published"] += 1

    def close(self) -> None:
        self._publisher.undeclare()
