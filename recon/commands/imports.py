"""``recon import IMAGES_OR_VIDEO --camera camera.json -o DATASET``: real frames as a dataset v1 without ground
truth, so that ``recon preprocess|run|stitch|features`` read them exactly like rendered ones.

Input: a folder of 8- or 16-bit PNG / JPEG frames (sorted by name) or a video file read with OpenCV. Each
frame becomes ``rgb/NNNNNN.png`` in the dataset's encoding (sensor codes of camera.json's bit depth shifted
to 16 bits). An 8-bit frame holds ``code = round(v / 255 * (2^b - 1))``; a 16-bit frame whose values all lie
on the ``2^(16 - b)`` grid holds codes shifted left (simgi's own encoding, MSB-aligned sensors) and is read
back exactly; any other 16-bit frame is rescaled like an 8-bit one. Frame times are ``index / fps`` (fps from
``--fps``, the video file or camera.json). ``vignetting.png`` is camera.json's calibrated field.
``manifest.json`` says ``"ground_truth": false`` and lists ``rgb`` as the only frame kind.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

NAME = "import"
HELP = "import real frames (an image folder or a video) with their camera.json as a dataset without ground truth"
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="folder of PNG/JPEG frames (sorted by name) or a video file")
    p.add_argument("--camera", required=True, help="camera.json (intrinsics, distortion, response, LEDs, vignetting)")
    p.add_argument("-o", "--out", required=True, help="dataset folder to write (must not exist, or be empty)")
    p.add_argument("--fps", type=float, default=None, help="frame rate (default: the video's, else camera.json's)")
    p.add_argument("--max-frames", type=int, default=None, help="import at most this many frames")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")


def to_codes(img: np.ndarray, bit_depth: int) -> np.ndarray:
    """Sensor codes of one decoded frame (module docstring).

    Parameters
    ----------
    img : (h, w) or (h, w, 3) uint8 or uint16 frame.
    bit_depth : int, the camera's bit depth (1..16).

    Returns
    -------
    (h, w, 3) uint16 codes in ``[0, 2^bit_depth - 1]``.
    """
    a = np.asarray(img)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    top = 2 ** bit_depth - 1
    if a.dtype == np.uint16:
        shift = 16 - bit_depth
        if shift == 0:
            return a.astype(np.uint16)
        if not np.any(a & np.uint16((1 << shift) - 1)):
            return (a >> shift).astype(np.uint16)
        return np.clip(np.rint(a.astype(np.float64) / 65535.0 * top), 0, top).astype(np.uint16)
    if a.dtype == np.uint8:
        return np.clip(np.rint(a.astype(np.float64) / 255.0 * top), 0, top).astype(np.uint16)
    raise ValueError(f"frame dtype {a.dtype}: expected 8- or 16-bit")


def _frames(source: Path, max_frames: int | None):
    """(name, RGB frame) pairs from an image folder or a video, and the video's fps (or None)."""
    import cv2

    from simgi.errors import UserError

    if source.is_dir():
        files = sorted(p for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())
        if not files:
            raise UserError(f"{source}: no PNG or JPEG frames in the folder")
        files = files[:max_frames] if max_frames else files

        def gen():
            for p in files:
                img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
                if img is None:
                    raise UserError(f"{p}: cannot decode the image")
                if img.ndim == 3 and img.shape[2] == 4:
                    img = img[..., :3]
                yield p.name, (img[..., ::-1] if img.ndim == 3 else img)

        return gen(), len(files), None
    if not source.is_file():
        raise UserError(f"{source}: no such folder or video file")
    cap = cv2.VideoCapture(str(source))
    if not cap.isOpened():
        raise UserError(f"{source}: OpenCV cannot open it as a video")
    n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) or None
    fps = float(cap.get(cv2.CAP_PROP_FPS)) or None
    if max_frames and n:
        n = min(n, max_frames)

    def gen():
        k = 0
        while max_frames is None or k < max_frames:
            ok, img = cap.read()
            if not ok:
                break
            yield f"frame {k}", img[..., ::-1]
            k += 1
        cap.release()

    return gen(), n, fps


