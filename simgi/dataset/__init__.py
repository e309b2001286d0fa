"""Dataset format v1 (DESIGN.md): writer, reader, verifier, exporters and viewers.

``simgi.dataset.open(DIR)`` returns a validated :class:`Dataset`; ``verify(DIR)`` lists a folder's problems;
:func:`render_dataset` writes one (``simgi render``). Encodings live in :mod:`simgi.dataset.format`.
"""

from simgi.dataset.reader import Dataset, Frame, open_dataset
from simgi.dataset.verify import verify
from simgi.dataset.writer import RenderSummary, render_dataset

open = open_dataset  # noqa: A001 - the documented entry point: simgi.dataset.open(DIR)

__all__ = ["Dataset", "Frame", "RenderSummary", "open", "open_dataset", "render_dataset", "verify"]
