"""Errors of bad input.

Library code raises ``ValueError`` or one of the ``ValueError`` subclasses here, which name the file, key and
value and what was expected; only the command line (:func:`simgi.cli.dispatch`) turns them into
``error: <message>`` and exit status 2.
"""

from __future__ import annotations

EXIT_USER_ERROR = 2


class UserError(Exception):
    """A command-line argument that cannot be used (raised by ``simgi.commands`` / ``recon.commands`` only).

    The CLI catches it, prints ``error: <message>`` to stderr and exits with status 2.
    """


class ConfigError(ValueError):
    """A scene file or ``--set`` override that is malformed, unknown or out of range."""

    def __init__(self, source: str, key: str, value: object, expected: str):
        self.source, self.key, self.value, self.expected = source, key, value, expected
        super().__init__(f"{source}: key '{key}' = {value!r}: expected {expected}")

    def __reduce__(self):
        # picklable with its four fields, so it crosses process boundaries (simgi.parallel workers) intact
        return type(self), (self.source, self.key, self.value, self.expected)


class DatasetError(ValueError):
    """A dataset folder, file or manifest that is missing, corrupt, inconsistent or cannot be written.

    A ``ValueError``, so library callers need no simgi class to catch it; the CLI prints it as ``error: ...``.
    """
