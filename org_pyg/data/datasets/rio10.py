r"""RIO10 (long-term indoor relocalization), read from the official download.

Layout, as the benchmark's evaluation reads it (each ``seqXX.zip`` and
``semanticsXX.zip`` unpacked into its own ``seqXX`` folder)::

    <root>/intrinsics.txt                  "seqXX_YY fx fy cx cy" per line
    <root>/seq01/seq01_01/frame-000000.color.jpg           540x960 (portrait)
                         /frame-000000.pose.txt            4x4 camera-to-world; may hold INF
                         /frame-000000.rendered.depth.png  uint16 mm, 0 = no geometry
                         /frame-000000.instances.png       instance id per pixel
                         /instances.txt                    instance id -> label
    <root>/seq01/seq01_02/...

``seqXX_01`` is the training sequence, ``seqXX_02`` the validation one (the test
sequences' poses are hidden). Frames whose pose holds INF or NaN are skipped with a
:class:`PoseWarning` naming them.

``instances.txt`` format assumed (the reader is tolerant): one instance a line,
``<instance id><sep><label>``, where ``<sep>`` is a comma, a tab or whitespace.
With commas or tabs the second field is the label and any further fields are
ignored; with plain whitespace the rest of the line is the label (labels such as
``kitchen cabinet`` hold spaces). Blank lines and lines starting with ``#`` are
skipped; so is a first line whose id is not an integer (a header). Instance id 0
(unlabelled pixels) is never an object.

Detections: ``detections="instances"`` makes each frame's boxes from its instance
mask, as the paper did (tight box of each labelled instance, wall / ceiling /
floor dropped, score 1); the other modes read ``<seq>.npz/<frame>.npz`` files like
every dataset.
"""
from __future__ import annotations

import re
import warnings
from pathlib import Path
from typing import ClassVar, Dict, Iterable, List, Mapping, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from ..._errors import DataFileError
from .._files import read_text, reading
from ..detections import Detections, save_npz
from .common import FrameIndex, PathLike, RelocDataset, read_pose_file

#: Labels the paper drops from the instance-mask detections.
NULL_LABELS: Tuple[str, ...] = ("wall", "ceiling", "floor")

_FRAME = re.compile(r"^frame-(\d+)\.color\.jpg$")
_SCENE = re.compile(r"^(?:seq)?0*(\d+)$", re.IGNORECASE)
_SPLIT_SEQ = {"train": 1, "val": 2}


class PoseWarning(UserWarning):
    """Frames were skipped because their pose file holds non-finite values."""


def scene_name(scene: Union[str, int]) -> str:
    """``1``, ``"1"``, ``"01"``, ``"seq01"`` → ``"seq01"``."""
    m = _SCENE.match(str(scene).strip())
    if m is None:
        raise ValueError(f"RIO10: unknown scene {scene!r}; expected a scene number 1-10 or "
                         f"'seqXX'")
    return f"seq{int(m.group(1)):02d}"


