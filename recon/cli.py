"""The ``recon`` command line: one subcommand per module in :mod:`recon.commands`."""

from __future__ import annotations

import sys

from simgi.cli import dispatch


def main(argv: list[str] | None = None) -> int:
    return dispatch("recon", "recon.commands", "Reconstruct GI-tract maps from capsule sequences.", argv)


if __name__ == "__main__":
    sys.exit(main())
