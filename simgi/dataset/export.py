"""Exporters of a dataset to other tools' conventions: TUM RGB-D, COLMAP (text model), nerfstudio.

Images are not copied: the exported files refer to the dataset's own PNGs by paths relative to the export
folder (TUM, nerfstudio) or to the dataset folder (COLMAP's ``--image_path``). Units stay millimetres.

Conventions handled here (each tested by a round trip to 1e-9):

* TUM RGB-D: ``rgb.txt`` / ``depth.txt`` (``timestamp filename``), ``associations.txt``
  (``t rgb t depth``), ``groundtruth.txt`` = ``poses.txt`` (camera-to-world, ``qx qy qz qw``, mm).
  Depth PNGs are 1 count = 0.01 mm (TUM's own data uses 5000 counts per metre: use a depth factor of
  100000 per metre).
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
from simgi.errors import UserError
from simgi.io import atomic_write_text, make_output_dir
from simgi.poses import matrix_to_quaternion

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


def export_tum(ds: Dataset, out: Path) -> list[Path]:
    """TUM RGB-D layout: rgb.txt, depth.txt, associations.txt, groundtruth.txt (= poses.txt)."""
    rgb = ["# color images (16-bit PNG, code << 6)", "# timestamp filename"]
    depth = ["# depth maps (16-bit PNG, 1 count = 0.01 mm, 0 = no surface)", "# timestamp filename"]
    assoc = []
    for f in ds:
        t = _num(f.time)
        r, d = _rel(ds, out, fmt.frame_path("rgb", f.index)), _rel(ds, out, fmt.frame_path("depth", f.index))
        rgb.append(f"{t} {r}")
        depth.append(f"{t} {d}")
        assoc.append(f"{t} {r} {t} {d}")
    poses = (ds.root / "poses.txt").read_text()
    files = {"rgb.txt": rgb, "depth.txt": depth, "associations.txt": assoc}
    written = []
    for name, lines in files.items():
        atomic_write_text(out / name, "\n".join(lines) + "\n")
        written.append(out / name)
    for name in ("groundtruth.txt", "poses.txt"):
        atomic_write_text(out / name, poses)
        written.append(out / name)
    return written


def colmap_camera_line(ds: Dataset, camera_id: int = 1) -> str:
    """The ``cameras.txt`` data line of the dataset's camera (OPENCV, or FULL_OPENCV when k3 != 0)."""
    K, (k1, k2, p1, p2, k3) = ds.K, ds.dist
    if abs(K[0, 1]) > 0:
        raise UserError(f"{ds.root / 'camera.json'}: K has skew {K[0, 1]}; COLMAP's camera models have none")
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


def export(root: str | Path, to: str, out: str | Path | None = None, *, verify_checksums: bool = True
           ) -> list[Path]:
    """Export the dataset in ``root`` to format ``to`` (``tum``, ``colmap`` or ``nerfstudio``).

    Parameters
    ----------
    root : dataset folder.
    to : target convention.
    out : export folder (created); default :func:`default_out`. Must not be inside the dataset (``simgi
        verify`` would report the exported files as extra files).

    Returns
    -------
    The files written.
    """
    if to not in FORMATS:
        raise UserError(f"unknown export format '{to}': expected one of {', '.join(FORMATS)}")
    ds = open_dataset(root, verify_checksums=verify_checksums)
    out = Path(out) if out is not None else default_out(root, to)
    r, o = ds.root.resolve(), out.resolve()
    if o == r or r in o.parents:
        raise UserError(f"{out}: the export folder must not be inside the dataset {ds.root}")
    make_output_dir(out, "export")
    return {"tum": export_tum, "colmap": export_colmap, "nerfstudio": export_nerfstudio}[to](ds, out)
