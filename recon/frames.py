"""The frames a recon command works on: the ``--frames A:B[:S]`` selection (one parser for its syntax and its
range) and :func:`read_frames`, which reads the selected frames of a dataset into arrays through
:func:`simgi.dataset.open`, the one reader of the format.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import numpy as np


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


@dataclass
class DatasetFrames:
    """Selected frames of a dataset as arrays (what the stitcher and the feature benchmark take)."""

    images: list
    """(h, w, 3) uint8 frames, B, G, R: the sensor codes scaled to 8 bits."""
    depths: list
    """(h, w) float64 z-depth (mm, 0 = no surface) per frame; empty without ground truth or when not read."""
    poses: np.ndarray | None
    """(n, 4, 4) float64 ``T_wc`` (mm), or None without ground truth (imported frames)."""
    K: np.ndarray
    """(3, 3) float64 intrinsics of the raw frames (px)."""
    dist: np.ndarray
    """(5,) float64 Brown-Conrady distortion of the raw frames."""
    frames: list[int]
    """Dataset frame numbers of the selected frames."""
    name: str = ""
    """The dataset folder's name."""
    gamma: float = 2.2
    """Sensor response exponent (camera.json)."""

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the frames (px)."""
        return self.images[0].shape[1], self.images[0].shape[0]


def codes_to_bgr8(codes: np.ndarray, bit_depth: int) -> np.ndarray:
    """Sensor codes (R, G, B) to an 8-bit B, G, R image, ``round(code * 255 / (2**bit_depth - 1))``.

    Parameters
    ----------
    codes : (h, w, 3) uint16
        Sensor codes, R, G, B (``Frame.rgb_codes``).
    bit_depth : int
        Sensor bit depth.

    Returns
    -------
    (h, w, 3) uint8, B, G, R (OpenCV's order).
    """
    im = np.round(codes.astype(np.float64) * 255 / (2 ** bit_depth - 1)).astype(np.uint8)
    return np.ascontiguousarray(im[..., ::-1])


def read_frames(dataset, spec: str | None = None, with_depth: bool = True) -> DatasetFrames:
    """Read the frames ``spec`` selects from a dataset (format v1) into arrays.

    Parameters
    ----------
    dataset : str, Path or simgi.dataset.Dataset
        The dataset folder, or a dataset already opened (:func:`simgi.dataset.open`).
    spec : str or None
        ``A:B[:S]`` or ``N`` (:func:`parse_frame_range`); None: every frame.
    with_depth : bool
        Also decode the depth images (ground truth only).

    Returns
    -------
    DatasetFrames

    Raises
    ------
    ValueError
        Not a valid dataset (:class:`simgi.errors.DatasetError`) or a bad frame selection.
    """
    import simgi.dataset

    ds = dataset if hasattr(dataset, "manifest") else simgi.dataset.open(dataset, verify_checksums=False)
    idx = parse_frame_range(spec, len(ds))
    gt = ds.ground_truth  # imported frames: no poses or depth (nothing to score against)
    images, depths, poses = [], [], []
    for k in idx:
        f = ds[k]
        images.append(codes_to_bgr8(f.rgb_codes, ds.bit_depth))
        if gt:
            poses.append(f.pose)
            if with_depth:
                depths.append(np.asarray(f.depth, np.float64))
    return DatasetFrames(images, depths, np.array(poses) if gt else None, np.asarray(ds.K, np.float64),
                         np.asarray(ds.dist, np.float64), [ds.indices[k] for k in idx], ds.root.name,
                         float(ds.camera.gamma))
