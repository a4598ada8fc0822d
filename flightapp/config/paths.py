"""Where a config file named on a command line is found.

A name with a folder in it (``deploy/graphs/p1.yaml``, ``./p1.yaml``, ``/etc/x.yaml``) is
read as given. A bare name (``p1.yaml``, or ``p1`` meaning ``p1.yaml``) is looked for, first
found wins, in

1. the current directory;
2. ``<dir>/<kind>/`` for each ``<dir>`` of the environment variable ``FLIGHTAPP_PATH``
   (folders laid out like ``deploy/``, separated by ``:``);
3. the repository's ``deploy/<kind>/`` (located from the installed package);
4. ``~/.config/flightapp/<kind>/``, then ``/etc/flightapp/<kind>/`` (an app installed on a
   companion computer);

where ``<kind>`` is ``graphs``, ``scenarios``, ``rehearsals`` or ``vehicles`` (a geofence
is looked for in the folders themselves: ``deploy/geofence.yaml``). A name found nowhere is
one :class:`ConfigError` listing every place looked in.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Final, Literal

from flightapp.config.errors import ConfigError

Kind = Literal["graphs", "scenarios", "rehearsals", "vehicles", "geofence"]
KINDS: Final[tuple[Kind, ...]] = ("graphs", "scenarios", "rehearsals", "vehicles", "geofence")
ENV_VAR: Final = "FLIGHTAPP_PATH"
SUFFIX: Final = ".yaml"
# flightapp/config/paths.py -> the repository root (or site-packages once installed)
DEPLOY: Final = Path(__file__).resolve().parents[2] / "deploy"
DEFAULT_POLICIES: Final = DEPLOY / "policies" / "formation"
"""The gain policy a rehearsal with ``policy: true`` flies unless it names another, and the
simulator's ``formation-policy``: the formation policy."""

APP_GAINS: Final[dict[str, Path]] = {
    "p1": DEPLOY / "policies" / "position_cmaes_formation_p1.json",
}
"""The CMA-ES gain file (its translational k1, k2, k4 replace the scenario's) the flight app
flies without ``--gains``, ``--scenario-gains`` or ``--policies``, by scenario name: for p1's
scenario (p1 and the eight-drone mission fly it) the formation CMA-ES constants tuned on it,
first over the end-to-end verdicts of 2026-12-25 (``docs/results.md``, "The shipped
default"). A scenario not named here flies its own constants: tuned gains hold for the
vehicle, ``k3`` and sign boundary they were tuned with, so a scenario earns an entry by a
verdict of its own."""

APP_POLICIES: Final[Path | None] = None
"""A gain policy folder the flight app flies without ``--policies``, in place of
:data:`APP_GAINS`; ``None``: no policy (the policy ranks behind the CMA-ES constants)."""


def shown(path: Path | str) -> str:
    """``path`` relative to the repository when it lies inside it (as a command or a report
    names it), else as given."""
    try:
        return str(Path(path).resolve().relative_to(DEPLOY.parent))
    except ValueError:
        return str(path)


def search_dirs(kind: Kind) -> list[Path]:
    """The folders a bare name of ``kind`` is looked for in, after the current directory."""
    sub = "" if kind == "geofence" else kind
    roots = [Path(p).expanduser() for p in os.environ.get(ENV_VAR, "").split(os.pathsep) if p]
    roots.append(DEPLOY)
    with contextlib.suppress(RuntimeError):  # no home directory to expand
        roots.append(Path.home() / ".config" / "flightapp")
    roots.append(Path("/etc/flightapp"))
    out: list[Path] = []
    for root in roots:
        folder = root / sub if sub else root
        if folder not in out:
            out.append(folder)
    return out


def _names(name: str) -> list[str]:
    """``p1`` is also ``p1.yaml``; a name with a suffix is only itself."""
    return [name] if Path(name).suffix else [name, name + SUFFIX]


def resolve(path: Path | str, kind: Kind) -> Path:
    """The file ``path`` names (see the module doc); ``ConfigError`` when there is none.

    An existing file is returned exactly as given, so messages keep the user's spelling.
    """
    given = Path(path)
    text = str(path)
    if not text or "\0" in text:
        raise ConfigError(text or "''", "", "not a file name")
    try:
        if given.exists():  # a file, or a folder the loader then refuses to read
            return given
    except OSError:  # a name too long for the file system
        pass
    names = _names(text)
    bare = given.parent == Path(".") and not text.startswith(("./", ".\\"))
    if not bare:  # read as given (relative to the current directory), or with ".yaml"
        for name in names[1:]:
            if Path(name).is_file():
                return Path(name)
        also = f" (nor {names[1]})" if len(names) > 1 else ""
        raise ConfigError(given, "", f"file not found{also}")
    try:
        here = Path.cwd()
    except OSError:  # the current directory was removed
        here = Path(".")
    folders = [here, *search_dirs(kind)]
    for k, folder in enumerate(folders):
        for name in names:
            candidate = Path(name) if k == 0 else folder / name
            try:
                if candidate.is_file():
                    return candidate
            except OSError:  # a name too long for the file system, a folder we may not read
                continue
    where = ", ".join(map(str, folders))
    raise ConfigError(given, "", f"file not found: looked for {' or '.join(names)} in {where}")
