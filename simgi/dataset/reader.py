"""Reading a dataset (format v1): ``simgi.dataset.open(DIR) -> Dataset``.

``open`` validates the manifest and, unless ``verify_checksums=False`` (faster on large datasets: files are
then only checked as they are decoded), the sha256 of every file, and refuses an incomplete render unless
``allow_incomplete=True``. Frames load lazily: nothing is decoded until a property is read.

Conventions of what comes back (DESIGN.md):

* ``Frame.image`` / ``Frame.clean_image``: float32 (h, w, 3) in [0, 1], ``code / (2**bit_depth - 1)``
  (gamma-encoded sensor values, R, G, B). ``Frame.rgb_codes`` / ``Frame.clean_codes``: the uint16 codes.
* ``Frame.depth``: float32 (h, w) z-depth in mm, **0 = no surface**; ``Frame.depth_nan`` has nan there;
  ``Frame.valid`` is the mask of pixels with a surface.
* ``Frame.normals``: float32 (h, w, 3) unit normals in the OpenCV camera frame, 0 where no surface.
* ``Frame.specular``: bool (h, w). ``Frame.albedo``: float32 (h, w, 3) linear, or ``None`` if not stored.
* ``Frame.pose``: (4, 4) float64 ``T_wc`` (camera-to-world, mm); ``Frame.time``: s.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from functools import cached_property
from pathlib import Path

import numpy as np

from simgi.camera import CameraModel
from simgi.dataset import format as fmt
from simgi.errors import DatasetError
from simgi.io import inside
from simgi.poses import read_tum


class Frame:
    """One frame of a :class:`Dataset`; every image property decodes its file on first access."""

    def __init__(self, ds: Dataset, index: int):
        self.ds = ds
        self.index = int(index)
        """Frame number (the ``NNNNNN`` of its files)."""

    def __repr__(self) -> str:
        return f"Frame({self.index}, t={self.time:.4f} s, {self.ds.root})"

    def _png(self, kind: str) -> np.ndarray:
        return self.ds._png(fmt.frame_path(kind, self.index))

    @property
    def time(self) -> float:
        """Time of the frame (s)."""
        return float(self.ds.times[self.index])

    @property
    def exposure(self) -> float:
        """The exposure the frame was taken with: the manifest's ``frames[i].exposure`` (auto-exposure
        renders), else camera.json's ``response.exposure``."""
        e = self.ds.manifest["frames"][self.index].get("exposure")
        return float(self.ds.camera.exposure if e is None else e)

    @property
    def pose(self) -> np.ndarray:
        """(4, 4) float64 camera-to-world ``T_wc`` (mm)."""
        if self.ds.poses is None:
            raise DatasetError(f"{self.ds.root}: the dataset has no ground-truth poses (imported frames)")
        return self.ds.poses[self.index].copy()

    @cached_property
    def rgb_codes(self) -> np.ndarray:
        """(h, w, 3) uint16 sensor codes (R, G, B) of the delivered image."""
        return fmt.decode_rgb(self._png("rgb"), self.ds.bit_depth)

    @cached_property
    def clean_codes(self) -> np.ndarray:
        """(h, w, 3) uint16 codes of the same view without vignetting and noise."""
        return fmt.decode_rgb(self._png("clean"), self.ds.bit_depth)

    @property
    def image(self) -> np.ndarray:
        """(h, w, 3) float32 in [0, 1]: the sensor image, ``code / (2**bit_depth - 1)``."""
        return self.rgb_codes.astype(np.float32) / np.float32(2 ** self.ds.bit_depth - 1)

    @property
    def clean_image(self) -> np.ndarray:
        """(h, w, 3) float32 in [0, 1]: the clean view, ``code / (2**bit_depth - 1)``."""
        return self.clean_codes.astype(np.float32) / np.float32(2 ** self.ds.bit_depth - 1)

    @cached_property
    def depth(self) -> np.ndarray:
        """(h, w) float32 z-depth, mm; 0 = no surface."""
        return fmt.decode_depth(self._png("depth"))

    @property
    def depth_nan(self) -> np.ndarray:
        """(h, w) float32 z-depth, mm; nan = no surface."""
        return np.where(self.depth > 0, self.depth, np.float32(np.nan))

    @property
    def valid(self) -> np.ndarray:
        """(h, w) bool: pixels that see a surface (depth > 0)."""
        return self.depth > 0

    @cached_property
    def normals(self) -> np.ndarray:
        """(h, w, 3) float32 unit normals, OpenCV camera frame, facing the camera; 0 = no surface."""
        return fmt.decode_normals(self._png("normal"))

    @cached_property
    def specular(self) -> np.ndarray:
        """(h, w) bool ground-truth specular-highlight mask."""
        return fmt.decode_mask(self._png("specular"))

    @cached_property
    def albedo(self) -> np.ndarray | None:
        """(h, w, 3) float32 linear diffuse albedo, or ``None`` when the dataset has no albedo."""
        if "albedo" not in self.ds.frame_kinds:
            return None
        return fmt.decode_unit(self._png("albedo"))

    def mesh(self):
        """The mesh seen in this frame (``trimesh.Trimesh``, world frame, mm)."""
        return self.ds.mesh(self.index)

    def points_camera(self) -> np.ndarray:
        """(k, 3) float64 camera-frame points (mm) of the valid depth pixels, row-major pixel order."""
        return self.ds.camera.backproject(self.depth)[self.valid]

    def points_world(self) -> np.ndarray:
        """(k, 3) float64 world points (mm) of the valid depth pixels, row-major pixel order."""
        pts = self.points_camera()
        T = self.pose
        return pts @ T[:3, :3].T + T[:3, 3]


