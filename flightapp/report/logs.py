"""A swarm flight's log folder as numpy arrays, one :class:`DroneLog` per drone.

The formation phase of a drone is its records with ``t_mission >= 0`` up to (not including)
the first ``/lifecycle`` record of a closing phase (``land``, ``done``, ``abort``) logged after
the formation began, so the landing that follows is not scored.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flightapp.control.gain_contract import ACT_DIM
from flightapp.flightlog import Flight, read_flight

Array = NDArray[np.float64]

DRONE_FILE = re.compile(r"drone(\d+)\.mcap")
TRUTH_FILE = re.compile(r"truth(\d+)\.mcap")
CLOSING_PHASES = frozenset({"land", "done", "abort"})
STOPPING = ("brake", "hold", "land")  # safety actions that end flying the formation
# What a report reads of a drone's log: not the inputs (/imu, /mocap), two thirds of it.
REPORT_TOPICS = ("/control", "/setpoint", "/estimate", "/timing", "/neighbours", "/safety",
                 "/lifecycle")  # fmt: skip


class ReportError(Exception):
    """The log folder cannot be reported on; the message is the one line shown."""


@dataclass(frozen=True)
class Series:
    """Records of one topic: wall times ``t_s`` (K,) and named columns (K, …)."""

    t_s: Array
    columns: dict[str, Array]

    def __len__(self) -> int:
        return int(self.t_s.size)

    def __getitem__(self, name: str) -> Array:
        return self.columns[name]

    def select(self, mask: NDArray[np.bool_]) -> Series:
        return Series(self.t_s[mask], {k: v[mask] for k, v in self.columns.items()})


@dataclass(frozen=True)
class DroneLog:
    """One drone's flight, with the raw records of the topics that are summarised as counts."""

    drone_id: int
    path: Path
    complete: bool
    control: Series  # t_mission, e (K,3), z3 (K,3), gains (K,9)
    gain_fallback: list[str | None]
    setpoint: Series  # t_mission, target (K,3)
    estimate: Series  # pos (K,3)
    truth: Series | None  # pos (K,3), from truth<N>.mcap
    truth_complete: bool | None
    timing: Series  # compute_s, late_s, deadline_miss
    neighbour_ages_s: Array  # every age of every /neighbours record, flattened
    neighbour_missing: int  # /neighbours records naming a missing neighbour
    safety_kinds: list[str]
    lifecycle: list[tuple[float, str, str]]  # (wall s, phase, detail)
    record_counts: dict[str, int]
    formation_end_s: float  # wall time the formation phase ended; inf if it did not
    # the first safety event that stopped it flying the formation (a brake, a hold, a
    # landing after the formation phase began): (wall s, s into the formation, kind,
    # detail, action); None if none did
    first_stop: tuple[float, float, str, str, str] | None = None

    def formation_control(self) -> Series:
        return self.control.select(self._in_formation(self.control))

    def formation_setpoint(self) -> Series:
        return self.setpoint.select(self._in_formation(self.setpoint))

    def _in_formation(self, s: Series) -> NDArray[np.bool_]:
        return np.asarray((s["t_mission"] >= 0.0) & (s.t_s < self.formation_end_s))

    @property
    def position_source(self) -> str:
        return "truth" if self.truth is not None and len(self.truth) >= 2 else "estimate"

    def positions(self) -> Series:
        """The positions the tracking error is measured with: truth if any, else estimate."""
        return self.truth if self.truth is not None and len(self.truth) >= 2 else self.estimate


# --- reading ------------------------------------------------------------------------------


def find_logs(logdir: Path) -> tuple[dict[int, Path], dict[int, Path]]:
    """``drone<N>.mcap`` and ``truth<N>.mcap`` files of ``logdir`` by drone id."""
    if not logdir.is_dir():
        raise ReportError(f"no such folder: {logdir}")
    drones: dict[int, Path] = {}
    truths: dict[int, Path] = {}
    for path in sorted(logdir.iterdir()):
        for pattern, found in ((DRONE_FILE, drones), (TRUTH_FILE, truths)):
            m = pattern.fullmatch(path.name)
            if m and path.is_file():
                found[int(m.group(1))] = path
    if not drones:
        raise ReportError(f"no drone<N>.mcap logs in {logdir}")
    return dict(sorted(drones.items())), truths


