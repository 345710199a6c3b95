r"""The shared base of the camera-relocalization datasets, and their ``collate``.

A dataset is a list of frames. Each frame has a colour image, a camera-to-world
pose (4×4, metres, the dataset's world frame), the name of the sequence it belongs
to, and optionally a detection file in the sibling-folder layout of
:func:`~org_pyg.data.detections.detection_path`. A subclass only says where the
frames are (:meth:`RelocDataset._index`); reading, resizing, normalising, targets,
detection graphs and statistics live here.

An item is a :class:`~org_pyg.data.records.Frame` ``(image, graph, pose)``:

* ``image``: float32 ``[3, H, W]``, RGB, the short side resized to ``image_size``
  (long side ``int(image_size * long / short)``, as torchvision's ``Resize``),
  scaled to ``[0, 1]``, passed to ``image_transform`` if given, then normalised
  per channel by the pixel statistics, ``(x - mean) / std``.
* ``pose``: float32 ``[6]`` = ``((t - mean_t) / std_t, qlog(q))``: the camera
  centre normalised by the training split's :class:`~org_pyg.data.stats.PoseStats`
  and the MapNet log quaternion (half-angle axis, ``w >= 0``).
* ``graph``: a :class:`~torch_geometric.data.Data` with ``x [n, 5]`` (normalised
  ``cx, cy, w, h`` and class id; see :meth:`Detections.to_data`), after
  ``transform``; an empty graph (``n = 0``) for a frame without detections.
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, ClassVar, Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np
import torch
from torch import Tensor
from torch.utils.data import Dataset
from ... import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Batch, Data

from ..._errors import DataFileError
from ...geometry import matrix_to_pose6
from .._files import one_line, read_text, reading
from ..records import Frame, FrameBatch
from ..detections import Detections, detection_path, load_npz
from ..stats import (PIXEL_STATS_FILE, POSE_STATS_FILE, PixelStats, PoseStats,
                     compute_pixel_stats, compute_pose_stats, read_pixel_stats,
                     read_pose_stats, write_pixel_stats, write_pose_stats)

PathLike = Union[str, os.PathLike]
PoseStatsArg = Union[str, PathLike, PoseStats, Tuple[Sequence[float], Sequence[float]], None]
PixelStatsArg = Union[str, PathLike, PixelStats, None]

DETECTION_MODES = ("optional", "required", "none")


class StatsWarning(UserWarning):
    """A dataset fell back to default statistics because no stats file was found."""


# --------------------------------------------------------------------------- file helpers
def read_pose_file(path: PathLike) -> np.ndarray:
    """Read a 4×4 pose text file (16 numbers, whitespace or comma separated).

    Non-finite entries (``inf``, ``INF``, ``nan``) are returned as they are; the
    caller decides what to do with them. A finite matrix must be rigid: rotation
    orthonormal (``R Rᵀ = I``, ``det R = +1``) and last row ``[0 0 0 1]``, each
    within :data:`RIGID_TOLERANCE` (1e-3).

    Raises:
        FileNotFoundError: no such file.
        DataFileError: (a ValueError) naming the file, for text that is not
            UTF-8, a token that is not a number, not 16 numbers, or a finite matrix
            that is not rigid.

    Returns:
        float64 ``[4, 4]``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"pose file not found: {path} (expected a 4x4 camera-to-world "
                                f"matrix, 16 whitespace-separated numbers)")
    tokens = read_text(path, "a 4x4 matrix of numbers").replace(",", " ").split()
    try:
        values = [float(v) for v in tokens]
    except ValueError:
        bad = next(v for v in tokens if not _is_float(v))
        raise DataFileError(f"{path}: {bad!r} is not a number (expected a 4x4 matrix of "
                            f"numbers)") from None
    if len(values) != 16:
        raise DataFileError(f"{path}: expected 16 numbers (a 4x4 matrix), got {len(values)}")
    pose = np.asarray(values, dtype=np.float64).reshape(4, 4)
    if np.all(np.isfinite(pose)):
        _check_rigid(pose, path)
    return pose


