"""The end of every comparison script: its markdown printed and, when asked, written atomically."""

from __future__ import annotations

from pathlib import Path

from simgi.io import atomic_write_text


def publish(lines: list[str], out: str | None) -> int:
    """Print the markdown ``lines`` and write them to ``out`` (atomically; None: print only); returns 0, the
    script's exit status."""
    text = "\n".join(lines) + "\n"
    print(text)
    if out:
        atomic_write_text(Path(out), text)
    return 0
