"""Pose and pixel statistics of a training split, and their text files.

Two small files live beside each scene (the geomapnet convention, so files made
by that code base read unchanged):

``pose_stats.txt``
    two rows of three numbers: the per-axis mean and the per-axis standard
    deviation (population, ``ddof=0``) of the camera centres of the training
    split, in metres, in the dataset's world frame. Targets are normalised as
    ``t' = (t - mean) / std`` and predictions mapped back with ``t * std + mean``.

``stats.txt``
    two rows of three numbers, R, G, B: the per-channel **mean** and the
    per-channel **variance** (not the standard deviation) of the pixel values in
    ``[0, 1]`` over all pixels of the training images, after the same resize the
    dataset applies. Images are normalised with ``(x - mean) / sqrt(variance)``.

Files are read when present and never overwritten unless asked
(``overwrite=True``); writes go to a temporary file in the same folder that is then
renamed over the target, so a reader never sees half a file.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence, Union

import numpy as np
import torch

from .._errors import DataFileError
from .._io import atomic_write
from ._files import one_line, read_text

PathLike = Union[str, os.PathLike]

POSE_STATS_FILE = "pose_stats.txt"
PIXEL_STATS_FILE = "stats.txt"


@dataclass(frozen=True)
class PoseStats:
    """Translation normalisation of a training split.

    Attributes:
        mean: ``[3]`` float64, metres, world frame.
        std: ``[3]`` float64, metres, all entries ``> 0``.
    """

    mean: np.ndarray
    std: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        std = np.asarray(self.std, dtype=np.float64).reshape(-1)
        if mean.shape != (3,) or std.shape != (3,):
            raise ValueError(f"PoseStats: expected mean and std of 3 values each, got "
                             f"{mean.size} and {std.size}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
            raise ValueError(f"PoseStats: expected finite mean and std > 0, got mean={mean}, "
                             f"std={std}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "std", std)

    @classmethod
    def identity(cls) -> "PoseStats":
        """Mean 0, std 1: no normalisation (the 7-Scenes convention)."""
        return cls(np.zeros(3), np.ones(3))

    def normalize(self, t: np.ndarray) -> np.ndarray:
        """``[..., 3]`` metres → ``(t - mean) / std``."""
        return (np.asarray(t, dtype=np.float64) - self.mean) / self.std

    def denormalize(self, t):
        """``[..., 3]`` normalised → metres, ``t * std + mean``: the one place poses
        are de-normalised. A tensor stays a tensor (of its dtype and device), anything
        else becomes a float64 array."""
        if isinstance(t, torch.Tensor):
            return t * t.new_tensor(self.std) + t.new_tensor(self.mean)
        return np.asarray(t, dtype=np.float64) * self.std + self.mean


@dataclass(frozen=True)
class PixelStats:
    """Per-channel pixel statistics, RGB order, values in ``[0, 1]``.

    Attributes:
        mean: ``[3]`` float64.
        var: ``[3]`` float64 variance, entries ``> 0`` (``std = sqrt(var)``).
    """

    mean: np.ndarray
    var: np.ndarray

    def __post_init__(self):
        mean = np.asarray(self.mean, dtype=np.float64).reshape(-1)
        var = np.asarray(self.var, dtype=np.float64).reshape(-1)
        if mean.shape != (3,) or var.shape != (3,):
            raise ValueError(f"PixelStats: expected mean and variance of 3 values each, got "
                             f"{mean.size} and {var.size}")
        if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(var)) and np.all(var > 0)):
            raise ValueError(f"PixelStats: expected finite mean and variance > 0, got "
                             f"mean={mean}, var={var}")
        object.__setattr__(self, "mean", mean)
        object.__setattr__(self, "var", var)

    @property
    def std(self) -> np.ndarray:
        """``[3]`` per-channel standard deviation."""
        return np.sqrt(self.var)

    @classmethod
    def imagenet(cls) -> "PixelStats":
        """The ImageNet statistics torchvision's backbones were trained with."""
        return cls(np.array([0.485, 0.456, 0.406]), np.array([0.229, 0.224, 0.225]) ** 2)

    @classmethod
    def from_std(cls, mean: Sequence[float], std: Sequence[float]) -> "PixelStats":
        return cls(np.asarray(mean, dtype=np.float64), np.asarray(std, dtype=np.float64) ** 2)


# --------------------------------------------------------------------------- compute
def compute_pose_stats(poses: np.ndarray) -> PoseStats:
    """Translation mean and std of camera-to-world poses.

    Args:
        poses: ``[N, 4, 4]`` camera-to-world matrices (metres), ``N >= 1``.

    Returns:
        :class:`PoseStats`; an axis with zero spread gets std 1 so that
        normalisation stays finite.
    """
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or poses.shape[0] == 0:
        raise ValueError(f"compute_pose_stats: expected poses of shape [N>=1, 4, 4], "
                         f"got {list(poses.shape)}")
    t = poses[:, :3, 3]
    std = t.std(axis=0)
    std[std <= 0] = 1.0
    return PoseStats(t.mean(axis=0), std)


