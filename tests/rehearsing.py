"""Flying p1 rehearsals from the tests: the deployed rehearsal file with a few changes, run
as the README runs it (``flightapp-rehearse``), and readers for what it leaves behind."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

from flightapp.flightlog import read_flight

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
        graph: str | None = None, **extra: object) -> tuple[dict[str, Any], Path]:  # fmt: skip
    """Fly it (no figures: no test here looks at them); the rehearsal's JSON and its log
    folder."""
    spec = tmp_path / "rehearsal.yaml"
    spec.write_text(rehearsal_text(duration_s, faults, geofence, graph, **extra))
    out = tmp_path / "logs"
    proc = subprocess.run(
        [sys.executable, "-m", "flightapp.rehearse.cli", str(spec), "--out", str(out), "-q",
         "--no-figures"],
        cwd=ROOT, capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    (tmp_path / "rehearsal.err").write_text(proc.stderr)  # the clock's lines, for a failure
    assert proc.stdout, proc.stderr[-3000:]
    return json.loads(proc.stdout), out


def safety(out: Path, drone: int) -> list[dict[str, Any]]:
    return read_flight(out / f"drone{drone}.mcap").topics.get("/safety", [])


def phases(out: Path, drone: int) -> list[str]:
    return [r["phase"] for r in read_flight(out / f"drone{drone}.mcap").topics["/lifecycle"]]
