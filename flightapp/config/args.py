"""The command-line edge, written once for every program (``flightapp``, ``flightapp-command``,
``flightapp-sim``, ``flightapp-train``, ``flightapp-report``, ``flightapp-rehearse``,
``mock-px4``, ``python -m flightapp.peer`` and the offline scripts).

* :class:`Parser`: an :class:`argparse.ArgumentParser` whose errors raise :class:`UsageError`
  instead of printing the usage and exiting, so that ``main`` prints one line.
* :func:`fail`: that one line, ``<prog>: error: argument --option: why``, on stderr; the
  caller returns :data:`EXIT_USAGE` (2).
* Typed converters for ``type=``: every numeric option is finite and bounded (a range its
  program can use, never ``nan``, ``inf`` or ``1e308`` seconds), every id and port is an
  integer in its range, seed and id lists are counted before they are expanded (at most
  :data:`MAX_LIST_COUNT` values), and every output path is checked writable up front,
  before anything runs. A converter raises :class:`argparse.ArgumentTypeError`, which
  argparse reports as ``argument --option: <message>``.
* :func:`dumps`: strict JSON (RFC 8259) for everything a program prints or writes:
  non-finite numbers become ``null``, numpy values plain ones.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, NoReturn

from comms.keys import KeyExprError, check_swarm

EXIT_USAGE = 2
"""Exit status of every program on bad input."""

MAX_LIST_COUNT = 10_000
"""Most values a seed or id list may name (``--seeds 0-9999``); a longer one is refused
before it is expanded."""

MAX_SEED = 2**64 - 1
"""Largest seed: torch's limit (numpy takes any); a rehearsal's seed (< 2⁶³) plus a drone
id stays below it."""

MAX_DURATION_S = 7 * 86_400.0
"""Longest duration or timeout any program takes: one week."""

MAX_RATE_HZ = 10_000.0
"""Highest loop or stream rate any program takes."""

MAX_DRONE_ID = 250
"""MAVLink system ids of vehicles are 1..250 (251-255 belong to ground stations)."""


class UsageError(ValueError):
    """A bad command line (or a bad value found after parsing): one line, exit status 2."""


class Parser(argparse.ArgumentParser):
    """argparse whose errors raise :class:`UsageError` (sub-commands inherit the class)."""

    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def one_line(exc: BaseException | str) -> str:
    """``exc``'s message on one line (line breaks written as ``\\n``)."""
    text = str(exc).strip() or type(exc).__name__
    return text.replace("\r", "\\r").replace("\n", "\\n")


def fail(prog: str, exc: BaseException | str) -> int:
    """Print ``<prog>: error: <message>`` on stderr; return :data:`EXIT_USAGE`."""
    print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
    return EXIT_USAGE


# --- numbers ------------------------------------------------------------------------------


def _named(name: str, convert: Callable[[str], Any]) -> Callable[[str], Any]:
    convert.__name__ = name  # argparse names the type in some of its messages
    return convert