#: How far a pose file's rotation may be from orthonormal (``|R Rᵀ - I|``, ``det R``)
#: and its last row from ``[0 0 0 1]``, entry by entry.
RIGID_TOLERANCE = 1e-3


def _check_rigid(pose: np.ndarray, path: PathLike) -> None:
    """Raise DataFileError naming ``path`` unless the finite 4×4 ``pose`` is a rigid
    transform within :data:`RIGID_TOLERANCE`."""
    tol = RIGID_TOLERANCE
    last = pose[3]
    if np.max(np.abs(last - np.array([0.0, 0.0, 0.0, 1.0]))) > tol:
        shown = " ".join(f"{v:.6g}" for v in last)
        raise DataFileError(f"{path}: not a rigid pose: the last row is [{shown}], not "
                            f"[0 0 0 1] (expected a 4x4 camera-to-world matrix [R t; 0 0 0 1])")
    rot = pose[:3, :3]
    err = float(np.max(np.abs(rot @ rot.T - np.eye(3))))
    if err > tol:
        raise DataFileError(f"{path}: not a rigid pose: the rotation is not orthonormal "
                            f"(max |R R^T - I| = {err:.3g} > {tol:g}; a scaled or sheared "
                            f"matrix?)")
    det = float(np.linalg.det(rot))
    if abs(det - 1.0) > tol:
        raise DataFileError(f"{path}: not a rigid pose: det R = {det:.6g}, not +1 (a "
                            f"reflection)")


def _is_float(v: str) -> bool:
    try:
        float(v)
        return True
    except ValueError:
        return False


def resized_shape(height: int, width: int, size: Optional[int]) -> Tuple[int, int]:
    """``(H, W)`` after resizing the short side to ``size`` (torchvision's rule:
    the long side becomes ``int(size * long / short)``); unchanged for ``None``."""
    if size is None:
        return height, width
    if height <= width:
        return size, max(1, int(size * width / height))
    return max(1, int(size * height / width)), size


def resize_short_side(img: np.ndarray, size: Optional[int]) -> np.ndarray:
    """Resize ``[H, W, C]`` so that its short side is ``size`` pixels (area
    interpolation when shrinking, bilinear when enlarging); ``None`` keeps it."""
    h, w = img.shape[:2]
    nh, nw = resized_shape(h, w, size)
    if (nh, nw) == (h, w):
        return img
    interp = cv2.INTER_AREA if nh < h else cv2.INTER_LINEAR
    return cv2.resize(img, (nw, nh), interpolation=interp)