class Dataset:
    """A dataset folder of format v1 (see :func:`open_dataset`)."""

    def __init__(self, root: str | Path, *, verify_checksums: bool = True, allow_incomplete: bool = False):
        from simgi.dataset.verify import verify

        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: dataset folder not found")
        problems = verify(self.root, checksums=verify_checksums, decode=False, allow_incomplete=allow_incomplete,
                          allow_extra=True)
        if problems:
            more = f" (and {len(problems) - 8} more)" if len(problems) > 8 else ""
            raise DatasetError(f"{self.root}: not a valid dataset: " + "; ".join(problems[:8]) + more
                            + "; run `simgi verify` for the full list")
        self.manifest: dict = json.loads((self.root / "manifest.json").read_text(encoding="utf-8"))
        self.camera: CameraModel = CameraModel.load(self.root / "camera.json")
        self.ground_truth: bool = bool(self.manifest.get("ground_truth", True))
        """False for frames imported without labels (``recon import``): no poses, depth or meshes."""
        if "poses.txt" in self.manifest["files"]:
            self.times, self.poses = read_tum(self.root / "poses.txt")
        else:
            self.times = np.array([fr["time_s"] for fr in self.manifest["frames"]], np.float64)
            self.poses = None
        self.indices = [fr["index"] for fr in self.manifest["frames"] if fr["status"] == "done"]
        """Frame numbers of the finished frames, in order (all frames unless ``allow_incomplete``)."""
        self._index_set = set(self.indices)
        self._verified = verify_checksums
        self._rest = None

    # ---- dataset-level ------------------------------------------------------------------------------------
    def __repr__(self) -> str:
        return f"Dataset({str(self.root)!r}, {len(self)} frames, {self.camera.name} {self.width}x{self.height})"

    def __len__(self) -> int:
        return len(self.indices)

    def __getitem__(self, k: int) -> Frame:
        """The ``k``-th frame (for a complete dataset, frame number ``k``; negative ``k`` counts from the end)."""
        n = len(self.indices)
        if not -n <= k < n:
            raise IndexError(f"frame {k} out of range for a dataset of {n} frames")
        return Frame(self, self.indices[k])

    def __iter__(self) -> Iterator[Frame]:
        for i in self.indices:
            yield Frame(self, i)

    def frame(self, index: int) -> Frame:
        """The frame with frame number ``index`` (the ``NNNNNN`` of its files), (IndexError if it is not finished)."""
        if int(index) not in self._index_set:
            raise IndexError(f"{self.root}: no finished frame {index}")
        return Frame(self, int(index))

    @property
    def K(self) -> np.ndarray:
        """(3, 3) float64 intrinsics."""
        return self.camera.K_array

    @property
    def dist(self) -> np.ndarray:
        """(5,) float64 Brown-Conrady ``[k1, k2, p1, p2, k3]``."""
        return self.camera.dist_array

    @property
    def width(self) -> int:
        return self.camera.width

    @property
    def height(self) -> int:
        return self.camera.height

    @property
    def bit_depth(self) -> int:
        return self.camera.bit_depth

    @property
    def config(self) -> dict:
        """The resolved scene config that rendered the dataset (``SceneConfig.to_dict()``)."""
        return self.manifest["config"]

    @property
    def frame_kinds(self) -> list[str]:
        return list(self.manifest["frame_kinds"])

    @property
    def seed(self) -> int:
        return int(self.manifest["seed"])

    @property
    def depth_scale_mm(self) -> float:
        return float(self.manifest["depth_scale_mm"])

    @cached_property
    def vignetting(self) -> np.ndarray:
        """(h, w) float32 vignetting field V in (0, 1] (as stored in vignetting.png)."""
        return fmt.decode_unit(self._png("vignetting.png"))

    def mesh(self, i: int | None = None):
        """The mesh at frame ``i`` (``trimesh.Trimesh``, world frame, mm); the rest mesh when static or ``None``."""
        if i is None or "mesh" not in self.frame_kinds:
            if self._rest is None:
                self._rest = fmt.ply_decode(self._bytes("mesh/rest.ply"), "mesh/rest.ply")
            return self._rest.copy()
        return fmt.ply_decode(self._bytes(fmt.frame_path("mesh", int(i), "ply")), f"mesh/{int(i):06d}.ply")

    # ---- file access --------------------------------------------------------------------------------------
    def _bytes(self, rel: str) -> bytes:
        p = inside(self.root, rel)  # never a file outside the dataset, whatever a symlink says
        try:
            data = p.read_bytes()
        except FileNotFoundError:
            raise DatasetError(f"{p}: missing file") from None
        if not self._verified and fmt.sha256(data) != self.manifest["files"].get(rel):
            raise DatasetError(f"{p}: checksum does not match manifest.json (corrupt or modified file)")
        return data

    def _png(self, rel: str) -> np.ndarray:
        return fmt.png_decode(self._bytes(rel), str(self.root / rel))


def open_dataset(root: str | Path, *, verify_checksums: bool = True, allow_incomplete: bool = False) -> Dataset:
    """Open a dataset folder after validating it.

    Parameters
    ----------
    root : str or Path
        The dataset folder (holds ``manifest.json``).
    verify_checksums : bool
        Check every file's sha256 now (default). ``False`` skips that pass for speed: each file is then
        checked when it is first read instead, so corrupt data is still never returned.
    allow_incomplete : bool
        Open an interrupted render; ``len()`` and iteration then cover only the finished frames.

    Raises
    ------
    DatasetError
        Missing folder, invalid manifest, missing/extra/corrupt files, or an incomplete render.
    """
    return Dataset(root, verify_checksums=verify_checksums, allow_incomplete=allow_incomplete)
