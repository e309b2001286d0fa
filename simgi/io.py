"""Atomic file writes: a file either exists complete or not at all (write to a temp file, fsync, rename)."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from simgi.errors import UserError


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (same-directory temp file, fsync, ``os.replace``)."""
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write UTF-8 ``text`` to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def make_output_dir(path: str | Path, what: str = "output") -> Path:
    """Create folder ``path`` (and parents) for writing; a file in the way or an OS refusal is a UserError."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise UserError(f"{p}: {what} path exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise UserError(f"{p}: cannot create the {what} folder ({e.strerror or e})") from None
    return p
