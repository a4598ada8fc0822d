"""The one error type of the configuration edge."""

from __future__ import annotations

from pathlib import Path


class ConfigError(ValueError):
    """A configuration file is missing or invalid.

    ``str(err)`` is one line naming the file, the key and the rule, for example
    ``deploy/graphs/s1.yaml: adjacency: symmetric adjacency: a_12 != a_21``.
    """

    def __init__(self, path: Path | str, key: str, rule: str) -> None:
        self.path = str(path)
        self.key = key
        self.rule = rule
        super().__init__(f"{self.path}: {key}: {rule}" if key else f"{self.path}: {rule}")
