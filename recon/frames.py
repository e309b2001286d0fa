"""The ``--frames A:B[:S]`` selection shared by every recon command: one parser for its syntax and its range."""

from __future__ import annotations

import argparse


def frame_slice(spec: str) -> slice | int:
    """Parse ``A:B[:S]`` (a Python slice, end exclusive, either side may be empty) or a single frame ``N``.

    Only the syntax is checked here, so that argparse can refuse a malformed selection before the dataset is
    opened; :func:`parse_frame_range` then checks it against the number of frames.

    Parameters
    ----------
    spec : str
        The selection as typed, e.g. ``"0:40:2"``, ``":10"`` or ``"7"``.

    Returns
    -------
    slice or int
        The slice, or the frame number of a single frame.

    Raises
    ------
    ValueError
        Not one to three integers separated by ``:``, an empty string, or a step below 1.
    """
    parts = spec.split(":")
    try:
        if len(parts) > 3:
            raise ValueError
        nums = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise ValueError(f"{spec!r}: expected A:B or A:B:STEP (integers, end exclusive)") from None
    if len(nums) == 1:
        if nums[0] is None:
            raise ValueError("expected A:B or a frame number, got an empty string")
        return nums[0]
    if len(nums) == 3 and nums[2] is not None and nums[2] < 1:
        raise ValueError(f"{spec!r}: the step must be a positive integer")
    return slice(*nums)


def frame_range_arg(text: str) -> str:
    """argparse ``type`` of ``--frames``: the text unchanged when :func:`frame_slice` accepts it.

    Parameters
    ----------
    text : str
        The argument as given.
    """
    try:
        frame_slice(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return text


def parse_frame_range(spec: str | None, n: int) -> list[int]:
    """Frame indices selected by ``A:B[:S]`` (a Python slice of ``range(n)``, end exclusive) or ``A``.

    Parameters
    ----------
    spec : str or None
        The selection (None or empty: every frame), see :func:`frame_slice`.
    n : int
        Number of frames available.

    Returns
    -------
    list of int
        The selected frame positions, non-empty.

    Raises
    ------
    ValueError
        A malformed selection, a step below 1, a frame out of range or an empty selection.
    """
    if not spec:
        return list(range(n))
    try:
        sel = frame_slice(spec)
    except ValueError as e:
        raise ValueError(f"--frames {e}") from None
    if isinstance(sel, int):
        if not 0 <= sel < n:
            raise ValueError(f"--frames {spec!r}: frame {sel} is not among the {n} frames (0..{n - 1})")
        return [sel]
    idx = list(range(n))[sel]
    if not idx:
        raise ValueError(f"--frames {spec!r}: selects no frame of the {n} in the dataset")
    return idx