def load_logdir(logdir: Path) -> list[DroneLog]:
    """Every drone of the folder; raises :class:`ReportError` or
    :class:`~flightapp.flightlog.FlightLogError` on bad input."""
    drones, truths = find_logs(logdir)
    return [load_drone(i, path, truths.get(i)) for i, path in drones.items()]


def load_drone(drone_id: int, path: Path, truth_path: Path | None) -> DroneLog:
    flight = read_flight(path, REPORT_TOPICS)
    truth = read_flight(truth_path, ("/truth",)) if truth_path is not None else None
    topics = flight.topics
    control = _series(flight, "/control", ("t_mission", 0), ("e", 3), ("z3", 3), ("gains", ACT_DIM))
    lifecycle = [
        (float(r["t"]), str(r.get("phase", "")), str(r.get("detail", "")))
        for r in topics.get("/lifecycle", [])
    ]
    neighbours = topics.get("/neighbours", [])
    return DroneLog(
        drone_id=drone_id,
        path=path,
        complete=flight.complete,
        control=control,
        gain_fallback=[_opt_str(r.get("gain_fallback")) for r in topics.get("/control", [])],
        setpoint=_series(flight, "/setpoint", ("t_mission", 0), ("target", 3)),
        estimate=_series(flight, "/estimate", ("pos", 3)),
        truth=_series(truth, "/truth", ("pos", 3)) if truth is not None else None,
        truth_complete=truth.complete if truth is not None else None,
        timing=_series(flight, "/timing", ("compute_s", 0), ("late_s", 0), ("deadline_miss", 0)),
        neighbour_ages_s=_ages(flight, neighbours),
        neighbour_missing=sum(1 for r in neighbours if r.get("missing")),
        safety_kinds=[str(r.get("kind", "?")) for r in topics.get("/safety", [])],
        lifecycle=lifecycle,
        record_counts={t: n for t, n in flight.counts.items() if n},
        formation_end_s=_formation_end(control, lifecycle),
        first_stop=_first_stop(topics.get("/safety", []), lifecycle),
    )


def _series(flight: Flight, topic: str, *fields: tuple[str, int]) -> Series:
    """Columns of ``topic``: a width of 0 is a scalar field, n > 0 a vector of n floats;
    ``null`` (a non-finite value when written) reads as NaN."""
    records = flight.topics.get(topic, [])
    t_s = np.array([r["t"] for r in records], dtype=float)
    columns: dict[str, Array] = {}
    for name, width in fields:
        shape: tuple[int, ...] = (len(records), width) if width else (len(records),)
        try:
            values = np.array([_field(r, name) for r in records], dtype=float).reshape(shape)
        except (KeyError, TypeError, ValueError) as exc:
            raise ReportError(
                f"{flight.path}: bad {topic} records: field '{name}' ({_why(exc)})"
            ) from None
        columns[name] = values
    return Series(t_s, columns)


def _field(record: dict[str, Any], name: str) -> Any:
    value = record[name]
    if value is None:
        return math.nan
    if isinstance(value, list):
        return [math.nan if v is None else v for v in value]
    return value


def _ages(flight: Flight, records: Sequence[dict[str, Any]]) -> Array:
    try:
        ages = [
            math.nan if a is None else float(a)
            for r in records
            for a in (r.get("ages") or {}).values()
        ]
    except (AttributeError, TypeError, ValueError) as exc:
        raise ReportError(f"{flight.path}: bad /neighbours records ({_why(exc)})") from None
    return np.array(ages, dtype=float)


def _formation_end(control: Series, lifecycle: Sequence[tuple[float, str, str]]) -> float:
    started = control.t_s[control["t_mission"] >= 0.0]
    if started.size == 0:
        return math.inf
    start = float(started.min())
    ends = [t for t, phase, _ in lifecycle if phase in CLOSING_PHASES and t >= start]
    return min(ends, default=math.inf)


def _first_stop(
    safety: Sequence[dict[str, Any]], lifecycle: Sequence[tuple[float, str, str]]
) -> tuple[float, float, str, str, str] | None:
    start = next((t for t, phase, _ in lifecycle if phase == "formation"), None)
    if start is None:
        return None
    for r in safety:
        t = float(r["t"])
        if t >= start and r.get("action") in STOPPING:
            return t, t - start, str(r.get("kind", "?")), str(r.get("detail", "")), str(r["action"])
    return None


def _opt_str(value: object) -> str | None:
    return None if value is None else str(value)


def _why(exc: Exception) -> str:
    text = str(exc).replace("\n", " ")
    return f"missing {text}" if isinstance(exc, KeyError) else text
