"""The one error type of the configuration edge."""

from __future__ import annotations

from pathlib import Path

# Longest key or rule a message carries: a fuzzed 1 MB key must still make a readable line.
MAX_KEY = 200
MAX_RULE = 1000


class ConfigError(ValueError):
    """A configuration file is missing or invalid.

    ``str(err)`` is one line naming the file, the key and the rule, for example
    ``deploy/graphs/s1.yaml: adjacency: symmetric adjacency: a_12 != a_21``.
    """

    def __init__(self, path: Path | str, key: str, rule: str) -> None:
        self.path = _one_line(str(path))
        self.key = _shorten(_one_line(key), MAX_KEY)
        self.rule = _shorten(_one_line(rule), MAX_RULE)
        super().__init__(
            f"{self.path}: {self.key}: {self.rule}" if key else f"{self.path}: {self.rule}"
        )


class FieldError(ValueError):
    """Raised by a schema's ``__post_init__`` check that concerns one key of the record (or a
    key under it, ``"box.x_m"``): the loader reports ``key`` instead of the record's own."""

    def __init__(self, key: str, rule: str) -> None:
        self.key = key
        super().__init__(rule)


def _one_line(text: str) -> str:
    """Escape line breaks (a YAML key may hold one) so the message stays one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")


def _shorten(text: str, limit: int) -> str:
    return text if len(text) <= limit else text[: limit - 1] + "…"
