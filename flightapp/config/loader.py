"""Read YAML into the schemas' plain dataclasses (:mod:`flightapp.config.schema`), turning
every failure into one :class:`ConfigError`.

pydantic validates here and nowhere else: what leaves this module is the schema's own
frozen dataclass, which the core, the simulator, the app and the mock read as they read any
other (``make lint``'s import contract keeps pydantic in this module).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Final, TypeVar

import yaml
from pydantic import TypeAdapter, ValidationError

from flightapp.config.errors import ConfigError, FieldError
from flightapp.config.policy_file import parse_json
from flightapp.config.schema import PREDICATE_RULES

M = TypeVar("M")


_ADAPTERS: dict[type[Any], TypeAdapter[Any]] = {}


def _adapter(model: type[Any]) -> TypeAdapter[Any]:
    """One validator per schema, built on first use (building it costs more than a file)."""
    adapter = _ADAPTERS.get(model)
    if adapter is None:
        adapter = _ADAPTERS[model] = TypeAdapter(model)
    return adapter


# Bounds of every file this edge reads (summarised in README.md): the
# shipped configs are 1-2 kB and 5 levels deep, a policy header 3 kB; far beyond either is a
# mistake or an attack, refused before it costs memory or Python's recursion limit.
MAX_BYTES: Final = 1 << 20  # 1 MiB of text
MAX_DEPTH: Final = 64  # nested mappings and lists
MAX_NODES: Final = 1 << 20  # values after expanding YAML aliases (``*name``)


def read_text(path: Path, limit: int = MAX_BYTES) -> str:
    """A file's text, at most ``limit`` bytes of UTF-8, or a :class:`ConfigError`."""
    try:
        with path.open("rb") as f:
            raw = f.read(limit + 1)
    except FileNotFoundError:
        raise ConfigError(path, "", "file not found") from None
    except IsADirectoryError:
        raise ConfigError(path, "", "cannot read file (a folder, not a file)") from None
    except OSError as exc:
        raise ConfigError(path, "", f"cannot read file ({exc.strerror or exc})") from None
    if len(raw) > limit:
        raise ConfigError(path, "", f"file is larger than {limit} bytes")
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError:
        raise ConfigError(path, "", "not UTF-8 text") from None


class _TooLargeError(Exception):
    """A YAML document deeper than MAX_DEPTH or larger than MAX_NODES once expanded."""


# libyaml's parser when PyYAML has it (ten times faster); the depth is checked on its event
# stream, which is flat, before anything recursive composes the document.
_Loader: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_OPEN = (yaml.SequenceStartEvent, yaml.MappingStartEvent)
_CLOSE = (yaml.SequenceEndEvent, yaml.MappingEndEvent)


def _check_depth(text: str) -> None:
    depth = 0
    for event in yaml.parse(text, Loader=_Loader):
        if isinstance(event, _OPEN):
            depth += 1
            if depth > MAX_DEPTH:
                mark = event.start_mark
                where = f" at line {mark.line + 1}" if mark is not None else ""
                raise _TooLargeError(f"nested deeper than {MAX_DEPTH} levels{where}")
        elif isinstance(event, _CLOSE):
            depth -= 1


def _load_bounded(text: str) -> Any:
    """PyYAML's safe load, refusing before constructing anything a document nested deeper
    than :data:`MAX_DEPTH` or expanding (an alias counted each time it is used) to more than
    :data:`MAX_NODES` values; a recursive alias is refused too."""
    _check_depth(text)
    loader = _Loader(text)
    try:
        node = loader.get_single_node()
        if node is None:
            return None
        _check_expanded(node)
        return loader.construct_document(node)
    finally:
        loader.dispose()


def _check_expanded(root: yaml.Node) -> None:
    """Depth and value count of ``root`` with every alias expanded, without recursion."""
    size: dict[int, tuple[int, int]] = {}  # id(node) -> (values, depth), once done
    open_: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        children: list[yaml.Node] = []
        if isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        elif isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        if done:
            open_.discard(key)
            kids = [size[id(c)] for c in children]
            count = 1 + sum(k[0] for k in kids)
            nests = isinstance(node, yaml.CollectionNode)
            depth = nests + max((k[1] for k in kids), default=0)
            if count > MAX_NODES:
                raise _TooLargeError(f"expands to more than {MAX_NODES} values (YAML aliases)")
            if depth > MAX_DEPTH:
                raise _TooLargeError(f"nested deeper than {MAX_DEPTH} levels (YAML aliases)")
            size[key] = (count, depth)
            continue
        if key in size:
            continue
        if key in open_:
            raise _TooLargeError("a YAML alias refers to itself (a recursive structure)")
        open_.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in size)


def parse_yaml(text: str, path: Path) -> Any:
    """Parse YAML text within the bounds above; any failure is a :class:`ConfigError`."""
    try:
        return _load_bounded(text)
    except _TooLargeError as exc:
        raise ConfigError(path, "", f"not accepted YAML: {exc}") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        problem = str(getattr(exc, "problem", "") or "")
        if "nesting depth" in problem:  # libyaml's own bound (1000), met before ours
            raise ConfigError(path, "", f"nested deeper than {MAX_DEPTH} levels{where}") from None
        raise ConfigError(path, "", f"not valid YAML{where}") from None
    except (ValueError, OverflowError, RecursionError) as exc:
        # e.g. an integer of more than 4300 digits (Python's int() limit)
        raise ConfigError(path, "", f"not accepted YAML: {exc}") from None


def read_yaml(path: Path) -> Any:
    """Parse a YAML file (at most :data:`MAX_BYTES`, nested at most :data:`MAX_DEPTH`
    deep); a missing file, bad syntax or a bound exceeded becomes a :class:`ConfigError`."""
    return parse_yaml(read_text(path), path)


def read_json(path: Path) -> Any:
    """Parse a JSON file within the same bounds as :func:`read_yaml`."""
    try:
        return parse_json(read_text(path), max_depth=MAX_DEPTH)
    except ValueError as exc:
        if isinstance(exc, ConfigError):
            raise
        raise ConfigError(path, "", f"not valid JSON: {exc}") from None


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
        cause = err.get("ctx", {}).get("error")
        if err["type"] == "value_error" and isinstance(cause, FieldError):
            # A __post_init__ check about one key of the record: name that key.
            sep = "" if not key or cause.key.startswith("[") else "."
            key = f"{key}{sep}{cause.key}"
            raise ConfigError(path, key, rule) from None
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
    if kind == "predicate_failed":
        name = str(err["msg"]).split("'")[1] if "'" in str(err["msg"]) else ""
        return PREDICATE_RULES.get(name, "invalid value")
    if kind in {"dataclass_type", "dict_type"}:
        return "must be a mapping of keys to values"
    cause = err.get("ctx", {}).get("error")
    if kind == "value_error" and cause is not None:
        return str(cause)
    msg = " ".join(str(err["msg"]).split())
    return msg[0].lower() + msg[1:] if msg else "invalid value"


def load(model: type[M], path: Path) -> M:
    return validate(model, read_yaml(path), path)
