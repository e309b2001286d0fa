"""Exporters of a dataset to other tools' conventions: TUM RGB-D, COLMAP (text model), nerfstudio.

Images are not copied: the exported files refer to the dataset's own PNGs by paths relative to the export
folder (TUM, nerfstudio) or to the dataset folder (COLMAP's ``--image_path``). Units stay millimetres,
except in the TUM benchmark encoding (below), which writes its own metre-scaled images.

Conventions handled here (each tested by a round trip to 1e-9):

* TUM RGB-D: ``rgb.txt`` / ``depth.txt`` (``timestamp filename``), ``associations.txt``
  (``t rgb t depth``), ``groundtruth.txt`` (camera-to-world, ``qx qy qz qw``). Two encodings:

  - default (``benchmark=False``): the dataset's own units and files: ``groundtruth.txt`` = ``poses.txt`` in
    **mm**, the lists point at the dataset's 16-bit PNGs (rgb: 10-bit codes << 6; depth: 1 count = 0.01 mm,
    i.e. a depth factor of 100000 per metre where TUM's tools expect 5000);
  - ``benchmark=True`` (``simgi export --to tum --tum-benchmark``): the TUM RGB-D benchmark's own units and
    encodings, for its tools (``evaluate_ate.py``, ``associate.py``) and the methods tuned on it:
    ``groundtruth.txt`` in **metres**, ``rgb/NNNNNN.png`` 8-bit RGB (``round(code * 255 / (2**bit_depth -
    1))``) and ``depth/NNNNNN.png`` 16-bit with **5000 counts per metre** (1 count = 0.2 mm, 0 = no
    surface), written into the export folder.
* COLMAP: ``cameras.txt`` with the ``OPENCV`` model ``fx fy cx cy k1 k2 p1 p2`` (``FULL_OPENCV`` with
  ``k3`` when k3 != 0), ``images.txt`` with the world-to-camera rotation ``qw qx qy qz`` and translation
  ``tvec`` (``X_cam = R X_world + t``), an empty ``points3D.txt``. COLMAP puts the centre of the top-left
  pixel at (0.5, 0.5), OpenCV (and this dataset) at (0, 0): ``cx_colmap = cx + 0.5``, likewise ``cy``.
* nerfstudio ``transforms.json``: camera-to-world matrices with OpenGL/Blender camera axes (x right, y up,
  z backwards, i.e. the OpenCV camera's y and z flipped: ``T_gl = T_wc @ diag(1, -1, -1, 1)``), intrinsics
  ``fl_x fl_y cx cy w h k1 k2 k3 p1 p2`` with ``camera_model = "OPENCV"`` and the same +0.5 pixel-centre
  shift as COLMAP (nerfstudio casts rays through ``pixel index + 0.5``); ``depth_file_path`` per frame
  (depth counts of 0.01 mm: nerfstudio's ``depth_unit_scale_factor`` is 1e-5 for metres, 0.01 for mm).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from simgi.dataset import format as fmt
from simgi.dataset.reader import Dataset, open_dataset
from simgi.io import atomic_write_bytes, atomic_write_text, make_output_dir
from simgi.poses import matrix_to_quaternion, poses_to_tum

FORMATS = ("tum", "colmap", "nerfstudio")
#: OpenCV camera axes -> OpenGL/Blender camera axes (flip y and z).
CV_TO_GL = np.diag([1.0, -1.0, -1.0, 1.0])
#: COLMAP and nerfstudio put the top-left pixel's centre at (0.5, 0.5); OpenCV at (0, 0).
PIXEL_CENTRE_SHIFT = 0.5


def _num(x: float) -> str:
    return repr(float(x))


def _rel(ds: Dataset, out: Path, rel: str) -> str:
    """Path of the dataset file ``rel`` relative to the export folder ``out`` (posix separators)."""
    return Path(os.path.relpath((ds.root / rel).resolve(), out.resolve())).as_posix()


#: The TUM RGB-D benchmark's depth PNG scale: counts per metre (``depth_m = png / 5000``).
TUM_DEPTH_FACTOR_PER_M = 5000.0


def tum_depth_png(depth_mm: np.ndarray) -> np.ndarray:
    """z-depth in mm -> the TUM benchmark's depth PNG array (uint16, 5000 counts per metre, 0 = no surface).

    Parameters
    ----------
    depth_mm : (h, w) float, mm; 0 or less = no surface.

    Returns
    -------
    (h, w) uint16; a surface nearer than half a count is stored as 1, so that 0 keeps meaning "no surface".
    """
    d = np.asarray(depth_mm, np.float64)
    valid = np.isfinite(d) & (d > 0)
    counts = d[valid] * (TUM_DEPTH_FACTOR_PER_M / 1000.0)
    if counts.size and counts.max() > 65535:
        raise ValueError(f"depth {d[valid].max():.1f} mm exceeds what the TUM encoding can store "
                        f"({65535 / TUM_DEPTH_FACTOR_PER_M:.3f} m)")
    out = np.zeros(d.shape, np.uint16)
    out[valid] = np.maximum(np.rint(counts), 1).astype(np.uint16)
    return out


def export_tum(ds: Dataset, out: Path, benchmark: bool = False) -> list[Path]:
    """TUM RGB-D layout: rgb.txt, depth.txt, associations.txt, groundtruth.txt.

    Parameters
    ----------
    ds : Dataset
        The dataset to export.
    out : Path
        The export folder (exists).
    benchmark : bool
        ``False``: millimetres and the dataset's own PNGs, referenced in place (``poses.txt`` is copied as
        ``groundtruth.txt`` and ``poses.txt``). ``True``: the benchmark's units and encodings (module
        docstring): metres, 8-bit ``rgb/`` and 5000-per-metre ``depth/`` PNGs written into ``out``.

    Returns
    -------
    list of Path, the files written.
    """
    written = []
    if benchmark:
        rgb = ["# color images (8-bit RGB PNG)", "# timestamp filename"]
        depth = [f"# depth maps (16-bit PNG, {TUM_DEPTH_FACTOR_PER_M:g} counts per metre, 0 = no surface)",
                 "# timestamp filename"]
    else:
        rgb = ["# color images (16-bit PNG, code << 6)", "# timestamp filename"]
        depth = ["# depth maps (16-bit PNG, 1 count = 0.01 mm, 0 = no surface)", "# timestamp filename"]
    assoc, times, poses = [], [], []
    top = float(2 ** ds.bit_depth - 1)
    for f in ds:
        t = _num(f.time)
        if benchmark:
            r, d = fmt.frame_path("rgb", f.index), fmt.frame_path("depth", f.index)
            rgb8 = np.rint(f.rgb_codes.astype(np.float64) * (255.0 / top)).astype(np.uint8)
            atomic_write_bytes(out / r, fmt.png_bytes(rgb8[..., ::-1]))
            atomic_write_bytes(out / d, fmt.png_bytes(tum_depth_png(f.depth)))
            written += [out / r, out / d]
            times.append(f.time)
            poses.append(f.pose)
        else:
            r, d = _rel(ds, out, fmt.frame_path("rgb", f.index)), _rel(ds, out, fmt.frame_path("depth", f.index))
        rgb.append(f"{t} {r}")
        depth.append(f"{t} {d}")
        assoc.append(f"{t} {r} {t} {d}")
    files = {"rgb.txt": rgb, "depth.txt": depth, "associations.txt": assoc}
    for name, lines in files.items():
        atomic_write_text(out / name, "\n".join(lines) + "\n")
        written.append(out / name)
    if benchmark:
        P = np.array(poses, np.float64).reshape(-1, 4, 4)
        P[:, :3, 3] /= 1000.0
        atomic_write_text(out / "groundtruth.txt", "# ground truth trajectory (T_wc, metres, OpenCV camera axes)\n"
                          "# timestamp tx ty tz qx qy qz qw\n" + poses_to_tum(np.array(times), P))
        written.append(out / "groundtruth.txt")
    else:
        text = (ds.root / "poses.txt").read_text()
        for name in ("groundtruth.txt", "poses.txt"):
            atomic_write_text(out / name, text)
            written.append(out / name)
    return written


def colmap_camera_line(ds: Dataset, camera_id: int = 1) -> str:
    """The ``cameras.txt`` data line of the dataset's camera (OPENCV, or FULL_OPENCV when k3 != 0)."""
    K, (k1, k2, p1, p2, k3) = ds.K, ds.dist
    if abs(K[0, 1]) > 0:
        raise ValueError(f"{ds.root / 'camera.json'}: K has skew {K[0, 1]}; COLMAP's camera models have none")
    fx, fy = K[0, 0], K[1, 1]
    cx, cy = K[0, 2] + PIXEL_CENTRE_SHIFT, K[1, 2] + PIXEL_CENTRE_SHIFT
    if k3 == 0:
        model, params = "OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2]
    else:
        model, params = "FULL_OPENCV", [fx, fy, cx, cy, k1, k2, p1, p2, k3, 0.0, 0.0, 0.0]
    return f"{camera_id} {model} {ds.width} {ds.height} " + " ".join(_num(p) for p in params)