def _float(text: str) -> float:
    try:
        value = float(text)
    except (ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number")
    return value


def _fmt(value: float) -> str:
    return f"{value:g}"


def number(
    low: float | None = None,
    high: float | None = None,
    *,
    low_open: bool = False,
    high_open: bool = False,
    unit: str = "",
) -> Callable[[str], float]:
    """A finite float in ``[low, high]`` (open at ``low`` with ``low_open``, at ``high``
    with ``high_open``)."""
    suffix = f" {unit}" if unit else ""

    def convert(text: str) -> float:
        value = _float(text)
        below = low is not None and (value <= low if low_open else value < low)
        above = high is not None and (value >= high if high_open else value > high)
        if below or above:
            lo = "" if low is None else ("(" if low_open else "[") + _fmt(low)
            hi = "" if high is None else _fmt(high) + (")" if high_open else "]")
            if low is not None and high is not None:
                rule = f"must be in {lo}, {hi}{suffix}"
            elif low is not None:
                rule = f"must be {'>' if low_open else '>='} {_fmt(low)}{suffix}"
            else:
                rule = f"must be {'<' if high_open else '<='} {hi[:-1]}{suffix}"
            raise argparse.ArgumentTypeError(f"{rule}, not {text}")
        return value

    return _named("number", convert)


finite_float = number()
"""Any finite number."""


def positive(high: float, unit: str = "") -> Callable[[str], float]:
    """A finite number in ``(0, high]``."""
    return number(0.0, high, low_open=True, unit=unit)


def non_negative(high: float, unit: str = "") -> Callable[[str], float]:
    """A finite number in ``[0, high]``."""
    return number(0.0, high, unit=unit)


def duration(high: float = MAX_DURATION_S, *, allow_zero: bool = False) -> Callable[[str], float]:
    """Seconds: finite, > 0 (or >= 0 with ``allow_zero``, where 0 means "until stopped"),
    at most ``high``."""
    return number(0.0, high, low_open=not allow_zero, unit="s")


def rate_hz(high: float = MAX_RATE_HZ) -> Callable[[str], float]:
    """A rate: finite, > 0, at most ``high`` Hz."""
    return number(0.0, high, low_open=True, unit="Hz")


def _int(text: str) -> int:
    try:
        return int(text.strip())
    except ValueError:  # also a string of more digits than Python converts
        shown = text if len(text) <= 40 else text[:37] + "..."
        raise argparse.ArgumentTypeError(f"{shown!r} is not an integer") from None


def integer(low: int, high: int) -> Callable[[str], int]:
    """An integer in ``[low, high]``."""

    def convert(text: str) -> int:
        value = _int(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(f"must be {low}..{high}, not {text}")
        return value

    return _named("integer", convert)


drone_id = integer(1, MAX_DRONE_ID)
"""A vehicle's id (its MAVLink system id): 1..250."""

seed = integer(0, MAX_SEED)
"""A seed of the random draws: 0..2⁶⁴-1."""


def port(low: int = 1024, high: int = 65535, *, allow_zero: bool = False) -> Callable[[str], int]:
    """A TCP/UDP port in ``[low, high]`` (or 0, meaning none, with ``allow_zero``)."""
    inner = integer(low, high)

    def convert(text: str) -> int:
        if allow_zero and text.strip() == "0":
            return 0
        try:
            return inner(text)
        except argparse.ArgumentTypeError:
            zero = " (or 0: none)" if allow_zero else ""
            raise argparse.ArgumentTypeError(
                f"a port must be {low}..{high}{zero}, not {text}"
            ) from None

    return _named("port", convert)


# --- lists ---------------------------------------------------------------------------------


def int_list(
    low: int,
    high: int,
    *,
    ranges: bool = True,
    distinct: bool = False,
    max_count: int = MAX_LIST_COUNT,
    what: str = "values",
) -> Callable[[str], list[int]]:
    """``1-4`` / ``1,3,5`` / ``0-2,7``: integers in ``[low, high]``, in the order given, at
    most ``max_count`` of them (counted before any range is expanded)."""
    example = "1-4 or 1,3,5" if ranges else "1,3,5"

    def convert(text: str) -> list[int]:
        spans: list[tuple[int, int]] = []
        for part in text.split(","):
            first, dash, last = part.strip().partition("-")
            if dash and not ranges:
                raise argparse.ArgumentTypeError(f"{text!r} is not a list like {example}")
            try:
                lo = int(first)
                hi = int(last) if dash else lo
            except ValueError:
                raise argparse.ArgumentTypeError(f"{text!r} is not a list like {example}") from None
            if hi < lo:
                raise argparse.ArgumentTypeError(f"{part.strip()!r}: range ends before it starts")
            if lo < low or hi > high:
                raise argparse.ArgumentTypeError(f"{what} must be {low}..{high}, not {text}")
            spans.append((lo, hi))
        count = sum(hi - lo + 1 for lo, hi in spans)
        if count > max_count:
            raise argparse.ArgumentTypeError(f"{text!r} names {count} {what}; at most {max_count}")
        values = [v for lo, hi in spans for v in range(lo, hi + 1)]
        if distinct and len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"{text!r} names one of its {what} twice")
        return values

    return _named("list", convert)


seed_list = int_list(0, MAX_SEED, what="seeds")
"""Seeds like ``0-9``, ``0,3,5`` or ``0-2,7`` (at most :data:`MAX_LIST_COUNT`)."""

drone_ids = int_list(1, MAX_DRONE_ID, distinct=True, what="ids")
"""Distinct vehicle ids like ``1-8``, ``1,3,5`` or ``1-3,7``."""

port_list = int_list(1024, 65535, ranges=False, what="ports")
"""Ports like ``7401,7402`` (an empty string: none)."""


def optional_list(convert: Callable[[str], list[int]]) -> Callable[[str], list[int]]:
    """``convert``, with an empty (or blank) string meaning the empty list."""

    def wrapped(text: str) -> list[int]:
        return [] if not text.strip() else convert(text)

    return _named("list", wrapped)


_PROTOCOLS = ("tcp", "tls", "udp", "quic")


def _host_port(item: str, text: str) -> None:
    host, colon, number = item.rpartition(":")
    if not (colon and host.strip("[]") and number.isdigit() and 1 <= int(number) <= 65535):
        raise argparse.ArgumentTypeError(
            f"{item!r} of {text!r} is not a port, host:port or {'|'.join(_PROTOCOLS)}/host:port"
        )


def endpoint_list(text: str) -> list[str]:
    """Zenoh peers as the command line names them: ``7401,7402``, ``host:7401`` or
    ``tls/host:7401``, comma-separated (an empty string: none). Each port is checked
    (a bare port as a loopback port, 1024..65535); ``comms.session.endpoint`` spells them."""
    items = [t.strip() for t in text.split(",") if t.strip()]
    if len(items) > MAX_LIST_COUNT:
        raise argparse.ArgumentTypeError(f"{len(items)} endpoints; at most {MAX_LIST_COUNT}")
    for item in items:
        if item.isdigit():
            port_list(item)
            continue
        protocol, slash, rest = item.partition("/")
        if slash and protocol not in _PROTOCOLS:
            raise argparse.ArgumentTypeError(
                f"{item!r}: the protocol must be one of {', '.join(_PROTOCOLS)}"
            )
        _host_port(rest if slash else item, text)
    return items


_PX4_SCHEMES = ("udp", "udpin", "udpout", "tcp", "tcpin", "tcpout", "serial")


def px4_url(text: str) -> str:
    """A MAVSDK connection URL: ``udpin://127.0.0.1:14542``, ``serial:///dev/ttyACM0:921600``
    (a scheme MAVSDK knows, then its address with a port or baud rate)."""
    scheme, sep, rest = text.strip().partition("://")
    _, colon, number = rest.rpartition(":")
    high = 10_000_000 if scheme == "serial" else 65535  # a baud rate, or a port
    if not (
        sep and scheme in _PX4_SCHEMES and colon and number.isdigit() and 1 <= int(number) <= high
    ):
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a MAVSDK URL like udpin://127.0.0.1:14542 or "
            f"serial:///dev/ttyACM0:921600 (schemes: {', '.join(_PX4_SCHEMES)})"
        )
    return text.strip()


