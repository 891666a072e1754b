"""The one exception base of propid and its few specialisations."""

from __future__ import annotations


class PropidError(Exception):
    """Base of every error propid raises on purpose."""


class ConfigError(PropidError, ValueError):
    """A configuration value is missing or malformed.

    The message names the key and states the expected form against the actual value.
    """

    def __init__(self, key: str, expected: str, actual: object) -> None:
        self.key = key
        self.expected = expected
        self.actual = actual
        super().__init__(f"config key '{key}': expected {expected}, got {actual!r}")


class TaskFileError(PropidError, ValueError):
    """A task decomposition file is malformed; the message names the bad entry."""


class MessageError(PropidError, ValueError):
    """A message could not be decoded or failed validation; the message says why."""