def export_colmap(ds: Dataset, out: Path) -> list[Path]:
    """COLMAP text model: cameras.txt, images.txt (world-to-camera), empty points3D.txt."""
    cams = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]",
            "# Number of cameras: 1", colmap_camera_line(ds)]
    imgs = ["# Image list with two lines of data per image:",
            "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
            "#   POINTS2D[] as (X, Y, POINT3D_ID)",
            f"# Number of images: {len(ds)}, mean observations per image: 0",
            f"# NAME is relative to the dataset folder {ds.root.resolve()} (colmap --image_path)"]
    for k, f in enumerate(ds, 1):
        T = f.pose
        R_cw = T[:3, :3].T
        t_cw = -R_cw @ T[:3, 3]
        qx, qy, qz, qw = matrix_to_quaternion(R_cw)
        vals = " ".join(_num(v) for v in (qw, qx, qy, qz, *t_cw))
        imgs += [f"{k} {vals} 1 {fmt.frame_path('rgb', f.index)}", ""]
    pts = ["# 3D point list with one line of data per point:",
           "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)",
           "# Number of points: 0, mean track length: 0"]
    written = []
    for name, lines in (("cameras.txt", cams), ("images.txt", imgs), ("points3D.txt", pts)):
        atomic_write_text(out / name, "\n".join(lines) + "\n")
        written.append(out / name)
    return written