def swarm_name(text: str) -> str:
    """A swarm name as the key expressions take it (``comms.keys.check_swarm``)."""
    try:
        return check_swarm(text)
    except KeyExprError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


# --- paths ---------------------------------------------------------------------------------


def path(text: str) -> Path:
    """A path that is not empty (whether it exists is the loader's to say)."""
    if not text.strip():
        raise argparse.ArgumentTypeError("an empty path")
    if "\0" in text:
        raise argparse.ArgumentTypeError(f"{text!r}: a path has no NUL byte")
    return Path(text)


def _creatable(folder: Path) -> str | None:
    """Why ``folder`` could not be written or created (None if it can)."""
    probe = folder
    while not probe.exists():
        if probe.is_symlink():
            return f"{probe} is a broken link"
        parent = probe.parent
        if parent == probe:
            break
        probe = parent
    if not probe.is_dir():
        return f"{probe} is not a folder"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"{probe} is not writable"
    # os.access trusts the permission bits, which root passes everywhere (/proc, a
    # read-only mount): make and remove an empty folder there to be sure.
    try:
        os.rmdir(tempfile.mkdtemp(prefix=".write-check-", dir=probe))
    except OSError as exc:
        return f"{probe} is not writable ({exc.strerror or exc})"
    return None


def output_dir(text: str) -> Path:
    """A folder to write into: it exists and is writable, or it can be created (its
    nearest existing ancestor is a writable folder). Checked at parse time, before
    anything runs; nothing is created."""
    folder = path(text)
    why = _creatable(folder)
    if why is not None:
        raise argparse.ArgumentTypeError(f"cannot write folder {folder}: {why}")
    return folder


def output_file(text: str) -> Path:
    """A file to write: not a folder, and its folder is writable or can be created."""
    file = path(text)
    if file.is_dir():
        raise argparse.ArgumentTypeError(f"cannot write file {file}: it is a folder")
    why = _creatable(file.parent)
    if why is not None:
        raise argparse.ArgumentTypeError(f"cannot write file {file}: {why}")
    return file


def output_pattern(text: str) -> str:
    """A file name pattern (``truth{id}.mcap``) whose folder is writable or can be created."""
    output_file(text.replace("{id}", "1"))
    return text


# --- output --------------------------------------------------------------------------------


def json_ready(obj: object) -> object:
    """``obj`` as strict JSON carries it: non-finite floats as None, numpy values, tuples
    and non-string keys as plain ones. Values of unknown types are written with ``str``."""
    if hasattr(obj, "tolist") and callable(obj.tolist):  # numpy arrays and scalars
        obj = obj.tolist()
    if isinstance(obj, bool) or obj is None or isinstance(obj, int | str):
        return obj
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {_key(k): json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_ready(v) for v in obj]
    return str(obj)


def _key(key: object) -> str | int | float | bool | None:
    if hasattr(key, "item") and callable(key.item):
        key = key.item()
    if isinstance(key, float) and not math.isfinite(key):
        return str(key)
    return key if isinstance(key, str | int | float | bool) or key is None else str(key)


def dumps(obj: object, *, indent: int | None = None) -> str:
    """Strict JSON (RFC 8259) of ``obj``: :func:`json_ready`, then ``json.dumps`` with
    ``allow_nan=False``, so a NaN can never reach the text."""
    return json.dumps(json_ready(obj), indent=indent, allow_nan=False)


__all__ = [
    "EXIT_USAGE",
    "MAX_DRONE_ID",
    "MAX_DURATION_S",
    "MAX_LIST_COUNT",
    "MAX_RATE_HZ",
    "MAX_SEED",
    "Parser",
    "UsageError",
    "drone_id",
    "drone_ids",
    "dumps",
    "duration",
    "endpoint_list",
    "fail",
    "finite_float",
    "int_list",
    "integer",
    "json_ready",
    "non_negative",
    "number",
    "one_line",
    "optional_list",
    "output_dir",
    "output_file",
    "output_pattern",
    "path",
    "port",
    "port_list",
    "positive",
    "px4_url",
    "rate_hz",
    "seed",
    "seed_list",
    "swarm_name",
]
