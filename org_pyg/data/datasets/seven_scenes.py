r"""Microsoft 7-Scenes, read from the official download unchanged.

Layout (each ``<scene>.zip`` and its ``seq-XX.zip`` files unpacked in place)::

    <root>/<scene>/TrainSplit.txt       lines "sequence1", "sequence2", ...
    <root>/<scene>/TestSplit.txt
    <root>/<scene>/seq-01/frame-000000.color.png   640x480 RGB (.color.jpg is read too)
                         /frame-000000.depth.png   uint16 mm, 65535 = invalid
                         /frame-000000.pose.txt    4x4 camera-to-world, metres
    <root>/<scene>/intrinsics.txt       optional: "fx fy cx cy" of the colour images

The RGB camera is 7-Scenes' (focal 525 px, principal point at the centre) unless the
scene folder holds ``intrinsics.txt``: one line of four numbers ``fx fy cx cy`` in
pixels of the stored colour image (``#`` starts a comment), for a scene of one's own
written in this layout.

Detections (optional) live beside each sequence folder:
``<root>/<scene>/seq-01.npz/frame-000000.color.npz``.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import ClassVar, Dict, List, Tuple

import numpy as np

from ..._errors import DataFileError
from .._files import read_text
from ..stats import PoseStats
from .common import FrameIndex, RelocDataset, read_pose_file

SCENES: Tuple[str, ...] = ("chess", "fire", "heads", "office", "pumpkin", "redkitchen",
                           "stairs")

#: The official splits (sequence numbers), for reference and for fixtures.
SPLITS: Dict[str, Dict[str, Tuple[int, ...]]] = {
    "chess": {"train": (1, 2, 4, 6), "test": (3, 5)},
    "fire": {"train": (1, 2), "test": (3, 4)},
    "heads": {"train": (2,), "test": (1,)},
    "office": {"train": (1, 3, 4, 5, 8, 10), "test": (2, 6, 7, 9)},
    "pumpkin": {"train": (2, 3, 6, 8), "test": (1, 7)},
    "redkitchen": {"train": (1, 2, 5, 7, 8, 11, 13), "test": (3, 4, 6, 12, 14)},
    "stairs": {"train": (2, 3, 5, 6), "test": (1, 4)},
}

#: RGB camera intrinsics (fx, fy, cx, cy) in pixels of the 640x480 colour image.
INTRINSICS = (525.0, 525.0, 320.0, 240.0)

# The synthetic scene adds two test splits in the same layout (a real 7-Scenes
# scene has no such files: asking for them names the missing file).
_SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt",
                "in_distribution": "InDistributionSplit.txt", "shifted": "ShiftedSplit.txt"}
_SEQ_LINE = re.compile(r"^sequence\s*0*(\d+)$", re.IGNORECASE)
_FRAME = re.compile(r"^(frame-(\d+))\.color\.(png|jpg)$")
#: Optional camera of a scene in this layout: one line "fx fy cx cy" (pixels).
INTRINSICS_FILE = "intrinsics.txt"


def read_split_file(path: Path) -> List[str]:
    """Sequence folder names of a ``TrainSplit.txt`` / ``TestSplit.txt``.

    Each non-empty line is ``sequenceN``; it names the folder ``seq-0N``
    (two digits at least).

    Raises:
        FileNotFoundError: no such file.
        DataFileError: naming the file (and line), for text that is not UTF-8, a
            line that is not ``sequenceN`` or no line at all.
    """
    if not path.is_file():
        raise FileNotFoundError(f"7-Scenes split file not found: {path} (expected lines "
                                f"'sequence1', 'sequence2', ... naming the seq-XX folders)")
    seqs = []
    text = read_text(path, "lines 'sequence1', 'sequence2', ...")
    for lineno, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line:
            continue
        m = _SEQ_LINE.match(line)
        if m is None:
            raise DataFileError(f"{path}, line {lineno}: expected 'sequenceN', got {line!r}")
        seqs.append(f"seq-{int(m.group(1)):02d}")
    if not seqs:
        raise DataFileError(f"{path}: no sequences listed (expected lines 'sequenceN')")
    return seqs


class SevenScenes(RelocDataset):
    r"""A 7-Scenes scene, train or test split.

    Args:
        root (str or Path): folder holding the scene folders (``<root>/chess`` ...).
        scene (str): ``chess``, ``fire``, ``heads``, ``office``, ``pumpkin``,
            ``redkitchen`` or ``stairs`` (any folder with the same layout is read).
        split (str): ``"train"`` (``TrainSplit.txt``) or ``"test"``
            (``TestSplit.txt``); the synthetic scene also has ``"in_distribution"``
            (``InDistributionSplit.txt``) and ``"shifted"`` (``ShiftedSplit.txt``).
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`.

    Poses are normalised with mean 0, std 1 unless a ``pose_stats.txt`` is in the
    scene folder (the paper's convention). Frames are ordered by sequence as
    listed in the split file, then by frame number.

    Attributes (besides the base's):
        depth_paths: ``frame-XXXXXX.depth.png`` of each frame (uint16 millimetres,
            65535 invalid; they may not exist).
        frame_ids: frame number of each frame within its sequence.
    """

    name: ClassVar[str] = "7-Scenes"
    splits: ClassVar[Tuple[str, ...]] = tuple(_SPLIT_FILES)
    image_description: ClassVar[str] = "an RGB PNG, 640x480, from the seq-XX.zip download"

    def _root_contents(self) -> str:
        return "the scene folders (chess, fire, ...)"

    def _index(self) -> FrameIndex:
        scene_dir = self.root / self.scene
        if not scene_dir.is_dir():
            raise FileNotFoundError(f"7-Scenes scene folder not found: {scene_dir} (expected "
                                    f"one of {list(SCENES)} under {self.root}, holding "
                                    f"TrainSplit.txt, TestSplit.txt and seq-XX folders)")
        seqs = read_split_file(scene_dir / _SPLIT_FILES[self.split])
        images, poses, names, depths, frame_ids = [], [], [], [], []
        for seq in seqs:
            seq_dir = scene_dir / seq
            if not seq_dir.is_dir():
                raise FileNotFoundError(
                    f"7-Scenes sequence folder not found: {seq_dir} (listed in "
                    f"{_SPLIT_FILES[self.split]}; expected frame-XXXXXX.color.png / "
                    f".pose.txt files)")
            found = {}
            for p in seq_dir.iterdir():
                m = _FRAME.match(p.name)
                if m:
                    if int(m.group(2)) in found:
                        raise DataFileError(f"{seq_dir}: frame {m.group(1)} is there both as "
                                            f".color.png and .color.jpg; keep one of them")
                    found[int(m.group(2))] = (p.name, m.group(1))
            frames = sorted(found.items())
            if not frames:
                raise FileNotFoundError(f"7-Scenes: no frame-XXXXXX.color.png (or .color.jpg) "
                                        f"images in {seq_dir}")
            for fid, (fname, stem) in frames:
                pose = read_pose_file(seq_dir / f"{stem}.pose.txt")
                if not np.all(np.isfinite(pose)):
                    raise DataFileError(f"{seq_dir / (stem + '.pose.txt')}: pose holds "
                                        f"non-finite values")
                images.append(str(seq_dir / fname))
                depths.append(str(seq_dir / f"{stem}.depth.png"))
                poses.append(pose)
                names.append(seq)
                frame_ids.append(fid)
        self.frame_ids: List[int] = frame_ids
        return FrameIndex(images, np.stack(poses), names, depth_paths=depths)

    def intrinsics(self, index: int = 0) -> np.ndarray:
        """``[3, 3]`` RGB camera matrix in pixels of the stored image, the same for
        every frame: from the scene's ``intrinsics.txt`` when there is one, else
        7-Scenes' (focal 525 px, principal point at the centre of 640x480)."""
        if "_intrinsics" not in self.__dict__:
            path = self.root / self.scene / INTRINSICS_FILE
            self._intrinsics = read_intrinsics_file(path) if path.is_file() else INTRINSICS
        fx, fy, cx, cy = self._intrinsics
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64)

    @classmethod
    def training_pose_stats(cls, dataset: RelocDataset) -> PoseStats:
        """7-Scenes keeps mean 0, std 1 (the paper's convention)."""
        return PoseStats.identity()


def read_intrinsics_file(path: Path) -> Tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` from a scene's ``intrinsics.txt``: one line of four
    numbers in pixels (blank lines and ``#`` comments ignored).

    Raises:
        DataFileError: naming the file, for anything else.
    """
    text = read_text(path, "one line 'fx fy cx cy' (the colour camera, pixels)")
    lines = [ln.split("#", 1)[0].strip() for ln in text.splitlines()]
    lines = [ln for ln in lines if ln]
    try:
        if len(lines) != 1:
            raise ValueError
        values = tuple(float(v) for v in lines[0].split())
        if len(values) != 4 or not all(np.isfinite(values)) or min(values[:2]) <= 0:
            raise ValueError
    except ValueError:
        raise DataFileError(f"{path}: expected one line 'fx fy cx cy' (four finite numbers "
                            f"in pixels, fx and fy > 0), got {lines[:2]!r}") from None
    return values


__all__ = ["SevenScenes", "SCENES", "SPLITS", "INTRINSICS", "INTRINSICS_FILE",
           "read_split_file", "read_intrinsics_file"]
