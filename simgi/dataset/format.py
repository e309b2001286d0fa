"""Dataset format v1: encoders and decoders of every file kind, and the manifest schema.

Everything here is a pure function over arrays or bytes (no file system access), so the writer, the reader,
``simgi verify`` and the exporters share one definition of each encoding (DESIGN.md, "Dataset format v1"):

==============  ======================  =========================================================
file            PNG dtype / channels    value
==============  ======================  =========================================================
rgb/, clean/    uint16, RGB             ``png = code << (16 - bit_depth)`` (10-bit codes: ``<< 6``)
depth/          uint16, grey            ``png = round(z_mm / depth_scale_mm)``, 0 = no surface
normal/         uint16, RGB             ``n = png / 32767.5 - 1`` per channel, x, y, z in R, G, B;
                                        0 in all three = no surface
specular/       uint8, grey             255 = specular highlight, 0 = not
albedo/         uint16, RGB (optional)  linear albedo ``= png / 65535``
vignetting.png  uint16, grey            ``V = png / 65535``
mesh/*.ply      binary PLY              float64 vertices (mm, world frame), int32 triangles
==============  ======================  =========================================================

OpenCV reads and writes colour PNGs as B, G, R: the encoders here take R, G, B arrays and flip them, and the
decoders return R, G, B.

PNG encoding is deterministic (OpenCV's libpng with a fixed compression level and no time chunk), so the
same arrays always give the same bytes: ``simgi render --resume`` after an interruption reproduces an
uninterrupted run byte for byte.
"""

from __future__ import annotations

import hashlib
import math
import re
import struct

import cv2
import numpy as np

from simgi.errors import DatasetError
from simgi.io import relative_path_problem

#: Version of this format; readers refuse other versions.
FORMAT_VERSION = 1
#: Depth PNG unit (mm per count): ``z_mm = png * DEPTH_SCALE_MM``.
DEPTH_SCALE_MM = 0.01
#: Largest depth a uint16 depth PNG can hold (mm).
DEPTH_MAX_MM = 65535 * DEPTH_SCALE_MM
#: Normal PNG scale: ``n = png / NORMAL_SCALE - 1``.
NORMAL_SCALE = 32767.5
#: zlib level of every PNG, used with the PNG ``Sub`` row filter (both fixed: part of the byte-for-byte
#: reproducibility); chosen for encoding speed at about the same file size: docs/notes.md#png-encoding
PNG_COMPRESSION = 1
#: Frame file kinds in the order they are written, with their folder names.
FRAME_KINDS = ("rgb", "clean", "depth", "normal", "specular", "albedo")

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


# ---- PNG container ------------------------------------------------------------------------------------------
def png_bytes(img: np.ndarray) -> bytes:
    """Encode an array as PNG bytes, deterministically.

    Parameters
    ----------
    img : (h, w) or (h, w, 3) uint8 or uint16; colour arrays in OpenCV's B, G, R order.

    Returns
    -------
    bytes of the PNG file.
    """
    img = np.ascontiguousarray(img)
    if img.dtype not in (np.uint8, np.uint16):
        raise ValueError(f"PNG arrays must be uint8 or uint16, got {img.dtype}")
    ok, buf = cv2.imencode(".png", img, [cv2.IMWRITE_PNG_COMPRESSION, PNG_COMPRESSION,
                                         cv2.IMWRITE_PNG_FILTER, cv2.IMWRITE_PNG_FILTER_SUB])
    if not ok:  # pragma: no cover - OpenCV fails only on unsupported shapes
        raise ValueError(f"OpenCV could not encode an array of shape {img.shape} as PNG")
    return bytes(buf)


def png_decode(data: bytes, name: str = "<png>") -> np.ndarray:
    """Decode PNG bytes unchanged (bit depth and channels kept; colour comes back B, G, R).

    Raises
    ------
    DatasetError
        ``data`` is not a readable PNG; the message names ``name``.
    """
    if not data.startswith(_PNG_SIGNATURE):
        raise DatasetError(f"{name}: not a PNG file")
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{name}: corrupt PNG (OpenCV cannot decode it)")
    return img


def png_header(data: bytes) -> tuple[int, int, int, int] | None:
    """Width, height, bit depth and colour type from a PNG's IHDR chunk, without decoding pixels.

    Colour type 0 = grey, 2 = RGB, 4 = grey + alpha, 6 = RGBA. ``None`` when ``data`` is not a PNG.
    """
    if len(data) < 33 or not data.startswith(_PNG_SIGNATURE) or data[12:16] != b"IHDR":
        return None
    w, h, depth, ctype = struct.unpack(">IIBB", data[16:26])
    return w, h, depth, ctype


