"""The ``simgi`` command line: one subcommand per module in :mod:`simgi.commands`.

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
Library code refuses bad input with ``ValueError`` (or :class:`simgi.errors.UserError`, its older CLI form);
the dispatcher prints either as ``error: <message>`` without a traceback, exit status 2.
So is every ``OSError`` that reaches the dispatcher (an unreadable scene file, a dataset file without read
permission, ``-o /proc/x``, a folder given for a file): ``error: <file>: <reason>``, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from simgi.errors import EXIT_USER_ERROR, UserError


def _command_modules(package: str):
    pkg = importlib.import_module(package)
    for info in sorted(pkgutil.iter_modules(pkg.__path__), key=lambda i: i.name):
        if not info.name.startswith("_"):
            yield importlib.import_module(f"{package}.{info.name}")


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # usage errors exit 2 like every user error
        self.print_usage(sys.stderr)
        self.exit(EXIT_USER_ERROR, f"{self.prog}: error: {message}\n")


def build_parser(prog: str, package: str, description: str) -> argparse.ArgumentParser:
    parser = _Parser(prog=prog, description=description)
    version = importlib.import_module(package.split(".")[0]).__version__
    parser.add_argument("--version", action="version", version=f"{prog} {version}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for mod in _command_modules(package):
        p = sub.add_parser(mod.NAME, help=mod.HELP, description=mod.HELP)
        mod.add_arguments(p)
        p.set_defaults(_run=mod.run)
    return parser


def os_error_message(e: OSError) -> str:
    """``<file>: <reason>`` for an ``OSError`` (both files of a rename; the reason without the errno).

    Parameters
    ----------
    e : OSError
        The error, e.g. ``PermissionError(13, 'Permission denied', 'scene.toml')``.
    """
    reason = e.strerror or str(e) or type(e).__name__
    names = [str(n) for n in (e.filename, e.filename2) if n is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


def dispatch(prog: str, package: str, description: str, argv: list[str] | None = None) -> int:
    parser = build_parser(prog, package, description)
    args = parser.parse_args(argv)
    if not getattr(args, "_run", None):
        parser.print_help()
        return EXIT_USER_ERROR
    try:
        return int(args._run(args) or 0)
    except (UserError, ValueError) as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except OSError as e:
        print(f"{prog}: error: {os_error_message(e)}", file=sys.stderr)
        return EXIT_USER_ERROR
    except MemoryError:
        print(f"{prog}: error: out of memory: the job needs more memory than this machine has; make it smaller "
              "(fewer frames, a smaller camera or mesh)", file=sys.stderr)
        return EXIT_USER_ERROR
    except KeyboardInterrupt:
        print(f"{prog}: interrupted; finished work is kept (use --resume where the command has it)",
              file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    return dispatch("simgi", "simgi.commands", "Synthetic capsule-endoscopy sequences with exact geometry.", argv)


if __name__ == "__main__":
    sys.exit(main())
