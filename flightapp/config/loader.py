"""Read YAML into the schemas' plain dataclasses (:mod:`flightapp.config.schema`), turning
every failure into one :class:`ConfigError`.

pydantic validates here and nowhere else: what leaves this module is the schema's own
frozen dataclass, which the core, the simulator, the app and the mock read as they read any
other (``make lint``'s import contract keeps pydantic in this module).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import TypeAdapter, ValidationError

from flightapp.config.errors import ConfigError

M = TypeVar("M")


_ADAPTERS: dict[type[Any], TypeAdapter[Any]] = {}


def _adapter(model: type[Any]) -> TypeAdapter[Any]:
    """One validator per schema, built on first use (building it costs more than a file)."""
    adapter = _ADAPTERS.get(model)
    if adapter is None:
        adapter = _ADAPTERS[model] = TypeAdapter(model)
    return adapter


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing file or bad syntax becomes a :class:`ConfigError`."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except UnicodeDecodeError:
        raise ConfigError(path, "", "not UTF-8 text") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read file ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(path, "", f"not valid YAML{where}") from None


# Errors that only say "wrong type"; for a union, another branch's error is more telling.
_TYPE_ERRORS = {"float_parsing", "float_type", "list_type", "tuple_type", "dataclass_type",
                "dict_type"}  # fmt: skip
_KIND = {
    "float_parsing": "a number",
    "float_type": "a number",
    "list_type": "a list",
    "tuple_type": "a list",
    "dataclass_type": "a mapping",
    "dict_type": "a mapping",
}


def format_location(loc: tuple[int | str, ...]) -> str:
    """``("control", "translational", "k1")`` → ``control.translational.k1``; list indices
    in brackets. Pydantic's union-branch names (``float``, ``Axis``) are dropped."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif (
            part[:1].isupper()
            or "[" in part
            or part.startswith("constrained-")
            or part in {"float", "int", "function-after"}
        ):
            continue  # the name of a union branch, not a key
        else:
            out += f".{part}" if out else part
    return out


def validate(model: type[M], data: Any, path: Path) -> M:
    """Validate ``data`` against ``model``; the first error becomes a :class:`ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(path, "", "top level must be a mapping of keys to values")
    try:
        out: M = _adapter(model).validate_python(data)
        return out
    except ValidationError as exc:
        errors = exc.errors()
        err = errors[0]
        # For a union (number or mapping) pick the most specific branch error.
        for candidate in errors:
            if candidate["type"] not in _TYPE_ERRORS:
                err = candidate
                break
        loc = tuple(err["loc"])
        if err["type"] == "missing" and loc and isinstance(loc[-1], int):
            # A fixed-length list that is too short: blame the list, not its missing item.
            given = len(err["input"]) if isinstance(err["input"], list | tuple) else 0
            gaps = sum(e["type"] == "missing" and tuple(e["loc"][:-1]) == loc[:-1] for e in errors)
            loc = loc[:-1]
            err = {
                **err,
                "type": "too_short",
                "msg": f"must have {given + gaps} entries, not {given}",
            }
        key = format_location(loc)
        rule = _rule(err)
        if err["type"] in _TYPE_ERRORS:
            # Every branch of a union rejected the value's type: name all accepted kinds.
            kinds = [
                _KIND[e["type"]]
                for e in errors
                if e["type"] in _TYPE_ERRORS and format_location(tuple(e["loc"])) == key
            ]
            if len(set(kinds)) > 1:
                rule = "must be " + " or ".join(dict.fromkeys(kinds))
        if err["type"] == "value_error" and isinstance(err.get("input"), dict):
            # A model validator's "end_s must be > start_s": blame the key it starts with.
            first, _, rest = rule.partition(" ")
            if first in err["input"] and rest:
                key, rule = (f"{key}.{first}" if key else first), rest
        raise ConfigError(path, key, rule) from None


def _rule(err: Any) -> str:
    kind = err["type"]
    if kind == "unexpected_keyword_argument":
        return "unknown key"
    if kind == "finite_number":
        return "must be a finite number (not NaN or inf)"
    if kind == "missing":
        return "required key is missing"
    if kind in {"dataclass_type", "dict_type"}:
        return "must be a mapping of keys to values"
    cause = err.get("ctx", {}).get("error")
    if kind == "value_error" and cause is not None:
        return str(cause)
    msg = " ".join(str(err["msg"]).split())
    return msg[0].lower() + msg[1:] if msg else "invalid value"


def load(model: type[M], path: Path) -> M:
    return validate(model, read_yaml(path), path)