def sha256(data: bytes) -> str:
    """Hex sha256 of ``data`` (the checksum recorded in the manifest)."""
    return hashlib.sha256(data).hexdigest()


# ---- per-kind encodings -------------------------------------------------------------------------------------
def encode_rgb(codes: np.ndarray, bit_depth: int = 10) -> np.ndarray:
    """Sensor codes to the PNG array (B, G, R order for OpenCV).

    Parameters
    ----------
    codes : (h, w, 3) integer, sensor codes in ``[0, 2**bit_depth - 1]``, R, G, B.
    bit_depth : sensor bit depth (10 for every preset).

    Returns
    -------
    (h, w, 3) uint16, ``code << (16 - bit_depth)``, B, G, R.
    """
    c = np.asarray(codes)
    if c.ndim != 3 or c.shape[2] != 3:
        raise ValueError(f"rgb codes must be (h, w, 3), got {c.shape}")
    if c.size and (c.min() < 0 or c.max() > 2 ** bit_depth - 1):
        raise ValueError(f"rgb codes outside [0, {2 ** bit_depth - 1}] for bit depth {bit_depth}")
    return (c.astype(np.uint16) << (16 - bit_depth))[..., ::-1]


def decode_rgb(png: np.ndarray, bit_depth: int = 10) -> np.ndarray:
    """Inverse of :func:`encode_rgb`: (h, w, 3) uint16 B, G, R PNG -> (h, w, 3) uint16 codes, R, G, B."""
    return np.ascontiguousarray(png[..., ::-1] >> (16 - bit_depth))


def encode_depth(depth_mm: np.ndarray) -> np.ndarray:
    """z-depth to the depth PNG array.

    Parameters
    ----------
    depth_mm : (h, w) float, mm, z along the optical axis; 0, negative or nan = no surface.

    Returns
    -------
    (h, w) uint16, ``round(z / DEPTH_SCALE_MM)``; surfaces nearer than half a count are stored as 1 so that
    0 keeps meaning "no surface".

    Raises
    ------
    ValueError
        A depth beyond :data:`DEPTH_MAX_MM` (it cannot be stored; never silently clipped).
    """
    d = np.asarray(depth_mm, np.float64)
    valid = np.isfinite(d) & (d > 0)
    if valid.any() and d[valid].max() > DEPTH_MAX_MM:
        raise ValueError(f"depth {d[valid].max():.2f} mm exceeds the format's limit of {DEPTH_MAX_MM:.2f} mm")
    out = np.zeros(d.shape, np.uint16)
    out[valid] = np.maximum(np.rint(d[valid] / DEPTH_SCALE_MM), 1).astype(np.uint16)
    return out


def decode_depth(png: np.ndarray) -> np.ndarray:
    """Depth PNG (uint16) -> (h, w) float32 z-depth in mm, 0 = no surface."""
    return (png.astype(np.float64) * DEPTH_SCALE_MM).astype(np.float32)


def encode_normals(normals: np.ndarray) -> np.ndarray:
    """Camera-frame normals to the normal PNG array.

    Parameters
    ----------
    normals : (h, w, 3) float, unit vectors in the OpenCV camera frame, x, y, z; all-zero = no surface.

    Returns
    -------
    (h, w, 3) uint16 in B, G, R order (so the file holds x, y, z in R, G, B), ``round((n + 1) * 32767.5)``,
    0 in all three channels where there is no surface.
    """
    n = np.asarray(normals, np.float64)
    if n.ndim != 3 or n.shape[2] != 3:
        raise ValueError(f"normals must be (h, w, 3), got {n.shape}")
    valid = np.any(n != 0, axis=2) & np.all(np.isfinite(n), axis=2)
    v = np.clip(np.rint((np.clip(n, -1.0, 1.0) + 1.0) * NORMAL_SCALE), 0, 65535).astype(np.uint16)
    v[~valid] = 0
    return v[..., ::-1]


