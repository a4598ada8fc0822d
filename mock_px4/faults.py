"""One vehicle's scheduled faults (pure: the time comes from the clock it is given).

The world keeps one :class:`FaultSchedule` per vehicle and each part reads the kinds that
concern it: the environment a weak motor (``thrust_loss``), the world's sensing a frozen or
noisy IMU and a mocap blackout (``imu_freeze``, ``imu_noise``, ``mocap_dropout``), the firmware
lost vision (``mocap_dropout``), the endpoint a cut link (``link_outage``). The scenario's
faults are scheduled at the start; ``MAV_CMD_INJECT_FAILURE`` adds and clears more
(:mod:`mock_px4.failure`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from flightapp.config.schema import Fault


class FaultSchedule:
    def __init__(self, now: Callable[[], float], faults: Sequence[Fault] = ()) -> None:
        self.now = now  # mock time
        self.faults: list[Fault] = list(faults)

    def active(self, kind: str) -> list[Fault]:
        """The faults of ``kind`` in force now."""
        if not self.faults:  # most flights: asked several times per vehicle and tick
            return []
        now = self.now()
        return [
            f for f in self.faults if f.kind == kind and f.start_s <= now < f.start_s + f.duration_s
        ]

    def first(self, kind: str) -> Fault | None:
        """The first fault of ``kind`` in force now, if any."""
        active = self.active(kind)
        return active[0] if active else None

    def add(self, fault: Fault) -> None:
        self.faults.append(fault)

    def clear(self, kinds: tuple[str, ...]) -> None:
        """End every fault of ``kinds`` now (scheduled ones that have not begun included)."""
        self.faults = [f for f in self.faults if f.kind not in kinds]

    def motor_efficiency(self) -> np.ndarray:
        """Each of the four motors' share of its commanded thrust under the ``thrust_loss``
        faults in force (several motors may be weak at once)."""
        efficiency = np.ones(4)
        for loss in self.active("thrust_loss"):
            efficiency[loss.motor - 1] *= 1.0 - loss.magnitude
        return efficiency