def compute_pixel_stats(images: Iterable[np.ndarray], progress: bool = False,
                        total: Optional[int] = None) -> PixelStats:
    """Per-channel mean and variance of all pixels of ``images``.

    Accumulates sums and sums of squares in float64, so memory is one image.

    Args:
        images: iterable of ``[H, W, 3]`` RGB arrays, ``uint8`` (scaled by 1/255) or
            float in ``[0, 1]``; sizes may differ (every pixel weighs the same).
        progress: show a tqdm bar.
        total: number of images, for the bar.
    """
    s = np.zeros(3)
    sq = np.zeros(3)
    n = 0
    it = images
    if progress:
        from tqdm import tqdm

        it = tqdm(images, total=total, desc="pixel stats", unit="img")
    for img in it:
        a = np.asarray(img)
        if a.ndim != 3 or a.shape[2] != 3:
            raise ValueError(f"compute_pixel_stats: expected [H, W, 3] RGB images, "
                             f"got {list(a.shape)}")
        a = a.astype(np.float64) / 255.0 if a.dtype == np.uint8 else a.astype(np.float64)
        a = a.reshape(-1, 3)
        s += a.sum(axis=0)
        sq += np.square(a).sum(axis=0)
        n += a.shape[0]
    if n == 0:
        raise ValueError("compute_pixel_stats: no images (an empty training split?)")
    mean = s / n
    var = np.maximum(sq / n - mean ** 2, 1e-12)
    return PixelStats(mean, var)


# --------------------------------------------------------------------------- file I/O
def _read_two_rows(path: PathLike, what: str) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file not found: {path} (expected two rows of "
                                f"three numbers)")
    rows = []
    for line in read_text(path, f"two rows of three numbers ({what})").splitlines():
        line = line.replace(",", " ").strip()
        if not line or line.startswith("#"):
            continue
        try:
            rows.append([float(v) for v in line.split()])
        except ValueError:
            raise DataFileError(f"{path}: could not parse {line!r} as numbers "
                                f"(expected two rows of three numbers)") from None
    if len(rows) != 2 or any(len(r) != 3 for r in rows):
        raise DataFileError(f"{path}: expected two rows of three numbers ({what}), got rows "
                            f"of lengths {[len(r) for r in rows]}")
    return np.asarray(rows, dtype=np.float64)


def read_pose_stats(path: PathLike) -> PoseStats:
    """Read ``pose_stats.txt``: row 1 translation mean, row 2 std (metres).

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file, for text that is not UTF-8, not two rows
            of three numbers, or values that are not finite or a std ``<= 0``.
    """
    rows = _read_two_rows(path, "pose stats (translation mean row, std row)")
    try:
        return PoseStats(rows[0], rows[1])
    except ValueError as e:
        raise DataFileError(f"{path}: {one_line(e)}") from None


def read_pixel_stats(path: PathLike) -> PixelStats:
    """Read ``stats.txt``: row 1 per-channel mean, row 2 per-channel variance.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file, for text that is not UTF-8, not two rows
            of three numbers, or values that are not finite or a variance ``<= 0``.
    """
    rows = _read_two_rows(path, "pixel stats (RGB mean row, RGB variance row)")
    try:
        return PixelStats(rows[0], rows[1])
    except ValueError as e:
        raise DataFileError(f"{path}: {one_line(e)}") from None


def write_text_atomic(path: PathLike, text: str, overwrite: bool = False) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename.

    Raises:
        FileExistsError: ``path`` exists and ``overwrite`` is False.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; refusing to overwrite it "
                              f"(pass overwrite=True, or --overwrite on the command line)")
    try:  # without overwrite, exclusive even against a concurrent writer (a hard link)
        return atomic_write(path, text, overwrite=overwrite)
    except FileExistsError:
        raise FileExistsError(f"{path} already exists; refusing to overwrite it (pass "
                              f"overwrite=True, or --overwrite on the command line)") from None


def _rows_text(a: np.ndarray, b: np.ndarray) -> str:
    return "".join(" ".join(f"{v:.7f}" for v in row) + "\n" for row in (a, b))


def write_pose_stats(path: PathLike, stats: PoseStats, overwrite: bool = False) -> Path:
    """Write ``pose_stats.txt`` (mean row, std row); refuses to replace an existing
    file unless ``overwrite``."""
    return write_text_atomic(path, _rows_text(stats.mean, stats.std), overwrite=overwrite)


def write_pixel_stats(path: PathLike, stats: PixelStats, overwrite: bool = False) -> Path:
    """Write ``stats.txt`` (mean row, variance row); refuses to replace an existing
    file unless ``overwrite``."""
    return write_text_atomic(path, _rows_text(stats.mean, stats.var), overwrite=overwrite)


__all__ = [
    "POSE_STATS_FILE", "PIXEL_STATS_FILE", "PoseStats", "PixelStats", "compute_pose_stats",
    "compute_pixel_stats", "read_pose_stats", "read_pixel_stats", "write_pose_stats",
    "write_pixel_stats", "write_text_atomic",
]
