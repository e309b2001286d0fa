"""Errors of bad input: the CLI prints them without a traceback (exit status 2)."""

from __future__ import annotations

EXIT_USER_ERROR = 2


class UserError(Exception):
    """A mistake in the user's input (file, key, value) with a message that names it.

    The CLI catches it, prints ``error: <message>`` to stderr and exits with status 2.
    """


class ConfigError(UserError):
    """A scene file or ``--set`` override that is malformed, unknown or out of range."""

    def __init__(self, source: str, key: str, value: object, expected: str):
        self.source, self.key, self.value, self.expected = source, key, value, expected
        super().__init__(f"{source}: key '{key}' = {value!r}: expected {expected}")


class DatasetError(ValueError):
    """A dataset folder, file or manifest that is missing, corrupt, inconsistent or cannot be written.

    A ``ValueError``, so library callers need no simgi class to catch it; the CLI prints it as ``error: ...``.
    """
