"""The ``--frames A:B[:S]`` selection shared by every recon command."""

from __future__ import annotations

from simgi.errors import UserError


def parse_frame_range(spec: str | None, n: int) -> list[int]:
    """Frame indices selected by ``A:B[:S]`` (a Python slice of ``range(n)``, end exclusive) or ``A``.

    Parameters
    ----------
    spec : str or None, the selection (None or empty: every frame).
    n : int, number of frames available.

    Returns
    -------
    list of int, non-empty. Raises UserError for a malformed spec, a zero step or an empty selection.
    """
    if not spec:
        return list(range(n))
    parts = spec.split(":")
    try:
        if len(parts) == 1:
            k = int(parts[0])
            if not 0 <= k < n:
                raise UserError(f"--frames {spec!r}: frame {k} is not among the {n} frames (0..{n - 1})")
            return [k]
        if len(parts) > 3:
            raise ValueError
        vals = [int(p) if p.strip() else None for p in parts]
    except ValueError:
        raise UserError(f"--frames {spec!r}: expected A:B or A:B:S (integers, end exclusive)") from None
    if len(vals) == 3 and vals[2] is not None and vals[2] <= 0:
        raise UserError(f"--frames {spec!r}: the step must be a positive integer")
    idx = list(range(n))[slice(*vals)]
    if not idx:
        raise UserError(f"--frames {spec!r}: selects no frame of the {n} in the dataset")
    return idx
