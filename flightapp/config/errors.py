"""The one error type of the configuration edge."""

from __future__ import annotations

from pathlib import Path


class ConfigError(ValueError):
    """A configuration file is missing or invalid.

    ``str(err)`` is one line naming the file, the key and the rule, for example
    ``deploy/graphs/s1.yaml: adjacency: symmetric adjacency: a_12 != a_21``.
    """

    def __init__(self, path: Path | str, key: str, rule: str) -> None:
        self.path = _one_line(str(path))
        self.key = _one_line(key)
        self.rule = _one_line(rule)
        super().__init__(
            f"{self.path}: {self.key}: {self.rule}" if key else f"{self.path}: {self.rule}"
        )


def _one_line(text: str) -> str:
    """Escape line breaks (a YAML key may hold one) so the message stays one line."""
    return text.replace("\r", "\\r").replace("\n", "\\n")
