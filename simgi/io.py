"""File-system edges shared by every command: atomic writes, output folders, locks and closed datasets.

* :func:`atomic_write_bytes`: a file either exists complete or not at all (temp file, fsync, rename), with the
  permission bits the process umask gives (``0644`` under the usual ``022``), like any ``open()``.
* :func:`make_output_dir`: the ``-o`` folder, with clear errors.
* :func:`output_lock`: an ``fcntl`` advisory lock on an output folder, so two writers never interleave.
* :func:`inside`: a relative path that stays inside a folder (no ``..``, no absolute path, no symlink out).
"""

from __future__ import annotations

import contextlib
import errno
import os
import stat
import tempfile
from collections.abc import Iterator
from pathlib import Path, PurePosixPath


def _umask() -> int:
    """The process umask, read without changing it where ``/proc`` tells it."""
    try:
        with open("/proc/self/status", encoding="ascii") as f:
            for line in f:
                if line.startswith("Umask:"):
                    return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    old = os.umask(0o022)  # pragma: no cover - no /proc: the only portable way to read it
    os.umask(old)
    return old


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (same-directory temp file, fsync, ``os.replace``).

    Parameters
    ----------
    path : str or Path
        The file to write; its folder is created when missing.
    data : bytes
        The whole content.

    Notes
    -----
    ``mkstemp`` creates its file with mode 0600; the file is given ``0666 & ~umask`` before the rename, the
    mode a plain ``open(path, "w")`` would give, so a dataset can be shared.
    """
    p = Path(path)
    if str(path) == "":
        raise ValueError("empty output path: give a file name")
    if p.is_dir():
        raise IsADirectoryError(errno.EISDIR, "is a folder, expected a file path", str(p))
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.", suffix=".tmp", dir=p.parent)
    except OSError as e:  # name the file the user asked for, not the temp file
        raise type(e)(e.errno, f"cannot write ({e.strerror or e})", str(p)) from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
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
    """Write UTF-8 ``text`` to ``path`` atomically (see :func:`atomic_write_bytes`).

    Parameters
    ----------
    path : str or Path
        The file to write.
    text : str
        The whole content.
    """
    atomic_write_bytes(path, text.encode("utf-8"))


def make_output_dir(path: str | Path, what: str = "output") -> Path:
    """Create folder ``path`` (and parents) for writing; a file in the way or an OS refusal is a ValueError.

    Parameters
    ----------
    path : str or Path
        The folder; an empty string is refused (it would mean the current folder).
    what : str
        What the folder is, for the messages (``output``, ``export``...).

    Returns
    -------
    Path
        ``path`` as a Path.
    """
    if str(path) == "":
        raise ValueError(f"empty {what} path: give a folder name")
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{p}: {what} path exists and is not a folder")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise ValueError(f"{p}: cannot create the {what} folder ({e.strerror or e})") from None
    return p


@contextlib.contextmanager
def output_lock(folder: str | Path, what: str = "output") -> Iterator[Path]:
    """Hold an exclusive ``fcntl`` advisory lock on an output folder while writing into it.

    The lock is taken on the folder itself (``flock`` on its file descriptor), so no lock file is left in a
    dataset or a recon output; it is released when the block ends or the process dies (SIGKILL included).
    Every writer of this project (``simgi render``, the ``recon`` commands) takes it, so a second writer into
    the same folder fails at once instead of interleaving its files with the first one's.

    Parameters
    ----------
    folder : str or Path
        The output folder (created when missing, see :func:`make_output_dir`).
    what : str
        What the folder is, for the messages.

    Yields
    ------
    Path
        The folder.

    Raises
    ------
    ValueError
        Another process holds the lock (before anything is written), or the folder cannot be opened.
    """
    import fcntl

    root = make_output_dir(folder, what)
    try:
        fd = os.open(root, os.O_RDONLY | os.O_DIRECTORY)
    except OSError as e:
        raise ValueError(f"{root}: cannot open the {what} folder to lock it ({e.strerror or e})") from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            raise ValueError(f"{root}: another process is writing into this {what} folder (it holds the folder's "
                            "lock); wait for it to finish or choose another folder") from None
        yield root
    finally:
        os.close(fd)  # closing releases the lock


def _is_relative_to(p: Path, root: Path) -> bool:
    return p == root or root in p.parents


def inside(root: str | Path, rel: str, what: str = "file") -> Path:
    """``root / rel`` after checking that it stays inside ``root``.

    Parameters
    ----------
    root : str or Path
        A dataset (or output) folder.
    rel : str
        A relative POSIX path as a manifest lists it, e.g. ``rgb/000003.png``.
    what : str
        What the path is, for the messages.

    Returns
    -------
    Path
        ``root / rel``.

    Raises
    ------
    ValueError
        ``rel`` is empty, absolute, has a ``..`` or empty component, or resolves (through a symlink of it or
        of one of its folders) outside ``root``.
    """
    problem = path_problem(root, rel)
    if problem:
        raise ValueError(f"{Path(root) / rel if isinstance(rel, str) else root}: {what} {problem}")
    return Path(root) / rel


def relative_path_problem(rel: object) -> str | None:
    """Why ``rel`` is not a plain relative POSIX path inside a folder, or ``None`` when it is.

    Parameters
    ----------
    rel : object
        A path as listed in a manifest.
    """
    if not isinstance(rel, str) or not rel:
        return "path is not a non-empty string"
    if "\\" in rel or "\x00" in rel:
        return "path has a backslash or NUL"
    pp = PurePosixPath(rel)
    if pp.is_absolute():
        return "path is absolute (a dataset lists only paths inside itself)"
    if any(part in ("..", ".", "") for part in rel.split("/")):
        return "path has a '..', '.' or empty component (a dataset lists only paths inside itself)"
    return None


def path_problem(root: str | Path, rel: object) -> str | None:
    """Why ``root / rel`` does not stay inside ``root`` (see :func:`inside`), or ``None`` when it does.

    Parameters
    ----------
    root : str or Path
        The folder.
    rel : object
        The relative path to check.
    """
    bad = relative_path_problem(rel)
    if bad:
        return bad
    root = Path(root)
    try:
        real_root = root.resolve()
        target = (root / rel).resolve()
    except (OSError, RuntimeError) as e:  # RuntimeError: a symlink loop (Python < 3.13)
        return f"cannot be resolved ({getattr(e, 'strerror', None) or e})"
    if not _is_relative_to(target, real_root):
        return f"leaves the dataset through a symlink (resolves to {target})"
    return None


def is_regular_file(path: str | Path) -> bool:
    """Whether ``path`` is a regular file, not following a final symlink.

    Parameters
    ----------
    path : str or Path
        The path to test.
    """
    try:
        return stat.S_ISREG(os.lstat(path).st_mode)
    except OSError:
        return False


def strict_json(obj: object) -> object:
    """``obj`` with every non-finite float replaced by ``None`` and numpy scalars/arrays made plain Python.

    Parameters
    ----------
    obj : object
        A JSON-like tree (dicts, lists, tuples, numbers, strings, numpy values).

    Returns
    -------
    object
        A tree that ``json.dumps(..., allow_nan=False)`` accepts: strict JSON, NaN written as ``null``; a dict
        key whose value was not finite gets a sibling ``key + "_note"`` saying so (unless one exists).
    """
    import math

    import numpy as np

    if isinstance(obj, dict):
        out = {}
        for k, v in obj.items():
            out[str(k)] = c = strict_json(v)
            if c is None and isinstance(v, (float, np.floating)) and not math.isfinite(float(v)):
                out.setdefault(f"{k}_note", f"not finite ({float(v)})")  # the reason beside the null
        return out
    if isinstance(obj, (list, tuple)):
        return [strict_json(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return strict_json(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj


def json_text(obj: object, indent: int | None = 1) -> str:
    """Strict JSON text of ``obj`` (:func:`strict_json`: NaN and infinities as ``null``), ending in a newline.

    Parameters
    ----------
    obj : object
        A JSON-like tree.
    indent : int or None
        As in :func:`json.dumps`.
    """
    import json

    return json.dumps(strict_json(obj), indent=indent, allow_nan=False) + "\n"
