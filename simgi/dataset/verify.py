"""``simgi verify``: every check a dataset folder (format v1) must pass, each problem named with its file.

:func:`verify` returns the list of problems (empty = valid). Checks: the manifest parses and has format
version 1 and the v1 keys; camera.json parses and agrees with the manifest; every file listed in the manifest
exists and (``checksums``) matches its sha256; every frame is done and has all its files; no file on disk is
missing from the manifest; every PNG has the camera's size and its kind's bit depth and channels (read from
the PNG header); poses.txt parses, has one pose per frame, at the frame times, with unit quaternions; with
``decode``, the pixel values are checked too (rgb codes on the ``<< shift`` grid, specular only 0/255,
normals unit length, normals present exactly where depth is).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from simgi import tolerances as tol
from simgi.camera import CameraModel
from simgi.dataset import format as fmt
from simgi.errors import DatasetError
from simgi.io import path_problem
from simgi.poses import parse_tum

#: Tolerances (named in :mod:`simgi.tolerances`).
TIME_TOL_S = tol.DATASET_TIME_S
NORMAL_NORM_TOL = tol.DATASET_NORMAL_NORM
VIGNETTING_TOL = tol.DATASET_VIGNETTING

_STATIC = ("camera.json", "poses.txt", "vignetting.png", "mesh/rest.ply")
_LAYOUT_NAMES = {0: "grey", 2: "RGB", 4: "grey+alpha", 6: "RGBA", 3: "palette"}


def _kind_of(rel: str) -> str | None:
    if rel == "vignetting.png":
        return "vignetting"
    head = rel.split("/", 1)[0]
    return head if "/" in rel and head in fmt.PNG_LAYOUT else None


def _layout(depth: int, ctype: int) -> str:
    return f"{depth}-bit {_LAYOUT_NAMES.get(ctype, f'colour type {ctype}')}"


def verify(root: str | Path, *, checksums: bool = True, decode: bool = True,
           allow_incomplete: bool = False, allow_extra: bool = False) -> list[str]:
    """Check a dataset folder; return one message per problem (each names the file concerned).

    Parameters
    ----------
    root : the dataset folder.
    checksums : verify every file's sha256 (the slow part on large datasets).
    decode : decode the frame images and check pixel values (see the module docstring).
    allow_incomplete : do not report frames still ``pending`` (an interrupted render) nor their files.
    allow_extra : do not report files that the manifest does not list (the reader's choice: a user's notes or
        a contact sheet saved inside the folder must not make the data unreadable; ``simgi verify`` reports them).
    """
    root = Path(root)
    if not root.is_dir():
        return [f"{root}: dataset folder not found"]
    mpath = root / "manifest.json"
    escape = path_problem(root, "manifest.json")
    if escape and mpath.exists():
        return [f"manifest.json: {escape}"]
    try:
        m = json.loads(mpath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return [f"manifest.json: missing (is {root} a simgi dataset?)"]
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        return [f"manifest.json: not valid JSON ({e})"]
    except OSError as e:
        return [f"manifest.json: cannot read ({e.strerror or e})"]
    problems = fmt.validate_manifest(m, "manifest.json")
    if problems:
        return problems

    files: dict[str, str] = m["files"]
    kinds = list(m["frame_kinds"])
    # a dataset imported from real frames holds no ground truth: no poses, no mesh
    static = _STATIC if m.get("ground_truth", True) else ("camera.json", "vignetting.png")
    for rel in static:
        if rel not in files:
            problems.append(f"{rel}: missing from manifest.json 'files'")

    # camera
    cam = None
    escape = path_problem(root, "camera.json")
    try:
        if escape and (root / "camera.json").exists():
            raise DatasetError(f"camera.json: {escape}")
        cam = CameraModel.from_json_dict(json.loads((root / "camera.json").read_text(encoding="utf-8")),
                                         "camera.json")
    except FileNotFoundError:
        problems.append("camera.json: missing")
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        problems.append(f"camera.json: not valid JSON ({e})")
    except (DatasetError, ValueError) as e:
        problems.append(str(e))
    except OSError as e:
        problems.append(f"camera.json: cannot read ({e.strerror or e})")
    if cam is not None:
        for key in ("width", "height"):
            if m.get(key) is not None and m[key] != getattr(cam, key):
                problems.append(f"camera.json: {key} = {getattr(cam, key)} but manifest.json says {m[key]}")

    # frames and their files
    pending = set()
    for fr in m["frames"]:
        i = fr["index"]
        expected = [fmt.frame_path(k, i, "ply" if k == "mesh" else "png") for k in kinds]
        if fr["files"] != expected:
            problems.append(f"manifest.json: frame {i} lists files {fr['files']}, expected {expected}")
        if fr["status"] != "done":
            pending.add(i)
            continue
        for rel in expected:
            if rel not in files:
                problems.append(f"{rel}: frame {i} is done but its file has no checksum in manifest.json")

    if pending and not allow_incomplete:
        problems += _pending_messages(sorted(pending))
    pending_files = {fmt.frame_path(k, i, "ply" if k == "mesh" else "png") for i in pending for k in kinds}

    # files on disk vs manifest
    on_disk = set()
    for p in root.rglob("*"):
        rel = p.relative_to(root).as_posix()
        if p.is_symlink() and p.is_dir():  # rglob does not descend into it: say what it is
            problems.append(f"{rel}: a symlink to a folder ({path_problem(root, rel) or 'inside the dataset'}); "
                            "a dataset's folders must be real folders")
        elif p.is_file() or p.is_symlink():
            on_disk.add(rel)
    on_disk.discard("manifest.json")
    for rel in sorted(on_disk - set(files)):
        if allow_extra:
            continue
        if allow_incomplete and (rel in pending_files or Path(rel).name.endswith(".tmp")):
            continue
        problems.append(f"{rel}: extra file (not listed in manifest.json)")

    data = _GoodFiles(root)  # files that passed the checks so far; read again on use (bounded memory)
    for rel in sorted(files):
        p = root / rel
        escape = path_problem(root, rel)
        if escape:
            problems.append(f"{rel}: {escape}; not read")
            continue
        if not p.is_file():
            problems.append(f"{rel}: missing (listed in manifest.json)")
            continue
        try:
            b = p.read_bytes()
        except OSError as e:
            problems.append(f"{rel}: cannot read ({e.strerror or e})")
            continue
        if checksums and fmt.sha256(b) != files[rel]:
            problems.append(f"{rel}: sha256 mismatch (corrupt or modified since it was written)")
            continue
        kind = _kind_of(rel)
        if kind is not None:
            hdr = fmt.png_header(b)
            if hdr is None:
                problems.append(f"{rel}: not a PNG file")
                continue
            w, h, depth, ctype = hdr
            want = fmt.PNG_LAYOUT[kind]
            if (depth, ctype) != want:
                problems.append(f"{rel}: {_layout(depth, ctype)} PNG, {kind} must be {_layout(*want)}")
                continue
            if cam is not None and (w, h) != (cam.width, cam.height):
                problems.append(f"{rel}: size {w}x{h}, camera.json says {cam.width}x{cam.height}")
                continue  # its pixels are not compared with the other files of its frame
            if cam is None:
                continue  # no size to check against: the pixel checks need camera.json
        elif rel.endswith(".ply"):
            bad = fmt.ply_problem(b)
            if bad:
                problems.append(f"{rel}: {bad}")
                continue
        data.good.add(rel)

    # poses
    if "poses.txt" in data:
        poses_text = data["poses.txt"].decode("utf-8", "replace")
        try:
            times, _ = parse_tum(poses_text, "poses.txt")
        except (DatasetError, ValueError) as e:
            problems.append(str(e))
        else:
            if len(times) != m["n_frames"]:
                problems.append(f"poses.txt: {len(times)} poses for {m['n_frames']} frames")
            else:
                ft = np.array([fr["time_s"] for fr in m["frames"]], np.float64)
                bad = np.flatnonzero(np.abs(times - ft) > TIME_TOL_S)
                if bad.size:
                    problems.append(f"poses.txt: time of frame {bad[0]} is {times[bad[0]]!r} s, manifest.json "
                                    f"says {ft[bad[0]]!r} s ({bad.size} frames differ)")
            for k, line in enumerate(poses_text.splitlines(), 1):
                vals = line.split()
                if line.startswith("#") or len(vals) != 8:
                    continue
                if abs(np.linalg.norm(np.array(vals[4:], float)) - 1) > 1e-9:
                    problems.append(f"poses.txt: line {k}: quaternion is not unit length")
                    break

    if decode and cam is not None:
        problems += _check_pixels(data, m, cam)
        problems += _check_static(data, m, cam)
    return problems


def _ply_counts(b: bytes) -> tuple[int, int] | None:
    """(vertices, faces) from a PLY header, or None when it has no proper header."""
    end = b.find(b"end_header\n")
    if end < 0:
        return None
    counts = {}
    for line in b[:end].decode("ascii", "replace").splitlines():
        parts = line.split()
        if len(parts) == 3 and parts[0] == "element" and parts[2].isdigit():
            counts[parts[1]] = int(parts[2])
    return counts.get("vertex", 0), counts.get("face", 0)


def _check_static(data: _GoodFiles, m: dict, cam: CameraModel) -> list[str]:
    """vignetting.png against camera.json's model; per-frame meshes against the rest mesh's topology."""
    problems = []
    if "vignetting.png" in data:
        try:
            v = fmt.decode_unit(fmt.png_decode(data["vignetting.png"], "vignetting.png")).astype(np.float64)
        except (DatasetError, ValueError) as e:
            problems.append(str(e))
        else:
            err = np.abs(v - np.clip(cam.vignetting_field(), 0, 1)).max()
            if err > VIGNETTING_TOL:
                problems.append(f"vignetting.png: differs from the vignetting model in camera.json by up to "
                                f"{err:.4f}")
    if "mesh/rest.ply" in data:
        rest = _ply_counts(data["mesh/rest.ply"])
        if rest is None:
            problems.append("mesh/rest.ply: PLY header without end_header")
        for fr in m["frames"]:
            rel = fmt.frame_path("mesh", fr["index"], "ply")
            if rest is not None and rel in data:
                c = _ply_counts(data[rel])
                if c != rest:
                    problems.append(f"{rel}: {c} (vertices, faces) but mesh/rest.ply has {rest}: per-frame meshes "
                                    "must be the rest mesh deformed")
    return problems


def _pending_messages(pending: list[int]) -> list[str]:
    """One message per run of consecutive unfinished frames."""
    runs, start = [], pending[0]
    for a, b in zip(pending, pending[1:] + [None], strict=True):
        if b != a + 1:
            runs.append((start, a))
            start = b
    why = "not rendered (status 'pending': the render was interrupted; run `simgi render ... --resume`)"
    return [f"frame {a:06d}: {why}" if a == b else f"frames {a:06d}-{b:06d} ({b - a + 1} frames): {why}"
            for a, b in runs]


class _GoodFiles:
    """The dataset files that passed the byte-level checks; ``[rel]`` reads one from disk again (a dataset can
    be far larger than memory, so no file's bytes are kept)."""

    def __init__(self, root: Path):
        self.root = root
        self.good: set[str] = set()

    def __contains__(self, rel: str) -> bool:
        return rel in self.good

    def __getitem__(self, rel: str) -> bytes:
        try:
            return (self.root / rel).read_bytes()
        except OSError as e:  # changed under our feet: a problem, not a crash
            raise DatasetError(f"{rel}: cannot read ({e.strerror or e})") from None


def _check_pixels(data: _GoodFiles, m: dict, cam: CameraModel) -> list[str]:
    """Pixel-value checks of the frames whose files passed the header checks."""
    problems = []
    shift = 16 - cam.bit_depth
    for fr in m["frames"]:
        i = fr["index"]
        if fr["status"] != "done":
            continue
        try:
            for kind in ("rgb", "clean"):
                rel = fmt.frame_path(kind, i)
                if rel in data:
                    v = fmt.png_decode(data[rel], rel)
                    if shift and np.any(v & np.uint16(2 ** shift - 1)):
                        problems.append(f"{rel}: values are not {cam.bit_depth}-bit codes << {shift} "
                                        "(low bits set)")
            rel = fmt.frame_path("specular", i)
            if rel in data:
                s = fmt.png_decode(data[rel], rel)
                if not np.all((s == 0) | (s == 255)):
                    problems.append(f"{rel}: specular mask has values other than 0 and 255")
            rd, rn = fmt.frame_path("depth", i), fmt.frame_path("normal", i)
            if rd in data and rn in data:
                d = fmt.png_decode(data[rd], rd)
                nv = fmt.png_decode(data[rn], rn)
                has_n = np.any(nv != 0, axis=2)
                if np.any(has_n != (d > 0)):
                    problems.append(f"{rn}: normals present at {int(np.sum(has_n & (d == 0)))} pixels without "
                                    f"depth and missing at {int(np.sum(~has_n & (d > 0)))} pixels with depth "
                                    f"({rd})")
                n = nv.astype(np.float64) / fmt.NORMAL_SCALE - 1.0
                norm = np.linalg.norm(n, axis=2)[has_n]
                if norm.size and np.max(np.abs(norm - 1)) > NORMAL_NORM_TOL:
                    problems.append(f"{rn}: normals are not unit vectors (|n| up to {norm.max():.4f}, down to "
                                    f"{norm.min():.4f})")
        except ValueError as e:
            problems.append(str(e))
    return problems