def read_intrinsics(path: PathLike) -> Dict[str, Tuple[float, float, float, float]]:
    """Read RIO10's ``intrinsics.txt``: ``seqXX_YY fx fy cx cy`` per line
    (whitespace or comma separated; ``#`` comments and blank lines skipped).

    Returns:
        ``{sequence name: (fx, fy, cx, cy)}`` in pixels of the colour image.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file and line, for text that is not UTF-8, a line
            without five fields or with numbers that do not parse, are not finite
            or give a focal length ``<= 0``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RIO10 intrinsics file not found: {path} (expected lines "
                                f"'seqXX_YY fx fy cx cy'; it is published with the "
                                f"benchmark's code, pass its path as intrinsics=...)")
    out: Dict[str, Tuple[float, float, float, float]] = {}
    text = read_text(path, "lines 'seqXX_YY fx fy cx cy'")
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.split("#", 1)[0].replace(",", " ").strip()
        if not line:
            continue
        parts = line.split()
        try:
            if len(parts) != 5:
                raise ValueError
            fx, fy, cx, cy = (float(v) for v in parts[1:])
        except ValueError:
            raise DataFileError(f"{path}, line {lineno}: expected 'seqXX_YY fx fy cx cy', "
                                f"got {line!r}") from None
        if not (np.isfinite([fx, fy, cx, cy]).all() and fx > 0 and fy > 0):
            raise DataFileError(f"{path}, line {lineno}: expected finite intrinsics with "
                                f"fx, fy > 0, got {line!r}")
        out[parts[0]] = (fx, fy, cx, cy)
    return out


def read_instance_labels(path: PathLike) -> Dict[int, str]:
    """Read an ``instances.txt`` (see the module docstring for the format).

    Returns:
        ``{instance id: label}``, labels stripped and lower-cased.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file and line, for text that is not UTF-8, an id
            that is not an integer or an instance without a label.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RIO10 instance labels not found: {path} (expected lines "
                                f"'<instance id> <label>', from semanticsXX.zip)")
    out: Dict[int, str] = {}
    first = True
    text = read_text(path, "lines '<instance id> <label>'")
    for lineno, raw in enumerate(text.splitlines(), 1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if "," in line:
            fields = [f.strip() for f in line.split(",")]
        elif "\t" in line:
            fields = [f.strip() for f in line.split("\t")]
        else:
            fields = line.split(None, 1)
        try:
            iid = int(fields[0])
        except ValueError:
            if first:  # a header line
                first = False
                continue
            raise DataFileError(f"{path}, line {lineno}: expected '<instance id> <label>' with an "
                                f"integer id, got {raw!r}") from None
        first = False
        if len(fields) < 2 or not fields[1].strip():
            raise DataFileError(f"{path}, line {lineno}: instance {iid} has no label (expected "
                                f"'<instance id> <label>')")
        out[iid] = fields[1].strip().lower()
    return out


def boxes_from_instances(mask: np.ndarray, labels: Mapping[int, str],
                         class_names: Sequence[str], drop: Iterable[str] = NULL_LABELS,
                         min_pixels: int = 1) -> Detections:
    """Tight boxes of the labelled instances of an instance mask.

    Args:
        mask: integer ``[H, W]`` instance ids (0 = none).
        labels: instance id → label (ids missing here are ignored).
        class_names: the class vocabulary; a box's class id is its label's index
            here, and labels not in it are ignored.
        drop: labels never made into boxes (default: wall, ceiling, floor).
        min_pixels: instances with fewer pixels are ignored.

    Returns:
        :class:`Detections` sorted by instance id, boxes ``cx, cy, w, h``
        normalised by the mask size (a box spans whole pixels), scores 1,
        ``image_size`` the mask's ``(W, H)``.
    """
    mask = np.asarray(mask)
    if mask.ndim != 2 or mask.dtype.kind not in "iu":
        raise ValueError(f"boxes_from_instances: expected an integer [H, W] mask, got "
                         f"{mask.dtype} {list(mask.shape)}")
    h, w = mask.shape
    vocab = {name: i for i, name in enumerate(class_names)}
    dropped = {d.lower() for d in drop}
    ids = mask.ravel().astype(np.int64)
    order = np.argsort(ids, kind="stable")
    sorted_ids = ids[order]
    uniq, start, counts = np.unique(sorted_ids, return_index=True, return_counts=True)
    ys, xs = np.divmod(order, w)
    x_min = np.minimum.reduceat(xs, start)
    x_max = np.maximum.reduceat(xs, start)
    y_min = np.minimum.reduceat(ys, start)
    y_max = np.maximum.reduceat(ys, start)
    boxes, cls, names = [], [], []
    for k, iid in enumerate(uniq.tolist()):
        label = labels.get(iid)
        if iid == 0 or label is None or label in dropped or label not in vocab:
            continue
        if counts[k] < min_pixels:
            continue
        x1, x2 = x_min[k], x_max[k] + 1
        y1, y2 = y_min[k], y_max[k] + 1
        boxes.append([(x1 + x2) / 2 / w, (y1 + y2) / 2 / h, (x2 - x1) / w, (y2 - y1) / h])
        cls.append(vocab[label])
        names.append(label)
    return Detections(np.asarray(boxes, np.float32).reshape(-1, 4), np.asarray(cls, np.int64),
                      np.ones(len(cls), np.float32), names, (w, h))


def read_instance_mask(path: PathLike) -> np.ndarray:
    """Read a ``frame-*.instances.png`` as an integer ``[H, W]`` array.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file, when it cannot be decoded or holds several
            channels that differ.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"RIO10 instance mask not found: {path} (expected a "
                                f"single-channel PNG of instance ids, from semanticsXX.zip)")
    with reading(path, "an image (instance mask)", cv2.error):
        m = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if m is None:
        raise DataFileError(f"{path}: could not be decoded as an image (instance mask)")
    if m.ndim == 3:
        if m.shape[2] >= 3 and np.array_equal(m[..., 0], m[..., 1]) and \
                np.array_equal(m[..., 1], m[..., 2]):
            m = m[..., 0]
        else:
            raise DataFileError(f"{path}: expected a single-channel instance-id mask, got "
                                f"{m.shape[2]} channels with different values")
    return m


class RIO10(RelocDataset):
    r"""A RIO10 scene: training sequence ``seqXX_01`` or validation ``seqXX_02``.

    Args:
        root (str or Path): folder holding ``seq01`` ... ``seq10``.
        scene (str or int): ``"seq01"`` ... ``"seq10"`` (or the number).
        split (str): ``"train"`` (``seqXX_01``) or ``"val"`` (``seqXX_02``).
        intrinsics (str or Path, optional): the benchmark's ``intrinsics.txt``.
            (default: ``<root>/intrinsics.txt``; read when first needed)
        detections (str): the base's modes, or ``"instances"``: boxes from the
            instance masks (see :func:`boxes_from_instances`).
        class_names (list of str, optional): class vocabulary of the instance-mask
            detections. (default: the sorted labels of the ``instances.txt`` files
            of all of the scene's sequences on disk, minus ``drop_labels``, so train
            and val agree)
        drop_labels (list of str): labels left out of the instance-mask detections.
            (default: wall, ceiling, floor)
        min_instance_pixels (int): smaller instances make no box. (default: 1)
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`.

    When no ``pose_stats.txt`` is in ``<root>/seqXX``, translations are normalised
    by the mean / std of the training sequence's poses (computed, not written).

    Attributes (besides the base's):
        depth_paths: ``frame-NNNNNN.rendered.depth.png`` of each frame.
        frame_ids: frame number of each frame.
        skipped_frames: ``(sequence, frame id)`` of the frames dropped for
            non-finite poses.
    """

    name: ClassVar[str] = "RIO10"
    splits: ClassVar[Tuple[str, ...]] = ("train", "val")
    image_description: ClassVar[str] = "a JPEG, 540x960 portrait, from the seqXX.zip download"
    extra_detection_modes: ClassVar[Tuple[str, ...]] = ("instances",)

    def __init__(self, root: PathLike, scene: Union[str, int], split: str = "train", *,
                 intrinsics: Optional[PathLike] = None,
                 class_names: Optional[Sequence[str]] = None,
                 drop_labels: Sequence[str] = NULL_LABELS, min_instance_pixels: int = 1,
                 **kwargs):
        self.intrinsics_path = Path(intrinsics) if intrinsics is not None else \
            Path(root) / "intrinsics.txt"
        if intrinsics is not None and not self.intrinsics_path.is_file():
            raise FileNotFoundError(f"RIO10 intrinsics file not found: {self.intrinsics_path} "
                                    f"(expected lines 'seqXX_YY fx fy cx cy')")
        self._intrinsics: Optional[Dict[str, Tuple[float, float, float, float]]] = None
        self._given_class_names = None if class_names is None else list(class_names)
        self._class_names: Optional[List[str]] = self._given_class_names
        self.drop_labels = tuple(d.lower() for d in drop_labels)
        self.min_instance_pixels = int(min_instance_pixels)
        self._labels_cache: Dict[str, Dict[int, str]] = {}
        super().__init__(root, scene_name(scene), split, **kwargs)

    # ---------------------------------------------------------------- index
    def _root_contents(self) -> str:
        return "the scene folders seq01 ... seq10 and intrinsics.txt"

    @property
    def scene_dir(self) -> Path:
        return self.root / self.scene

    def sequence_name(self, split: Optional[str] = None) -> str:
        """``seqXX_01`` for train, ``seqXX_02`` for val."""
        return f"{self.scene}_{_SPLIT_SEQ[split or self.split]:02d}"

    def _read_sequence(self, seq: str, warn: bool = True):
        seq_dir = self.scene_dir / seq
        if not seq_dir.is_dir():
            raise FileNotFoundError(f"RIO10 sequence folder not found: {seq_dir} (expected "
                                    f"frame-NNNNNN.color.jpg / .pose.txt files, from "
                                    f"{self.scene}.zip unpacked into {self.scene_dir})")
        frames = sorted((int(m.group(1)), p.name) for p in seq_dir.iterdir()
                        if (m := _FRAME.match(p.name)))
        if not frames:
            raise FileNotFoundError(f"RIO10: no frame-NNNNNN.color.jpg images in {seq_dir}")
        images, poses, fids, skipped = [], [], [], []
        for fid, fname in frames:
            stem = fname[: -len(".color.jpg")]
            pose = read_pose_file(seq_dir / f"{stem}.pose.txt")
            if not np.all(np.isfinite(pose)):
                skipped.append(stem)
                continue
            images.append(str(seq_dir / fname))
            poses.append(pose)
            fids.append(fid)
        if skipped and warn:
            shown = ", ".join(skipped[:20]) + (" ..." if len(skipped) > 20 else "")
            warnings.warn(f"RIO10 {seq}: skipped {len(skipped)} frame(s) whose pose holds "
                          f"INF/NaN: {shown}", PoseWarning, stacklevel=4)
        poses_arr = np.stack(poses) if poses else np.zeros((0, 4, 4))
        return images, poses_arr, fids, skipped

    def _index(self) -> FrameIndex:
        if not self.scene_dir.is_dir():
            raise FileNotFoundError(f"RIO10 scene folder not found: {self.scene_dir} (expected "
                                    f"{self.scene}_01 / {self.scene}_02 folders from "
                                    f"{self.scene}.zip)")
        seq = self.sequence_name()
        images, poses, fids, skipped = self._read_sequence(seq)
        self.frame_ids: List[int] = fids
        self.skipped_frames: List[Tuple[str, int]] = [(seq, int(s.split("-")[1]))
                                                      for s in skipped]
        depths = [p[: -len(".color.jpg")] + ".rendered.depth.png" for p in images]
        return FrameIndex(images, poses, [seq] * len(images), depth_paths=depths)

    def default_pose_stats(self):
        from ..stats import compute_pose_stats

        if self.split == self.splits[0]:
            poses = self.poses
        else:
            _, poses, _, _ = self._read_sequence(self.sequence_name(self.splits[0]), warn=False)
        if len(poses) == 0:
            raise ValueError(f"RIO10 {self.scene}: no valid training poses to normalise with "
                             f"(and no {self.pose_stats_path})")
        return compute_pose_stats(poses)

    # ---------------------------------------------------------------- intrinsics
    def intrinsics(self, index: int) -> np.ndarray:
        """``[3, 3]`` camera matrix of frame ``index`` in pixels of its colour image,
        from the sequence's line of ``intrinsics.txt``."""
        if self._intrinsics is None:
            self._intrinsics = read_intrinsics(self.intrinsics_path)
        seq = self.sequences[index]
        if seq not in self._intrinsics:
            raise KeyError(f"{self.intrinsics_path}: no line for sequence {seq!r} (expected "
                           f"'{seq} fx fy cx cy')")
        fx, fy, cx, cy = self._intrinsics[seq]
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)

    # ---------------------------------------------------------------- instance detections
    def _labels_path(self, seq: str) -> Path:
        p = self.scene_dir / seq / "instances.txt"
        if not p.is_file() and (self.scene_dir / "instances.txt").is_file():
            return self.scene_dir / "instances.txt"
        return p

    def instance_labels(self, seq: str) -> Dict[int, str]:
        """``{instance id: label}`` of a sequence's ``instances.txt``."""
        if seq not in self._labels_cache:
            self._labels_cache[seq] = read_instance_labels(self._labels_path(seq))
        return self._labels_cache[seq]

    @property
    def class_names(self) -> List[str]:
        """Class vocabulary of the instance-mask detections."""
        if self._class_names is None:
            labels = set()
            seqs = sorted(p.name for p in self.scene_dir.iterdir()
                          if p.is_dir() and p.name.startswith(self.scene + "_"))
            for seq in seqs:
                if self._labels_path(seq).is_file():
                    labels.update(self.instance_labels(seq).values())
            if not labels:
                raise FileNotFoundError(f"RIO10 {self.scene}: no instances.txt in any sequence "
                                        f"folder of {self.scene_dir} (expected "
                                        f"{self._labels_path(self.sequence_name())})")
            self._class_names = sorted(labels - set(self.drop_labels))
        return self._class_names

    def instance_mask_path(self, index: int) -> str:
        return self.image_paths[index][: -len(".color.jpg")] + ".instances.png"

    def instance_detections(self, index: int) -> Detections:
        """Boxes of frame ``index`` from its instance mask (normalised, so valid for
        the colour image whatever the mask's resolution)."""
        mask = read_instance_mask(self.instance_mask_path(index))
        return boxes_from_instances(mask, self.instance_labels(self.sequences[index]),
                                    self.class_names, self.drop_labels,
                                    self.min_instance_pixels)

    def detections_of(self, index: int, image_size: Tuple[int, int]) -> Detections:
        if self.detections != "instances":
            return super().detections_of(index, image_size)
        det = self.instance_detections(index)
        return Detections(det.boxes, det.class_ids, det.scores, det.class_names, image_size)

    def export_instance_detections(self, overwrite: bool = False,
                                   progress: bool = False) -> int:
        """Write each frame's instance-mask boxes as ``<seq>.npz/<frame>.npz`` (the
        layout ``detections="optional"`` reads). Existing files are kept unless
        ``overwrite``. Returns the number of files written."""
        it = range(len(self))
        if progress:
            from tqdm import tqdm

            it = tqdm(it, desc=f"RIO10 {self.sequence_name()} boxes", unit="img")
        n = 0
        for i in it:
            out = Path(self.detection_paths[i])
            if out.exists() and not overwrite:
                continue
            save_npz(out, self.instance_detections(i))  # pixels of the mask; it records its size
            n += 1
        return n


__all__ = ["RIO10", "PoseWarning", "NULL_LABELS", "scene_name", "read_intrinsics",
           "read_instance_labels", "read_instance_mask", "boxes_from_instances"]
