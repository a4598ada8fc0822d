"""What a running rehearsal shows, and what a real-time one says when the machine could not
keep up.

:class:`Progress` is one refreshing line on a terminal (phase, simulated seconds, mission
time, simulated-over-wall speed), plain lines every few seconds otherwise (a CI log).
:func:`diagnose` reads a real-time rehearsal's flight logs and names, in one line per
drone, the signs of a saturated machine: a control loop below its rate, deadline misses,
PX4's IMU lost. :func:`stopped_early` says, in one line, that the formation was not flown
whole and which drone stopped first and why: every app can exit 0 after its safety monitor
held or landed it.
"""

from __future__ import annotations

import re
import sys
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from flightapp.flightlog import FlightLogError, read_flight
from mock_px4.swarm import BEHIND_REAL_TIME

LOOP_HZ = 100.0
_BEHIND = re.compile(re.escape(BEHIND_REAL_TIME.split("{percent")[0]) + r"([0-9.]+) %")
PLAIN_EVERY_S = 5.0
REFRESH_EVERY_S = 0.25


class Progress:
    def __init__(
        self,
        duration_s: float,
        enabled: bool = True,
        out: TextIO | None = None,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.duration_s = duration_s
        self.enabled = enabled
        self.out = out or sys.stderr
        self.wall = wall
        self.tty = self.out.isatty()
        self._last_shown = -float("inf")
        self._samples: deque[tuple[float, float]] = deque()  # (wall, sim), last 5 s
        self._width = 0
        self._last: tuple[str, float | None, float | None] | None = None

    def show(self, phase: str, mission_s: float | None, sim_s: float | None) -> None:
        if not self.enabled:
            return
        self._last = (phase, mission_s, sim_s)
        now = self.wall()
        if sim_s is not None:
            self._samples.append((now, sim_s))
            while len(self._samples) > 2 and now - self._samples[0][0] > 5.0:
                self._samples.popleft()
        if now - self._last_shown < (REFRESH_EVERY_S if self.tty else PLAIN_EVERY_S):
            return
        self._last_shown = now
        line = self.line(phase, mission_s, sim_s)
        if self.tty:
            self.out.write("\r" + line.ljust(self._width))
            self._width = len(line)
        else:
            self.out.write(line + "\n")
        self.out.flush()

    def line(self, phase: str, mission_s: float | None, sim_s: float | None) -> str:
        parts = [f"rehearse: {phase:<9}"]
        if sim_s is not None:
            parts.append(f"t = {sim_s:7.2f} s simulated")
        if mission_s is not None:
            shown = min(max(mission_s, 0.0), self.duration_s)
            parts.append(f"mission {shown:5.1f} / {self.duration_s:.0f} s")
        speed = self.speed()
        if speed is not None:
            parts.append(f"{speed:4.2f}× real time")
        return "  ".join(parts)

    def speed(self) -> float | None:
        """Simulated over wall seconds over the last few seconds."""
        if len(self._samples) < 2:
            return None
        (w0, s0), (w1, s1) = self._samples[0], self._samples[-1]
        return (s1 - s0) / (w1 - w0) if w1 > w0 else None

    def close(self) -> None:
        """On a terminal: the last state, then a new line."""
        if self.enabled and self.tty and self._width:
            if self._last is not None:
                self.out.write("\r" + self.line(*self._last).ljust(self._width))
            self.out.write("\n")
            self.out.flush()


def diagnose(logdir: Path, drones: tuple[int, ...], duration_s: float) -> list[str]:
    """One line per drone whose real-time flight shows a machine that could not keep up,
    and one for the world if its physics fell behind real time (``world.log``)."""
    lines = []
    slowest = _world_slowest_percent(logdir / "world.log")
    if slowest is not None:
        lines.append(
            f"the world ran its physics at {slowest:.0f} % of real time: this machine cannot "
            f"rehearse {len(drones)} drones in real time; use time: lockstep"
        )
    for d in drones:
        try:
            flight = read_flight(logdir / f"drone{d}.mcap", ("/timing", "/safety"))
        except (FlightLogError, OSError):
            continue
        signs = _signs(flight.topics)
        if signs:
            lines.append(
                f"drone {d} {' and '.join(signs)}: this machine cannot rehearse {len(drones)} "
                "drones in real time; use time: lockstep"
            )
    return lines


def _world_slowest_percent(path: Path) -> float | None:
    """The lowest share of real time the world's physics reported, if it fell behind."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return None
    found = [float(m.group(1)) for m in _BEHIND.finditer(text)]
    return min(found) if found else None


def _signs(topics: dict[str, list[dict[str, object]]]) -> list[str]:
    signs = []
    timing = topics.get("/timing", [])
    if len(timing) > 10:
        span = float(timing[-1]["t"]) - float(timing[0]["t"])  # type: ignore[arg-type]
        rate = (len(timing) - 1) / span if span > 0 else LOOP_HZ
        if rate < 0.95 * LOOP_HZ:
            signs.append(f"ran its loop at {rate:.0f} Hz of {LOOP_HZ:.0f}")
        misses = sum(1 for r in timing if r.get("deadline_miss"))
        if misses > 0.01 * len(timing):
            signs.append(f"missed {misses} of {len(timing)} deadlines")
    lost = sum(1 for e in topics.get("/safety", []) if e.get("kind") == "px4_link_lost")
    if lost:
        signs.append(f"lost PX4's IMU {lost} time{'s' if lost > 1 else ''}")
    return signs


def stopped_early(report: dict[str, Any]) -> list[str]:
    """One line if any drone's safety monitor stopped it flying the formation (a brake, a
    hold or a landing after the formation began), from the flight report's metrics
    (``per_drone.<id>.health.first_stop``): the first such drone, when and why, and the
    drones that stopped after it."""
    stops = [
        (float(stop["t_s"]), int(drone), stop)
        for drone, entry in (report.get("per_drone") or {}).items()
        if (stop := (entry.get("health") or {}).get("first_stop"))
    ]
    if not stops:
        return []
    stops.sort(key=lambda s: (s[0], s[1]))
    _, d, e = stops[0]
    line = (
        f"the formation was not flown whole: drone {d} stopped {e['t_in_formation_s']:.1f} s "
        f"in ({e['kind']}: {e['detail']}; {e['action']})"
    )
    by_kind: dict[str, list[int]] = {}
    for _, other, event in stops[1:]:
        by_kind.setdefault(str(event["kind"]), []).append(other)
    if by_kind:
        line += "; then " + "; ".join(
            f"{kind}: drone{'s' if len(ds) > 1 else ''} {', '.join(map(str, sorted(ds)))}"
            for kind, ds in by_kind.items()
        )
    return [line]
