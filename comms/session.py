"""Zenoh session configuration: a JSON5 file from ``deploy/zenoh/`` plus this process's
endpoints.

Two shipped files: ``loopback.json5`` (tests, CI, rehearsals: peer mode, multicast scouting
off, plain TCP on 127.0.0.1) and ``swarm-tls.json5`` (a real swarm over Wi-Fi: mutual TLS
and access control so that only the swarm's drones may publish on its keys; see
``deploy/zenoh/README.md``). The endpoints are always given explicitly, per process.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

DEPLOY_ZENOH = Path(__file__).resolve().parent.parent / "deploy" / "zenoh"
LOOPBACK_CONFIG = DEPLOY_ZENOH / "loopback.json5"


class ZenohConfigError(ValueError):
    """A Zenoh configuration that cannot be loaded or opened; one line."""


@dataclass(frozen=True)
class Endpoints:
    """Where this process listens and whom it connects to (``tcp/127.0.0.1:7447``)."""

    listen: tuple[str, ...] = ()
    connect: tuple[str, ...] = field(default_factory=tuple)


def endpoint(text: str) -> str:
    """A Zenoh endpoint from the command line: ``7401`` → ``tcp/127.0.0.1:7401``,
    ``host:port`` → ``tcp/host:port``, anything with a ``/`` (``tls/…``) unchanged."""
    text = text.strip()
    if text.isdigit():
        return f"tcp/127.0.0.1:{text}"
    if "/" in text:
        return text
    return f"tcp/{text}"


def loopback(
    listen_port: int, connect_ports: list[int] | tuple[int, ...] = (), protocol: str = "tcp"
) -> Endpoints:
    """Endpoints on 127.0.0.1; ``protocol`` "tls" for a config like ``swarm-tls.json5``."""
    return Endpoints(
        listen=(f"{protocol}/127.0.0.1:{listen_port}",),
        connect=tuple(f"{protocol}/127.0.0.1:{p}" for p in connect_ports),
    )


def make_config(endpoints: Endpoints, base: Path = LOOPBACK_CONFIG) -> zenoh.Config:
    """The file's settings with peer mode, multicast scouting off and ``endpoints`` forced."""
    try:
        config = zenoh.Config.from_file(str(base))
    except Exception as exc:  # zenoh raises its own ZError with a multi-line message
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ZenohConfigError(f"{base}: {first}") from None
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("listen/endpoints", json.dumps(list(endpoints.listen)))
    config.insert_json5("connect/endpoints", json.dumps(list(endpoints.connect)))
    return config


def open_session(endpoints: Endpoints, base: Path = LOOPBACK_CONFIG) -> zenoh.Session:
    config = make_config(endpoints, base)
    try:
        return zenoh.open(config)
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise ZenohConfigError(f"zenoh session on {list(endpoints.listen)}: {first}") from None