def export_nerfstudio(ds: Dataset, out: Path) -> list[Path]:
    """nerfstudio transforms.json (camera-to-world, OpenGL camera axes, OPENCV distortion)."""
    K, (k1, k2, p1, p2, k3) = ds.K, ds.dist
    frames = []
    for f in ds:
        T = f.pose @ CV_TO_GL
        frames.append({"file_path": _rel(ds, out, fmt.frame_path("rgb", f.index)),
                       "depth_file_path": _rel(ds, out, fmt.frame_path("depth", f.index)),
                       "time_s": f.time, "transform_matrix": [[float(v) for v in row] for row in T]})
    meta = {"camera_model": "OPENCV", "fl_x": float(K[0, 0]), "fl_y": float(K[1, 1]),
            "cx": float(K[0, 2]) + PIXEL_CENTRE_SHIFT, "cy": float(K[1, 2]) + PIXEL_CENTRE_SHIFT,
            "w": ds.width, "h": ds.height, "k1": float(k1), "k2": float(k2), "k3": float(k3),
            "p1": float(p1), "p2": float(p2),
            "simgi": {"units": "mm", "depth_unit_mm": fmt.DEPTH_SCALE_MM,
                      "note": "poses in mm; depth PNG counts of 0.01 mm (depth_unit_scale_factor 1e-5 for m); "
                              "rgb PNGs hold 10-bit codes << 6",
                      "source": str(ds.root.resolve())},
            "frames": frames}
    atomic_write_text(out / "transforms.json", json.dumps(meta, indent=2) + "\n")
    return [out / "transforms.json"]


def default_out(root: str | Path, to: str) -> Path:
    """Default export folder: a sibling of the dataset, ``DIR_<format>`` (never inside the dataset)."""
    root = Path(root)
    return root.resolve().parent / f"{root.resolve().name}_{to}"


def export(root: str | Path, to: str, out: str | Path | None = None, *, verify_checksums: bool = True,
           tum_benchmark: bool = False) -> list[Path]:
    """Export the dataset in ``root`` to format ``to`` (``tum``, ``colmap`` or ``nerfstudio``).

    Parameters
    ----------
    root : dataset folder.
    to : target convention.
    out : export folder (created); default :func:`default_out`. Must not be inside the dataset (``simgi
        verify`` would report the exported files as extra files).
    verify_checksums : check the dataset's checksums before exporting.
    tum_benchmark : for ``to = "tum"``: the TUM benchmark's units and encodings (metres, depth factor 5000,
        8-bit RGB) instead of the dataset's (mm, its own PNGs); see :func:`export_tum`.

    Returns
    -------
    The files written.
    """
    if to not in FORMATS:
        raise ValueError(f"unknown export format '{to}': expected one of {', '.join(FORMATS)}")
    if tum_benchmark and to != "tum":
        raise ValueError(f"--tum-benchmark applies to --to tum only, not --to {to}")
    ds = open_dataset(root, verify_checksums=verify_checksums)
    out = Path(out) if out is not None else default_out(root, to)
    r, o = ds.root.resolve(), out.resolve()
    if o == r or r in o.parents:
        raise ValueError(f"{out}: the export folder must not be inside the dataset {ds.root}")
    make_output_dir(out, "export")
    if to == "tum":
        return export_tum(ds, out, benchmark=tum_benchmark)
    return {"colmap": export_colmap, "nerfstudio": export_nerfstudio}[to](ds, out)
