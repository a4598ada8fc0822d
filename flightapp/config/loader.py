"""Read YAML into pydantic models, turning every failure into one :class:`ConfigError`."""

from __future__ import annotations

from pathlib import Path
from typing import Any, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from flightapp.config.errors import ConfigError

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base of every config model: unknown keys, NaN and ±inf are rejected; values frozen."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=False)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; a missing file or bad syntax becomes a :class:`ConfigError`."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read file ({exc.strerror})") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise ConfigError(path, "", f"not valid YAML{where}") from None


def format_location(loc: tuple[int | str, ...]) -> str:
    """``("control", "translational", "k1")`` → ``control.translational.k1``; list indices
    in brackets. Pydantic's union-branch names (``float``, ``Axis``) are dropped."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif part[:1].isupper() or "[" in part or part in {"float", "int", "function-after"}:
            continue  # the name of a union branch, not a key
        else:
            out += f".{part}" if out else part
    return out


def validate(model: type[M], data: Any, path: Path) -> M:
    """Validate ``data`` against ``model``; the first error becomes a :class:`ConfigError`."""
    if not isinstance(data, dict):
        raise ConfigError(path, "", "top level must be a mapping of keys to values")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        # For a union (number or mapping) pick the most specific branch error.
        for candidate in exc.errors():
            if candidate["type"] not in {"float_parsing", "float_type", "model_type", "dict_type"}:
                err = candidate
                break
        key = format_location(tuple(err["loc"]))
        rule = "unknown key" if err["type"] == "extra_forbidden" else _rule(err)
        raise ConfigError(path, key, rule) from None


def _rule(err: Any) -> str:
    msg = str(err["msg"])
    if err["type"] == "finite_number":
        return "must be a finite number (not NaN or inf)"
    if err["type"] == "missing":
        return "required key is missing"
    return msg[0].lower() + msg[1:] if msg else "invalid value"


def load(model: type[M], path: Path) -> M:
    return validate(model, read_yaml(path), path)