def read_rgb(path: PathLike, what: str = "colour image", expected: str = "") -> np.ndarray:
    """Read an 8-bit colour image as RGB ``uint8 [H, W, 3]``; ``what`` and
    ``expected`` describe it in the error for a missing file.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file, when it cannot be decoded as an image.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}"
                                + (f" (expected {expected})" if expected else ""))
    with reading(path, f"an image ({what})", cv2.error):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataFileError(f"{path}: could not be decoded as an image ({what})")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_image_size(path: PathLike, what: str = "image") -> Tuple[int, int]:
    """``(width, height)`` of an image file, from its header (nothing is decoded).

    Raises:
        FileNotFoundError: no such file (``what`` describes it).
        DataFileError: naming the file, when the header is not an image's.
    """
    from PIL import Image, UnidentifiedImageError

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} not found: {path}")
    try:
        with Image.open(path) as im:
            return im.size
    # a damaged header may claim billions of pixels (DecompressionBombError) or hold
    # values the plugin cannot parse (ValueError, SyntaxError)
    except (UnidentifiedImageError, OSError, ValueError, SyntaxError,
            Image.DecompressionBombError) as e:
        raise DataFileError(f"{path}: could not be read as an image "
                            f"({one_line(e)})") from None


# --------------------------------------------------------------------------- base class
@dataclass
class FrameIndex:
    """What a subclass found on disk, in frame order.

    Attributes:
        image_paths: ``N`` colour image paths.
        poses: float64 ``[N, 4, 4]`` camera-to-world, metres.
        sequences: ``N`` sequence names.
        depth_paths: ``N`` depth image paths, or ``None`` when the dataset has none.
        detection_image_paths: ``N`` paths the detection files are keyed on
            (default: ``image_paths``).
    """
    image_paths: List[str]
    poses: np.ndarray
    sequences: List[str]
    depth_paths: Optional[List[str]] = None
    detection_image_paths: Optional[List[str]] = None


class RelocDataset(Dataset):
    r"""Base of :class:`SevenScenes`, :class:`RIO10` and :class:`RobotCar`.

    Args:
        root (str or Path): the dataset's root folder.
        scene (str): scene (or route) name.
        split (str): one of the subclass's :attr:`splits`.
        image_size (int, optional): short side of the returned images in pixels;
            ``None`` keeps the stored size. (default: ``256``)
        detections (str): ``"optional"`` (an empty graph for a frame with no
            detection file), ``"required"`` (a missing file is an error naming it)
            or ``"none"`` (never read; always an empty graph). Subclasses may add
            modes. (default: ``"optional"``)
        transform (callable, optional): applied to each detection graph, e.g. a
            :class:`torch_geometric.transforms.BaseTransform`.
        image_transform (callable, optional): applied to the ``[3, H, W]`` float
            image in ``[0, 1]`` before pixel normalisation.
        pose_stats: ``"auto"`` (``pose_stats.txt`` in :attr:`stats_dir` when
            present, else the dataset's default, see :meth:`default_pose_stats`),
            a path, a :class:`PoseStats`, a ``(mean, std)`` pair, or ``None``
            (mean 0, std 1). (default: ``"auto"``)
        pixel_stats: ``"auto"`` (``stats.txt`` in :attr:`stats_dir` when present,
            else ImageNet's with a :class:`StatsWarning`), ``"imagenet"``, a path,
            a :class:`PixelStats`, or ``None`` (no normalisation). (default:
            ``"auto"``)
        stats_dir (str or Path, optional): where the two stats files live.
            (default: the scene folder, see :meth:`default_stats_dir`)
        load_images (bool): decode the colour images. ``False`` (for models that
            see only the detections, e.g. ORGOnly) returns an empty ``[3, 0, 0]``
            image and reads only the image file's header for the size the boxes
            are normalised by. (default: ``True``)
        detections_root (str or Path, optional): read the detection files from this
            folder instead, whose tree mirrors ``root``'s (what ``org-pyg detect
            --images ROOT --out DIR`` writes, see
            :func:`~org_pyg.detect.fcos.output_path`): the frame ``ROOT/a/b.png``
            has ``DIR/a.npz/b.npz``. (default: beside the images)
        in_memory (bool): keep each frame's decoded, resized image and its graph
            (before ``transform``) in memory after its first read, so that a small
            dataset read every epoch is decoded once; ``transform`` and
            ``image_transform`` (augmentation) still run on every read. It holds
            ``H * W * 3`` bytes per frame at the resized size (the demo's 480 frames
            at 64 x 85: 8 MB). (default: ``False``)

    Attributes:
        poses (np.ndarray): float64 ``[N, 4, 4]`` camera-to-world poses as read
            (metres, frame order).
        image_paths (list of str): ``N`` colour image paths.
        sequences (list of str): ``N`` sequence / traversal names.
        depth_paths (list of str or None): ``N`` depth image paths when the dataset
            has depth.
        targets (np.ndarray): float32 ``[N, 6]`` normalised ``(t, qlog)`` targets.
        pose_stats (PoseStats), pixel_stats (PixelStats or None).
    """

    #: Human-readable dataset name used in messages.
    name: ClassVar[str] = "dataset"
    #: Split names the dataset accepts; the first one is the training split.
    splits: ClassVar[Tuple[str, ...]] = ("train", "test")
    #: What a colour image file is, for the missing-image message.
    image_description: ClassVar[str] = "an 8-bit colour image"
    #: Extra ``detections=`` modes a subclass supports.
    extra_detection_modes: ClassVar[Tuple[str, ...]] = ()

    def __init__(self, root: PathLike, scene: str, split: str = "train", *,
                 image_size: Optional[int] = 256, detections: str = "optional",
                 transform: Optional[Callable[[Data], Data]] = None,
                 image_transform: Optional[Callable[[Tensor], Tensor]] = None,
                 pose_stats: PoseStatsArg = "auto", pixel_stats: PixelStatsArg = "auto",
                 stats_dir: Optional[PathLike] = None, load_images: bool = True,
                 detections_root: Optional[PathLike] = None, in_memory: bool = False):
        super().__init__()
        if split not in self.splits:
            raise ValueError(f"{self.name}: unknown split {split!r}; expected one of "
                             f"{list(self.splits)}")
        modes = DETECTION_MODES + self.extra_detection_modes
        if detections not in modes:
            raise ValueError(f"{self.name}: unknown detections mode {detections!r}; expected "
                             f"one of {list(modes)}")
        if image_size is not None and (not isinstance(image_size, int) or image_size <= 0):
            raise ValueError(f"{self.name}: image_size must be a positive int or None, got "
                             f"{image_size!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"{self.name} root not found: {self.root} (expected a "
                                    f"folder holding {self._root_contents()})")
        self.scene = str(scene)
        self.split = split
        self.image_size = image_size
        self.detections = detections
        self.transform = transform
        self.image_transform = image_transform
        self.load_images = bool(load_images)
        #: frame index -> (resized RGB or None, stored (width, height), graph before
        #: ``transform``), kept after the first read when ``in_memory``; else None
        self._memory: Optional[Dict[int, tuple]] = {} if in_memory else None

        index = self._index()
        n = len(index.image_paths)
        poses = np.asarray(index.poses, dtype=np.float64).reshape(n, 4, 4)
        if len(index.sequences) != n:
            raise RuntimeError(f"{self.name}: index has {n} images but "
                               f"{len(index.sequences)} sequence names")
        self.image_paths: List[str] = [str(p) for p in index.image_paths]
        self.poses: np.ndarray = poses
        self.sequences: List[str] = list(index.sequences)
        self.depth_paths: Optional[List[str]] = (None if index.depth_paths is None
                                                 else [str(p) for p in index.depth_paths])
        det_images = index.detection_image_paths or self.image_paths
        if detections_root is not None:
            det_images = [Path(detections_root) / Path(p).relative_to(self.root)
                          for p in det_images]
        self.detection_paths: List[str] = [str(detection_path(p)) for p in det_images]

        self.stats_dir = Path(stats_dir) if stats_dir is not None else self.default_stats_dir()
        self.pose_stats: PoseStats = self._resolve_pose_stats(pose_stats)
        self.pixel_stats: Optional[PixelStats] = self._resolve_pixel_stats(pixel_stats)
        self.targets: np.ndarray = self._make_targets()

    # ---------------------------------------------------------------- subclass hooks
    def _index(self) -> FrameIndex:  # pragma: no cover - abstract
        raise NotImplementedError

    def _root_contents(self) -> str:
        """What a valid root holds, for the missing-root message."""
        return "the dataset"

    def default_stats_dir(self) -> Path:
        """Folder of ``pose_stats.txt`` / ``stats.txt`` (default: ``<root>/<scene>``)."""
        return self.root / self.scene

    def default_pose_stats(self) -> PoseStats:
        """Pose statistics used when no ``pose_stats.txt`` exists (base: mean 0, std 1)."""
        return PoseStats.identity()

    def read_image(self, index: int) -> np.ndarray:
        """The stored colour image of frame ``index``, RGB ``uint8 [H, W, 3]``."""
        return read_rgb(self.image_paths[index], f"{self.name} colour image of frame {index}",
                        self.image_description)

    def detections_of(self, index: int, image_size: Tuple[int, int]) -> Detections:
        """The detections of frame ``index`` (``image_size = (width, height)`` of the
        stored image), following the ``detections`` mode. A file is read once per
        dataset object, and later calls reuse what it held (training reads every
        frame once an epoch); a missing file is looked for again each time."""
        if self.detections == "none":
            return Detections.empty(image_size)
        key = (index, tuple(int(v) for v in image_size))
        cache = self.__dict__.setdefault("_detections_cache", {})
        if key in cache:
            return cache[key]
        path = Path(self.detection_paths[index])
        if not path.is_file():
            if self.detections == "required":
                raise FileNotFoundError(
                    f"{self.name}: detection file not found: {path} (frame {index}, image "
                    f"{self.image_paths[index]}; detections='required' expects one .npz per "
                    f"image in the sibling folder <image folder>.npz/)")
            return Detections.empty(image_size)
        cache[key] = load_npz(path, image_size=image_size)
        return cache[key]

    # ---------------------------------------------------------------- stats
    @property
    def pose_stats_path(self) -> Path:
        return self.stats_dir / POSE_STATS_FILE

    @property
    def pixel_stats_path(self) -> Path:
        return self.stats_dir / PIXEL_STATS_FILE

    def _resolve_pose_stats(self, arg: PoseStatsArg) -> PoseStats:
        if arg is None:
            return PoseStats.identity()
        if isinstance(arg, PoseStats):
            return arg
        if isinstance(arg, str) and arg == "auto":
            if self.pose_stats_path.is_file():
                return read_pose_stats(self.pose_stats_path)
            return self.default_pose_stats()
        if isinstance(arg, (str, os.PathLike)):
            return read_pose_stats(arg)
        if isinstance(arg, (tuple, list)) and len(arg) == 2:
            return PoseStats(arg[0], arg[1])
        raise TypeError(f"{self.name}: pose_stats must be 'auto', a path, a PoseStats, a "
                        f"(mean, std) pair or None; got {arg!r}")

    def _resolve_pixel_stats(self, arg: PixelStatsArg) -> Optional[PixelStats]:
        if arg is None or isinstance(arg, PixelStats):
            return arg
        if isinstance(arg, str) and arg == "imagenet":
            return PixelStats.imagenet()
        if isinstance(arg, str) and arg == "auto":
            if self.pixel_stats_path.is_file():
                return read_pixel_stats(self.pixel_stats_path)
            warnings.warn(f"{self.name}: no pixel stats file {self.pixel_stats_path}; "
                          f"normalising images with ImageNet's mean / std (compute the "
                          f"training split's with `org-pyg stats`)", StatsWarning, stacklevel=3)
            return PixelStats.imagenet()
        if isinstance(arg, (str, os.PathLike)):
            return read_pixel_stats(arg)
        raise TypeError(f"{self.name}: pixel_stats must be 'auto', 'imagenet', a path, a "
                        f"PixelStats or None; got {arg!r}")

    def _make_targets(self) -> np.ndarray:
        if len(self) == 0:
            return np.zeros((0, 6), np.float32)
        p6 = np.asarray(matrix_to_pose6(self.poses))
        p6[:, :3] = self.pose_stats.normalize(p6[:, :3])
        return p6.astype(np.float32)

    # ---------------------------------------------------------------- items
    def __len__(self) -> int:
        return len(self.image_paths)

    def load_rgb(self, index: int) -> Tuple[np.ndarray, Tuple[int, int]]:
        """Frame ``index`` resized to :attr:`image_size`: RGB ``uint8 [H, W, 3]`` and
        the stored image's ``(width, height)``."""
        img = self.read_image(index)
        h, w = img.shape[:2]
        return resize_short_side(img, self.image_size), (w, h)

    def stored_image_size(self, index: int) -> Tuple[int, int]:
        """``(width, height)`` of frame ``index``'s stored image, from the file's
        header (nothing is decoded). EXIF orientation is not applied, as none of
        the supported datasets stores rotated images."""
        return read_image_size(self.image_paths[index],
                               f"{self.name} colour image of frame {index}")

    def load_graph(self, index: int, image_size: Tuple[int, int]) -> Data:
        """The detection graph of frame ``index`` (before ``transform``)."""
        return self.detections_of(index, image_size).to_data()

    def __getitem__(self, index: int) -> Frame:
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"{self.name}: frame {index} out of range for {len(self)} frames")
        rgb, size, graph = self._read(index)
        if self.transform is not None:
            # a transform may change its graph in place: never the one kept in memory
            graph = self.transform(graph if self._memory is None else graph.clone())
        target = torch.from_numpy(self.targets[index].copy())
        if rgb is None:
            return Frame(torch.zeros(3, 0, 0), graph, target)
        img = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float().div_(255.0)
        if self.image_transform is not None:
            img = self.image_transform(img)
        if self.pixel_stats is not None:
            mean = torch.as_tensor(self.pixel_stats.mean, dtype=img.dtype).view(3, 1, 1)
            std = torch.as_tensor(self.pixel_stats.std, dtype=img.dtype).view(3, 1, 1)
            img = (img - mean) / std
        return Frame(img, graph, target)

    def _read(self, index: int) -> Tuple[Optional[np.ndarray], Tuple[int, int], Data]:
        """Frame ``index`` as stored: its resized RGB (None without ``load_images``),
        the stored image's ``(width, height)`` and its graph before ``transform``;
        from memory where ``in_memory`` kept it."""
        if self._memory is not None and index in self._memory:
            return self._memory[index]
        if self.load_images:
            rgb, size = self.load_rgb(index)
            self._check_shape(index, rgb.shape[:2])
        else:
            rgb, size = None, self.stored_image_size(index)
        read = (rgb, size, self.load_graph(index, size))
        if self._memory is not None:
            self._memory[index] = read
        return read

    def _check_shape(self, index: int, shape: Tuple[int, int]) -> None:
        """Frames are batched into one tensor, so every frame must have the shape of
        the first after resizing; a portrait photo among landscape ones is named."""
        if "_frame_shape" not in self.__dict__:
            w, h = self.stored_image_size(0)
            self._frame_shape = resized_shape(h, w, self.image_size)
        want = tuple(self._frame_shape)
        if tuple(shape) == want:
            return
        def orient(hw):
            return "portrait" if hw[0] > hw[1] else "landscape" if hw[0] < hw[1] else "square"
        raise DataFileError(
            f"{self.image_paths[index]}: {shape[0]}x{shape[1]} ({orient(shape)}) after "
            f"resizing, but the first image of {self.name} {self.scene} {self.split} "
            f"({self.image_paths[0]}) gives {want[0]}x{want[1]} ({orient(want)}); "
            f"dataset.image_size ({self.image_size}) sets the short side only, and the "
            f"frames of a batch must share one shape: rotate or crop the image to the "
            f"others' orientation and size, or leave it out")

    def __repr__(self) -> str:
        return (f"{type(self).__name__}(root={str(self.root)!r}, scene={self.scene!r}, "
                f"split={self.split!r}, frames={len(self)}, sequences="
                f"{sorted(set(self.sequences))}, image_size={self.image_size}, "
                f"detections={self.detections!r})")

    # ---------------------------------------------------------------- computing stats
    @classmethod
    def training_pose_stats(cls, dataset: "RelocDataset") -> PoseStats:
        """The pose statistics written for a training split (base: computed from its
        poses; 7-Scenes keeps mean 0, std 1)."""
        return compute_pose_stats(dataset.poses)

    @classmethod
    def write_stats(cls, root: PathLike, scene: str, *, pose: bool = True, pixel: bool = True,
                    pose_mode: str = "default", overwrite: bool = False,
                    image_size: Optional[int] = 256, every: int = 1,
                    stats_dir: Optional[PathLike] = None, progress: bool = False,
                    **kwargs) -> Dict[str, Path]:
        """Compute ``pose_stats.txt`` and / or ``stats.txt`` from the training split
        and write them to its stats folder.

        Args:
            pose / pixel: which files to write.
            pose_mode: ``"default"`` (the dataset's convention: computed from the
                poses, except 7-Scenes' mean 0 / std 1) or ``"computed"``.
            overwrite: replace existing files; otherwise an existing file is an
                error (checked for both files before anything is written).
            image_size: the resize applied before pixel statistics (use the one
                you train with).
            every: use every ``every``-th training image for pixel statistics.
            kwargs: passed on to the dataset (e.g. ``traversal``, ``images``).

        Returns:
            ``{"pose": path, "pixel": path}`` for the files written.
        """
        if pose_mode not in ("default", "computed"):
            raise ValueError(f"pose_mode must be 'default' or 'computed', got {pose_mode!r}")
        if every < 1:
            raise ValueError(f"every must be >= 1, got {every}")
        ds = cls(root, scene, cls.splits[0], image_size=image_size, detections="none",
                 pose_stats=None, pixel_stats=None, stats_dir=stats_dir, **kwargs)
        targets = []
        if pose:
            targets.append(("pose", ds.pose_stats_path))
        if pixel:
            targets.append(("pixel", ds.pixel_stats_path))
        if not overwrite:
            for _, path in targets:
                if path.exists():
                    raise FileExistsError(f"{path} already exists; refusing to overwrite it "
                                          f"(pass overwrite=True, or --overwrite on the "
                                          f"command line)")
        if len(ds) == 0:
            raise ValueError(f"{cls.name} {scene}: the training split has no frames")
        written: Dict[str, Path] = {}
        if pose:
            stats = (compute_pose_stats(ds.poses) if pose_mode == "computed"
                     else cls.training_pose_stats(ds))
            written["pose"] = write_pose_stats(ds.pose_stats_path, stats, overwrite=overwrite)
        if pixel:
            idx = range(0, len(ds), every)
            px = compute_pixel_stats((ds.load_rgb(i)[0] for i in idx), progress=progress,
                                     total=len(idx))
            written["pixel"] = write_pixel_stats(ds.pixel_stats_path, px, overwrite=overwrite)
        return written


# --------------------------------------------------------------------------- collate
def collate(items: Sequence[Frame]) -> FrameBatch:
    """Batch dataset items for a :class:`~torch.utils.data.DataLoader`.

    Args:
        items: ``B`` :class:`~org_pyg.data.records.Frame` items ``(image [3, H, W],
            graph, pose [6])``; all images of one size.

    Returns:
        a :class:`~org_pyg.data.records.FrameBatch` ``(images [B, 3, H, W], Batch of
        the B graphs, poses [B, 6])``.
    """
    if len(items) == 0:
        raise ValueError("collate: no items")
    images, graphs, poses = zip(*items)
    shapes = sorted({tuple(im.shape) for im in images})
    if len(shapes) > 1:
        raise ValueError(f"collate: images of different sizes {shapes} cannot be stacked; "
                         f"resize them to one size (image_size) or use batch size 1")
    return FrameBatch(torch.stack(images), Batch.from_data_list(list(graphs)),
                      torch.stack(poses))


__all__ = ["RelocDataset", "FrameIndex", "StatsWarning", "collate", "read_pose_file",
           "read_rgb", "read_image_size", "resize_short_side", "resized_shape", "DETECTION_MODES"]
