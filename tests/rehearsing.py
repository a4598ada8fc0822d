"""Flying p1 rehearsals from the tests: the deployed rehearsal file with a few changes, run
as the README runs it (``flightapp-rehearse``), and readers for what it leaves behind."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from flightapp.flightlog import TOPICS, Flight, read_flight
from flightapp.report.logs import load_logdir
from flightapp.report.metrics import tracking_error
from flightapp.sim.metrics import rms

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"


def rehearsal_text(duration_s: float, faults: str = "", geofence: str | None = None,
                   graph: str | None = None, **extra: object) -> str:  # fmt: skip
    """``deploy/rehearsals/p1.yaml`` with its paths absolute and the given changes."""
    text = (DEPLOY / "rehearsals" / "p1.yaml").read_text().replace("../", f"{DEPLOY}/")
    text = text.replace("duration_s: 40.0", f"duration_s: {duration_s}")
    text = text.replace("faults: []", faults or "faults: []")
    if geofence is not None:
        text = text.replace(f"geofence: {DEPLOY}/geofence.yaml", f"geofence: {geofence}")
    if graph is not None:
        text = text.replace(f"graph: {DEPLOY}/graphs/p1.yaml", f"graph: {graph}")
    for key, value in extra.items():
        text += f"{key}: {value}\n"
    return text


def fence_file(tmp_path: Path, *changes: tuple[str, str]) -> Path:
    """``deploy/geofence.yaml`` with each ``(old, new)`` text replaced, written to
    ``tmp_path``; every replacement must apply."""
    text = (DEPLOY / "geofence.yaml").read_text()
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "geofence.yaml"
    path.write_text(text)
    return path


# The fault rehearsals hold for a lost neighbour 2 s instead of the lab's 5 s before they
# land: the same sequence of events, 3 simulated seconds (some 20 s of the suite) sooner.
QUICK_LAND = ("land_after_s: 5.0", "land_after_s: 2.0")


def fly(tmp_path: Path, duration_s: float, faults: str = "", geofence: str | None = None,
        graph: str | None = None, figures: bool = False,
        **extra: object) -> tuple[dict[str, Any], Path]:  # fmt: skip
    """Fly it (with the report's figures only if asked); the rehearsal's JSON and its log
    folder."""
    spec = tmp_path / "rehearsal.yaml"
    spec.write_text(rehearsal_text(duration_s, faults, geofence, graph, **extra))
    out = tmp_path / "logs"
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out", str(out), "-q",
         *([] if figures else ["--no-figures"])],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    (tmp_path / "rehearsal.err").write_text(proc.stderr)  # the clock's lines, for a failure
    assert proc.stdout, proc.stderr[-3000:]
    return json.loads(proc.stdout), out


# What the flight tests read: every topic but the 200 Hz inputs, two thirds of a log.
CHECKED_TOPICS = tuple(t for t in TOPICS if t not in ("/imu", "/mocap"))


@functools.cache
def flight_log(path: Path) -> Flight:
    """:func:`read_flight` of :data:`CHECKED_TOPICS`, once per file for the session: the
    flight tests read the same logs many times, and a 30 s flight's logs take seconds to
    decode. Read only."""
    return read_flight(path, CHECKED_TOPICS)


@functools.cache
def window_rms(out: Path, lo_s: float, hi_s: float) -> float:
    """The formation's tracking RMS (the report's, on the mocks' true states) over mission
    times ``lo_s <= t < hi_s``, every drone together."""
    errors = []
    for drone in load_logdir(out):
        t, err = tracking_error(drone)
        errors.append(err[(t >= lo_s) & (t < hi_s)])
    return rms(np.concatenate(errors)[:, None, :])


def safety(out: Path, drone: int) -> list[dict[str, Any]]:
    return flight_log(out / f"drone{drone}.mcap").topics.get("/safety", [])


def phases(out: Path, drone: int) -> list[str]:
    return [r["phase"] for r in flight_log(out / f"drone{drone}.mcap").topics["/lifecycle"]]
