"""Issue 14: p1 with the HIL wire in the loop, in lockstep.

``autopilot: px4-sitl`` with the mock firmware (``deploy/rehearsals/p1-sitl.yaml``): the
world as PX4's simulator (``mock-px4 --hil-sitl --sim-time``), four mock firmwares, each
its own process speaking PX4's simulator MAVLink over TCP to it and MAVLink over UDP to its
flight app, and four flight apps, all on the swarm clock. The firmwares are the drones'
world members of the clock and hold the world to the swarm's time (``docs/hil.md``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from tests.rehearsing import fly, safety
from tests.test_rehearsal_lockstep import assert_clean_lockstep_flight

pytestmark = [pytest.mark.slow, pytest.mark.flight]  # real processes: not in make check

DURATION_S = 15.0
Flight = tuple[dict[str, Any], Path]


@pytest.fixture(scope="module")
def on_the_wire(tmp_path_factory: pytest.TempPathFactory) -> Flight:
    return fly(tmp_path_factory.mktemp("p1-sitl"), DURATION_S, autopilot="px4-sitl")


def test_p1_flies_clean_with_every_firmware_on_the_hil_wire(on_the_wire: Flight) -> None:
    result, out = on_the_wire
    firmwares = tuple(f"firmware{d}" for d in (1, 2, 3, 4))
    # RMS over the last 10 s on the truth <= 0.10 m, every app exit 0 after formation, land
    # and done, no deadline miss, no input waited for in vain on either side.
    assert_clean_lockstep_flight(on_the_wire, worlds=firmwares)
    for d in (1, 2, 3, 4):
        assert safety(out, d) == []  # no fence, no stale neighbour, no lost estimate
    # The processes were what the issue asks: one world, a firmware per drone on its wire.
    assert not (out / "world.log").exists()
    world = (out / "hil-world.log").read_text()
    assert "lockstep from t = 0 (on the swarm clock" in world, world[-2000:]
    assert "sent no HIL_ACTUATOR_CONTROLS" not in world, world[-2000:]
    for name in firmwares:
        lines = (out / f"{name}.log").read_text()
        assert f"vehicle {name[-1]} connected to tcp://127.0.0.1:" in lines, lines[-2000:]
        assert "no HIL_SENSOR" not in lines and "error" not in lines, lines[-2000:]
    # Every drone's truth, which the RMS is taken on, is the HIL world's and covers the flight.
    for d, drone in result["report"]["per_drone"].items():
        assert drone["log"]["complete"] and drone["log"]["truth_complete"], d
