"""``flightapp-command start|hold|resume|land``: the operator's word to the swarm over Zenoh.

    flightapp-command start --swarm lab --connect 7401,7402   # formation t = 0 in 1 s
    flightapp-command land --drone 3 --connect 7403            # one drone lands

START carries the wall-clock instant of mission time 0 (``--in`` seconds from now), so
every drone starts the formation on the same clock. Published a few times (``--repeat``)
because a peer that connects late misses the first sample.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from comms import keys, payloads
from comms.payloads import Command, CommandCode
from comms.session import LOOPBACK_CONFIG, Endpoints, ZenohConfigError, endpoint, open_session
from flightapp.config import args as args_


def send(
    session: object,
    swarm: str,
    command: Command,
    repeat: int,
    gap_s: float,
    t_send_s: float | None = None,
) -> None:
    """Publish ``command`` ``repeat`` times, ``gap_s`` apart, stamped with the wall clock (or
    ``t_send_s``: a lockstep rehearsal's simulated time)."""
    key = (
        keys.broadcast_command_key(swarm)
        if command.target == 0
        else keys.command_key(swarm, command.target)
    )
    publisher = session.declare_publisher(key)  # type: ignore[attr-defined]
    for seq in range(repeat):
        t_send = time.time() if t_send_s is None else t_send_s
        publisher.put(payloads.encode(command, 0, seq, t_send))
        if gap_s > 0:
            time.sleep(gap_s)
    publisher.undeclare()


PROG = "flightapp-command"


def build_parser() -> argparse.ArgumentParser:
    p = args_.Parser(prog=PROG, description=__doc__.splitlines()[0])
    p.add_argument("command", choices=[c.name.lower() for c in CommandCode])
    p.add_argument("--swarm", type=args_.swarm_name, default="lab")
    p.add_argument(
        "--drone",
        type=args_.integer(0, args_.MAX_DRONE_ID),
        default=0,
        help="one drone (default 0: all)",
    )
    p.add_argument(
        "--in",
        dest="in_s",
        type=args_.non_negative(3600.0, "s"),
        default=1.0,
        help="START: seconds from now (0..3600)",
    )
    p.add_argument(
        "--connect",
        type=args_.endpoint_list,
        default=[],
        help="ports or host:port of swarm members",
    )
    p.add_argument(
        "--listen", type=args_.port(allow_zero=True), default=0, help="own TCP port (0: none)"
    )
    p.add_argument("--repeat", type=args_.integer(1, 100), default=5, help="times sent")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        args = build_parser().parse_args(argv)
        connect = tuple(endpoint(t) for t in args.connect)
        listen = (f"tcp/127.0.0.1:{args.listen}",) if args.listen else ()
        session = open_session(Endpoints(listen=listen, connect=connect), LOOPBACK_CONFIG)
    except (args_.UsageError, ZenohConfigError) as exc:
        return args_.fail(PROG, exc)
    code = CommandCode[args.command.upper()]
    t0 = time.time() + args.in_s if code is CommandCode.START else 0.0
    time.sleep(0.5)  # let the links come up
    send(session, args.swarm, Command(code, args.drone, t0), args.repeat, 0.1)
    session.close()  # type: ignore[no-untyped-call]
    return 0


if __name__ == "__main__":
    sys.exit(main())
