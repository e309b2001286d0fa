"""Random streams: every stochastic function takes ``rng`` and calls ``np.random.default_rng(rng)`` once.

A sequence derives independent, replayable streams from its scene seed with :func:`stream`, so that
frame ``i``'s noise does not depend on whether frames ``0..i-1`` were rendered in this process (resume,
parallel workers) and one part's draws never shift another's.
"""

from __future__ import annotations

import numpy as np

#: Stream identifiers; never renumber (that would change every dataset's bytes).
STREAMS = {"anatomy": 1, "trajectory": 2, "wave": 3, "texture": 4, "noise": 5, "calib": 6, "relief": 7}


def stream(seed: int, name: str, *index: int) -> np.random.Generator:
    """The generator for stream ``name`` of scene seed ``seed``, optionally per frame (``index``)."""
    return np.random.default_rng([int(seed), STREAMS[name], *map(int, index)])