def decode_normals(png: np.ndarray) -> np.ndarray:
    """Normal PNG (B, G, R uint16) -> (h, w, 3) float32 unit normals x, y, z; 0 where there is no surface.

    The decoded vectors are renormalised (quantisation leaves them within 3e-5 of unit length).
    """
    v = png[..., ::-1].astype(np.float64)
    valid = np.any(v != 0, axis=2)
    n = v / NORMAL_SCALE - 1.0
    norm = np.linalg.norm(n, axis=2, keepdims=True)
    n = np.where(valid[..., None] & (norm > 0), n / np.where(norm > 0, norm, 1.0), 0.0)
    return n.astype(np.float32)


def encode_mask(mask: np.ndarray) -> np.ndarray:
    """(h, w) bool -> (h, w) uint8, 255 where true, 0 elsewhere."""
    return np.where(np.asarray(mask, bool), 255, 0).astype(np.uint8)


def decode_mask(png: np.ndarray) -> np.ndarray:
    """(h, w) uint8 0/255 mask -> (h, w) bool."""
    return png > 127


def encode_unit(x: np.ndarray) -> np.ndarray:
    """Values in [0, 1] (vignetting field, linear albedo) -> uint16 ``round(x * 65535)``.

    Colour arrays (h, w, 3) are taken as R, G, B and returned B, G, R.
    """
    v = np.clip(np.rint(np.asarray(x, np.float64) * 65535.0), 0, 65535).astype(np.uint16)
    return v[..., ::-1] if v.ndim == 3 else v


def decode_unit(png: np.ndarray) -> np.ndarray:
    """Inverse of :func:`encode_unit`: uint16 -> float32 in [0, 1] (colour back to R, G, B)."""
    x = png.astype(np.float32) / np.float32(65535.0)
    return np.ascontiguousarray(x[..., ::-1]) if x.ndim == 3 else x


#: Expected (PNG bit depth, PNG colour type) of every image kind; colour type 0 = grey, 2 = RGB.
PNG_LAYOUT = {"rgb": (16, 2), "clean": (16, 2), "depth": (16, 0), "normal": (16, 2), "specular": (8, 0),
              "albedo": (16, 2), "vignetting": (16, 0)}


# ---- meshes -------------------------------------------------------------------------------------------------
def ply_bytes(vertices: np.ndarray, faces: np.ndarray) -> bytes:
    """A triangle mesh as deterministic binary little-endian PLY.

    Parameters
    ----------
    vertices : (n, 3) float, mm, world frame (stored as float64: no precision lost).
    faces : (m, 3) int, vertex indices.
    """
    v = np.ascontiguousarray(np.asarray(vertices, "<f8").reshape(-1, 3))
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    header = ("ply\nformat binary_little_endian 1.0\ncomment simgi dataset format v1, mm, world frame\n"
              f"element vertex {len(v)}\nproperty double x\nproperty double y\nproperty double z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n").encode()
    rec = np.empty(len(f), np.dtype([("n", "u1"), ("i", "<i4", (3,))]))
    rec["n"] = 3
    rec["i"] = f
    return header + v.tobytes() + rec.tobytes()


def ply_problem(data: bytes) -> str | None:
    """Why ``data`` is not a complete mesh in this format's PLY layout (:func:`ply_bytes`), or ``None``.

    Checks the whole file, not only its header: the exact header layout, a byte length of exactly header +
    vertices + faces (a truncated or padded file fails), triangles only, finite vertices and vertex indices
    in range.

    Parameters
    ----------
    data : bytes
        The file's bytes.
    """
    end = data.find(b"end_header\n")
    if not data.startswith(b"ply\n") or end < 0:
        return "not a PLY file (no 'ply' ... 'end_header' header)"
    head = data[:end].decode("ascii", "replace")
    mv = re.search(r"^element vertex (\d+)$", head, re.M)
    mf = re.search(r"^element face (\d+)$", head, re.M)
    if ("format binary_little_endian 1.0" not in head or mv is None or mf is None
            or "property list uchar int vertex_indices" not in head):
        return "PLY header is not the dataset's layout (binary little-endian, double x y z, uchar/int faces)"
    nv, nf = int(mv.group(1)), int(mf.group(1))
    body = len(data) - (end + len("end_header\n"))
    want = nv * 24 + nf * 13
    if body != want:
        return f"PLY body is {body} bytes, its header ({nv} vertices, {nf} faces) needs {want} (truncated or padded)"
    off = end + len("end_header\n")
    v = np.frombuffer(data, "<f8", nv * 3, off)
    rec = np.frombuffer(data, np.dtype([("n", "u1"), ("i", "<i4", (3,))]), nf, off + nv * 24)
    if not np.all(np.isfinite(v)):
        return "PLY has non-finite vertex coordinates"
    if nf and (np.any(rec["n"] != 3) or rec["i"].min() < 0 or rec["i"].max() >= nv):
        return "PLY has a face that is not a triangle of existing vertices"
    return None


