"""Every Zenoh key expression of the swarm, defined once.

Layout (``S`` = swarm name, ``N`` = drone id)::

    swarm/S/drone/N/state     neighbour state (comms.payloads.NeighbourState), 100 Hz
    swarm/S/drone/N/mocap     rigid-body pose of drone N (comms.payloads.MocapPose), 200 Hz
    swarm/S/drone/N/command   operator command to drone N (comms.payloads.Command)
    swarm/S/command           operator command to every drone
    swarm/S/drone/N/alive     liveliness token of drone N's flight app
    swarm/S/clock/step        the swarm clock's grant of the next step (lockstep only)
    swarm/S/clock/done/M      member M (``app-N``, ``world-N``) has finished a step
    swarm/S/clock/member/M    liveliness token of clock member M

A real motion-capture bridge (Vicon, OptiTrack) publishes on ``.../mocap`` exactly what the
emulator in ``mock_px4`` publishes; it maps its rigid-body names to drone ids.
Access control (``deploy/zenoh/``) is written against these same prefixes.
"""

from __future__ import annotations

import re

_SWARM_NAME = re.compile(r"^[a-z0-9][a-z0-9_-]{0,31}$")
MAX_DRONE_ID = 65535  # ids travel as uint16


class KeyExprError(ValueError):
    """A swarm name or drone id that cannot form a key expression."""


def check_swarm(swarm: str) -> str:
    if not _SWARM_NAME.match(swarm):
        raise KeyExprError(
            f"swarm name {swarm!r}: must be 1-32 of a-z, 0-9, '_' or '-', starting alnum"
        )
    return swarm


def check_drone(drone_id: int) -> int:
    if isinstance(drone_id, bool) or not isinstance(drone_id, int):
        raise KeyExprError(f"drone id {drone_id!r}: must be an integer")
    if not 1 <= drone_id <= MAX_DRONE_ID:
        raise KeyExprError(f"drone id {drone_id}: must be in 1..{MAX_DRONE_ID}")
    return drone_id


def _drone(swarm: str, drone_id: int, kind: str) -> str:
    return f"swarm/{check_swarm(swarm)}/drone/{check_drone(drone_id)}/{kind}"


def state_key(swarm: str, drone_id: int) -> str:
    return _drone(swarm, drone_id, "state")


def mocap_key(swarm: str, drone_id: int) -> str:
    return _drone(swarm, drone_id, "mocap")


def command_key(swarm: str, drone_id: int) -> str:
    return _drone(swarm, drone_id, "command")


def broadcast_command_key(swarm: str) -> str:
    return f"swarm/{check_swarm(swarm)}/command"


def alive_key(swarm: str, drone_id: int) -> str:
    return _drone(swarm, drone_id, "alive")


def all_alive_keys(swarm: str) -> str:
    """Wildcard matching every drone's liveliness token."""
    return f"swarm/{check_swarm(swarm)}/drone/*/alive"


def clock_step_key(swarm: str) -> str:
    return f"swarm/{check_swarm(swarm)}/clock/step"


def clock_done_key(swarm: str, member: str) -> str:
    return f"swarm/{check_swarm(swarm)}/clock/done/{member}"


def clock_member_key(swarm: str, member: str) -> str:
    return f"swarm/{check_swarm(swarm)}/clock/member/{member}"


def all_clock_done_keys(swarm: str) -> str:
    return f"swarm/{check_swarm(swarm)}/clock/done/*"


def all_clock_member_keys(swarm: str) -> str:
    return f"swarm/{check_swarm(swarm)}/clock/member/*"


def drone_of(key: str) -> int | None:
    """The drone id in a ``swarm/S/drone/N/...`` key, or None if it has none."""
    parts = key.split("/")
    if len(parts) >= 4 and parts[0] == "swarm" and parts[2] == "drone" and parts[3].isdigit():
        return int(parts[3])
    return None
