"""simgi subcommands, one module each (see :mod:`simgi.cli`)."""