def ply_decode(data: bytes, name: str = "<ply>"):
    """PLY bytes -> ``trimesh.Trimesh`` (vertices as stored, no merging or reordering)."""
    import io

    import trimesh

    try:
        return trimesh.load(io.BytesIO(data), file_type="ply", process=False)
    except Exception as e:  # trimesh raises many types on malformed input
        raise DatasetError(f"{name}: unreadable PLY mesh ({type(e).__name__}: {e})") from None


# ---- poses --------------------------------------------------------------------------------------------------
#: First line of poses.txt (a TUM comment; readers skip it).
POSES_HEADER = "# t tx ty tz qx qy qz qw  (T_wc, mm, OpenCV camera axes)\n"


def poses_text(times: np.ndarray, poses: np.ndarray) -> str:
    """poses.txt: :data:`POSES_HEADER` then TUM lines (:func:`simgi.poses.poses_to_tum`, exact floats).

    Parameters
    ----------
    times : (n,) float, s.
    poses : (n, 4, 4) float, ``T_wc``, mm.
    """
    from simgi.poses import poses_to_tum

    return POSES_HEADER + poses_to_tum(times, np.asarray(poses, np.float64).reshape(-1, 4, 4))


# ---- manifest -----------------------------------------------------------------------------------------------
def frame_path(kind: str, index: int, ext: str = "png") -> str:
    """Relative path of frame ``index``'s file of ``kind`` (``rgb/000012.png``; meshes ``mesh/000012.ply``)."""
    return f"{kind}/{index:06d}.{ext}"


#: Files of a dataset outside the frame folders (besides ``manifest.json``).
STATIC_FILES = ("camera.json", "poses.txt", "vignetting.png", "mesh/rest.ply")
_FRAME_FILE = re.compile(r"^(?:(rgb|clean|depth|normal|specular|albedo)/\d{6}\.png|mesh/\d{6}\.ply)$")
_TEMP_FILE = re.compile(r"^\.(?P<name>.+)\.[A-Za-z0-9_]+\.tmp$")


def is_format_path(rel: str) -> bool:
    """Whether ``rel`` (relative POSIX path) is a file that dataset format v1 names.

    Parameters
    ----------
    rel : str
        e.g. ``manifest.json``, ``rgb/000003.png``, ``mesh/rest.ply``; also the writer's own temp files
        (``rgb/.000003.png.k2j3h.tmp``) of such a file.
    """
    if rel == "manifest.json" or rel in STATIC_FILES or _FRAME_FILE.match(rel):
        return True
    head, _, name = rel.rpartition("/")
    m = _TEMP_FILE.match(name)
    return bool(m) and is_format_path(f"{head}/{m['name']}" if head else m["name"])


def encodings(bit_depth: int, albedo: bool) -> dict:
    """The ``encodings`` section of the manifest: how to turn every file back into physical values."""
    shift = 16 - bit_depth
    rgb = {"png_dtype": "uint16", "channels": "RGB", "bit_depth": bit_depth, "shift": shift,
           "formula": f"code = png >> {shift}; value = code / {2 ** bit_depth - 1}"}
    return {
        "rgb": dict(rgb, meaning="sensor output: distorted, vignetted, specular, noisy, quantised"),
        "clean": dict(rgb, meaning="same view without vignetting and noise (diagnostic)"),
        "depth": {"png_dtype": "uint16", "channels": "grey", "formula": "z_mm = png * depth_scale_mm",
                  "none": 0, "meaning": "z-depth along the optical axis (not ray length), mm"},
        "normal": {"png_dtype": "uint16", "channels": "RGB = x, y, z", "formula": "n = png / 32767.5 - 1",
                   "none": [0, 0, 0], "meaning": "unit normals in the OpenCV camera frame, facing the camera"},
        "specular": {"png_dtype": "uint8", "channels": "grey", "formula": "mask = png == 255",
                     "meaning": "ground-truth specular-highlight mask"},
        "albedo": {"present": bool(albedo), "png_dtype": "uint16", "channels": "RGB",
                   "formula": "albedo = png / 65535", "meaning": "linear diffuse albedo"},
        "vignetting": {"png_dtype": "uint16", "channels": "grey", "formula": "V = png / 65535"},
        "mesh": {"format": "PLY binary_little_endian, float64 vertices, int32 triangles",
                 "frame": "world", "units": "mm",
                 "meaning": "mesh/rest.ply undeformed; mesh/NNNNNN.ply per frame only with peristalsis"},
        "poses": {"format": "TUM: t tx ty tz qx qy qz qw", "meaning": "camera-to-world T_wc, mm, s"},
    }