def import_frames(source: str | Path, camera_json: str | Path, out: str | Path, fps: float | None = None,
                  max_frames: int | None = None, quiet: bool = True) -> int:
    """Write a dataset v1 without ground truth from real frames (module docstring); returns the frame count."""
    from tqdm import tqdm

    import simgi
    from simgi.camera import CameraModel
    from simgi.dataset import format as fmt
    from simgi.errors import UserError
    from simgi.io import atomic_write_bytes, atomic_write_text

    source, out = Path(source), Path(out)
    cam = CameraModel.load(camera_json)
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise UserError(f"{out}: exists and is not an empty folder; choose a new dataset folder")
    frames, n, video_fps = _frames(source, max_frames)
    fps = float(fps or video_fps or cam.fps)
    if not (np.isfinite(fps) and fps > 0):
        raise UserError(f"--fps {fps}: expected a positive frame rate")
    files: dict[str, str] = {}
    entries = []

    def put(rel: str, data: bytes) -> None:
        atomic_write_bytes(out / rel, data)
        files[rel] = fmt.sha256(data)

    k = 0
    for name, img in tqdm(frames, total=n, disable=quiet, desc="import"):
        h, w = img.shape[:2]
        if (w, h) != (cam.width, cam.height):
            raise UserError(f"{source}: {name} is {w}x{h} px, camera.json says {cam.width}x{cam.height}")
        try:
            codes = to_codes(img, cam.bit_depth)
        except ValueError as e:
            raise UserError(f"{source}: {name}: {e}") from None
        rel = fmt.frame_path("rgb", k)
        put(rel, fmt.png_bytes(fmt.encode_rgb(codes, cam.bit_depth)))
        entries.append({"index": k, "time_s": k / fps, "status": "done", "files": [rel]})
        k += 1
    if k == 0:
        raise UserError(f"{source}: no frame could be read")
    put("camera.json", (json.dumps(cam.to_json_dict(), indent=2) + "\n").encode())
    put("vignetting.png", fmt.png_bytes(fmt.encode_unit(cam.vignetting_field())))
    import hashlib

    digest = hashlib.sha256("".join(files[e["files"][0]] for e in entries).encode()).hexdigest()
    enc = fmt.encodings(cam.bit_depth, False)
    manifest = {
        "format": "simgi-dataset", "format_version": fmt.FORMAT_VERSION,
        "generator": {"name": "recon import", "version": getattr(simgi, "__version__", "unknown")},
        "name": source.stem, "ground_truth": False,
        "config": {"import": {"source": str(source), "camera": str(camera_json), "fps": fps}},
        "config_hash": digest, "seed": 0, "variant": "none", "quality": "real", "n_frames": k,
        "depth_scale_mm": fmt.DEPTH_SCALE_MM, "frames": entries, "files": files, "frame_kinds": ["rgb"],
        "peristalsis": False, "complete": True, "width": cam.width, "height": cam.height, "fps": fps,
        "camera": cam.name, "encodings": {"rgb": enc["rgb"], "vignetting": enc["vignetting"]},
        "lighting": "real", "renderer": None,
    }
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1) + "\n")
    return k


def run(args: argparse.Namespace) -> int:
    from simgi.errors import UserError

    if args.max_frames is not None and args.max_frames < 1:
        raise UserError(f"--max-frames {args.max_frames}: expected at least 1")
    from simgi.io import output_lock

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise UserError(f"{out}: exists and is not an empty folder; choose a new dataset folder")
    with output_lock(out, "dataset"):  # import_frames refuses a folder that holds anything
        n = import_frames(args.source, args.camera, out, args.fps, args.max_frames, args.quiet)
    if not args.quiet:
        print(f"imported {n} frames into {args.out} (no ground truth: recon evaluate has nothing to score)")
    return 0