#: Top-level manifest keys a reader needs, with their JSON types.
MANIFEST_KEYS = {"format_version": int, "generator": dict, "config": dict, "config_hash": str, "seed": int,
                 "variant": str, "quality": str, "n_frames": int, "depth_scale_mm": float, "frames": list,
                 "files": dict, "frame_kinds": list, "peristalsis": bool, "complete": bool, "encodings": dict}


def validate_manifest(m: object, name: str = "manifest.json") -> list[str]:
    """Problems with a parsed manifest's structure (empty list when it is a valid v1 manifest).

    Checks the format version first (a newer or older format gets exactly one problem, naming both versions),
    then the presence and JSON type of every required key and the frame list's shape.
    """
    if not isinstance(m, dict):
        return [f"{name}: expected a JSON object, got {type(m).__name__}"]
    v = m.get("format_version")
    if v != FORMAT_VERSION:
        return [f"{name}: format_version is {v!r}; this simgi reads format_version {FORMAT_VERSION}"]
    problems = []
    for key, tp in MANIFEST_KEYS.items():
        if key not in m:
            problems.append(f"{name}: missing key '{key}'")
        elif tp is float and isinstance(m[key], (int, float)) and not isinstance(m[key], bool):
            continue
        elif not isinstance(m[key], tp) or (tp is int and isinstance(m[key], bool)):
            problems.append(f"{name}: key '{key}' = {m[key]!r}: expected {tp.__name__}")
    if problems:
        return problems
    if m["depth_scale_mm"] != DEPTH_SCALE_MM:
        problems.append(f"{name}: depth_scale_mm = {m['depth_scale_mm']!r}, format v1 uses {DEPTH_SCALE_MM}")
    if len(m["frames"]) != m["n_frames"]:
        problems.append(f"{name}: {len(m['frames'])} entries in 'frames' but n_frames = {m['n_frames']}")
    if m["n_frames"] < 0:
        problems.append(f"{name}: n_frames = {m['n_frames']}: expected a count >= 0")
    unknown = [k for k in m["frame_kinds"] if k not in (*FRAME_KINDS, "mesh")]
    if unknown:
        problems.append(f"{name}: frame_kinds has unknown kinds {unknown!r}"[:300])
    for rel, digest in m["files"].items():
        bad = relative_path_problem(rel)
        if bad:
            problems.append(f"{name}: files: {rel!r}: {bad}"[:300])
        elif not (isinstance(digest, str) and re.fullmatch(r"[0-9a-f]{64}", digest)):
            problems.append(f"{name}: files: {rel}: checksum is not a sha256 hex digest")
    renderer = m.get("renderer")
    auto_exposure = isinstance(renderer, dict) and "exposure" in renderer
    for k, fr in enumerate(m["frames"]):
        t = fr.get("time_s") if isinstance(fr, dict) else None
        if not (isinstance(fr, dict) and fr.get("index") == k and isinstance(t, (int, float))
                and not isinstance(t, bool) and abs(t) < 1e300 and math.isfinite(t)
                and fr.get("status") in ("done", "pending") and isinstance(fr.get("files"), list)):
            problems.append(f"{name}: frames[{k}] malformed (expected index {k}, a finite time_s, status "
                            f"done|pending, files): {fr!r}"[:300])
            continue
        if auto_exposure and fr["status"] == "done" and "exposure" not in fr:
            problems.append(f"{name}: frames[{k}] has no exposure, but the render used auto-exposure "
                            "(renderer.exposure)")
        if "exposure" in fr:
            e = fr["exposure"]
            if not (isinstance(e, (int, float)) and not isinstance(e, bool) and math.isfinite(e) and 0 < e < 1e300):
                problems.append(f"{name}: frames[{k}].exposure = {e!r}: expected a finite exposure > 0"[:300])
        for rel in fr["files"]:
            bad = relative_path_problem(rel)
            if bad:
                problems.append(f"{name}: frames[{k}] lists {rel!r}: {bad}"[:300])
    return problems
