r"""Object detections of one image: the in-memory record, its ``.npz`` files and
its graph.

Inside the library a box is ``[cx, cy, w, h]``: centre and size normalised by the
image width (``cx``, ``w``) and height (``cy``, ``h``), so ``(0, 0)`` is the top-left
corner of the image and ``(1, 1)`` the bottom-right one.

On disk detections use the format of the paper's released code, one ``.npz`` per
image (see :func:`detection_path` for where it lives):

=============  ==========  ===================================================
key            shape       meaning
=============  ==========  ===================================================
``bbox``       ``(n, 5)``  ``[cy, cx, h, w, score]``, pixels of a 256×256 frame
``idx``        ``(n,)``    integer class index
``label_nm``   ``(n,)``    class name (str)
``image_size`` ``(2,)``    optional, ours: ``(width, height)`` in pixels of the
                           frame ``bbox`` refers to; when present it replaces
                           the 256×256 assumption
=============  ==========  ===================================================

An empty detection set has ``bbox`` of shape ``(0, 5)``.
"""
from __future__ import annotations

import os
import pathlib
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from typing import Optional, Sequence, Tuple, Type, Union

import numpy as np
import torch
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Data

from .._errors import DataFileError
from .._io import atomic_open
from ._files import one_line
from .records import BOX_COLUMNS, CLASS_COLUMN

PathLike = Union[str, os.PathLike]

#: Frame the authors' files refer to when they carry no ``image_size`` key.
AUTHORS_FRAME: Tuple[int, int] = (256, 256)

#: Keys an ``.npz`` detection file may hold.
NPZ_KEYS = ("bbox", "idx", "label_nm", "image_size")
_REQUIRED_KEYS = ("bbox", "idx", "label_nm")


class DetectionsWarning(UserWarning):
    """Something in a detection file was repaired on reading (e.g. boxes dropped)."""


def _image_size(value, where: str, name: str = "image_size",
                err: Type[Exception] = ValueError) -> Tuple[int, int]:
    arr = np.asarray(value)
    shown = " ".join(repr(value).split())  # an array's repr may span lines
    if arr.shape != (2,) or arr.dtype.kind not in "iuf":
        raise err(f"{where}: field {name!r} must be (width, height), two "
                  f"positive numbers; got {shown}")
    if arr.dtype.kind == "f" and not (np.all(np.isfinite(arr)) and np.all(arr == np.round(arr))):
        raise err(f"{where}: field {name!r} must hold whole pixel counts; got {shown}")
    w, h = int(arr[0]), int(arr[1])
    if w <= 0 or h <= 0:
        raise err(f"{where}: field {name!r} must be positive (width, height); "
                  f"got {(w, h)}")
    return w, h


def _names(value, where: str, name: str, err: Type[Exception] = ValueError) -> list:
    if isinstance(value, np.ndarray):
        if value.ndim != 1:
            raise err(f"{where}: field {name!r} must be a 1-d array of class "
                      f"names; got shape {value.shape}")
        if value.dtype.kind == "S":
            try:
                return [v.decode("utf-8") for v in value.tolist()]
            except UnicodeDecodeError:
                raise err(f"{where}: field {name!r} holds bytes that are not UTF-8 "
                          f"class names") from None
        if value.dtype.kind == "U" or (value.dtype.kind == "O" and value.size == 0):
            return [str(v) for v in value.tolist()]
        if value.dtype.kind == "O" and all(isinstance(v, str) for v in value.tolist()):
            return list(value.tolist())
        raise err(f"{where}: field {name!r} must hold strings; got dtype {value.dtype}")
    names = list(value)
    for v in names:
        if not isinstance(v, str):
            raise err(f"{where}: field {name!r} must hold strings; got {type(v).__name__} "
                      f"{v!r}")
    return names


def _validate(boxes, class_ids, scores, class_names, where: str,
              box_field: str = "boxes", id_field: str = "class_ids",
              score_field: str = "scores", name_field: str = "class_names",
              err: Type[Exception] = ValueError):
    """Coerce the four per-detection fields and check them; errors (``err``) name
    ``where`` and the field."""
    boxes = np.asarray(boxes)
    if boxes.ndim != 2 or boxes.shape[1] != 4:
        if boxes.size == 0:
            boxes = boxes.reshape(0, 4)
        else:
            raise err(f"{where}: field {box_field!r} must have shape (n, 4); "
                      f"got {boxes.shape}")
    if boxes.dtype.kind not in "iuf":
        raise err(f"{where}: field {box_field!r} must be numeric; got dtype {boxes.dtype}")
    boxes = boxes.astype(np.float32)
    n = boxes.shape[0]
    if not np.all(np.isfinite(boxes)):
        raise err(f"{where}: field {box_field!r} holds NaN or infinite values")
    if np.any(boxes[:, 2:] < 0):
        raise err(f"{where}: field {box_field!r} holds negative box sizes")

    class_ids = np.asarray(class_ids)
    if class_ids.size == 0:
        class_ids = class_ids.reshape(0)
    if class_ids.ndim != 1:
        raise err(f"{where}: field {id_field!r} must have shape (n,); got {class_ids.shape}")
    if class_ids.dtype.kind == "f":
        if not (np.all(np.isfinite(class_ids)) and np.all(class_ids == np.round(class_ids))):
            raise err(f"{where}: field {id_field!r} must hold integer class ids")
    elif class_ids.dtype.kind not in "iu":
        raise err(f"{where}: field {id_field!r} must hold integer class ids; "
                  f"got dtype {class_ids.dtype}")
    class_ids = class_ids.astype(np.int64)
    if np.any(class_ids < 0):
        raise err(f"{where}: field {id_field!r} holds negative class ids")

    scores = np.asarray(scores)
    if scores.size == 0:
        scores = scores.reshape(0)
    if scores.ndim != 1 or scores.dtype.kind not in "iuf":
        raise err(f"{where}: field {score_field!r} must be numeric of shape (n,); "
                  f"got {scores.dtype} {scores.shape}")
    scores = scores.astype(np.float32)
    if not np.all(np.isfinite(scores)):
        raise err(f"{where}: field {score_field!r} holds NaN or infinite values")

    class_names = _names(class_names, where, name_field, err)
    for fname, length in ((id_field, class_ids.shape[0]), (score_field, scores.shape[0]),
                          (name_field, len(class_names))):
        if length != n:
            raise err(f"{where}: field {fname!r} has {length} entries but "
                      f"{box_field!r} has {n} boxes (every box needs one)")
    return boxes, class_ids, scores, class_names


@dataclass(eq=False)
class Detections:
    r"""The detections of one image.

    Attributes:
        boxes (np.ndarray): float32 ``[n, 4]``, ``cx, cy, w, h`` normalised by the
            image width / height.
        class_ids (np.ndarray): int64 ``[n]``, class index of each detection.
        scores (np.ndarray): float32 ``[n]``, detector confidence.
        class_names (list of str): ``[n]``, name of each detection's class.
        image_size (tuple): ``(width, height)`` in pixels of the image the
            detections refer to.

    Fields are coerced to these dtypes on construction; inconsistent lengths,
    NaN / infinite values and negative sizes raise :class:`ValueError`. Two records
    are equal when all fields are exactly equal.
    """
    boxes: np.ndarray
    class_ids: np.ndarray
    scores: np.ndarray
    class_names: list = field(default_factory=list)
    image_size: Tuple[int, int] = AUTHORS_FRAME

    def __post_init__(self):
        self.boxes, self.class_ids, self.scores, self.class_names = _validate(
            self.boxes, self.class_ids, self.scores, self.class_names, "Detections")
        self.image_size = _image_size(self.image_size, "Detections")

    def __len__(self) -> int:
        return int(self.boxes.shape[0])

    def __eq__(self, other) -> bool:
        if not isinstance(other, Detections):
            return NotImplemented
        return (self.image_size == other.image_size and self.class_names == other.class_names
                and np.array_equal(self.boxes, other.boxes)
                and np.array_equal(self.class_ids, other.class_ids)
                and np.array_equal(self.scores, other.scores))

    __hash__ = None

    def above(self, min_score: float) -> "Detections":
        """The detections scoring at least ``min_score``, in the same order."""
        keep = self.scores >= min_score
        return Detections(self.boxes[keep], self.class_ids[keep], self.scores[keep],
                          [n for n, k in zip(self.class_names, keep) if k], self.image_size)

    @classmethod
    def empty(cls, image_size: Sequence[int] = AUTHORS_FRAME) -> "Detections":
        """No detections in an image of ``image_size = (width, height)`` pixels."""
        return cls(np.zeros((0, 4), np.float32), np.zeros(0, np.int64),
                   np.zeros(0, np.float32), [], tuple(image_size))

    def boxes_pixels(self, image_size: Optional[Sequence[int]] = None) -> np.ndarray:
        """Boxes ``[n, 4]`` as ``cx, cy, w, h`` in pixels of ``image_size``
        (default: :attr:`image_size`)."""
        w, h = self.image_size if image_size is None else _image_size(image_size, "boxes_pixels")
        return self.boxes * np.array([w, h, w, h], np.float32)

    def to_data(self) -> Data:
        r"""The detections as a graph without edges.

        Returns a :class:`~torch_geometric.data.Data` with

        * ``x``: float32 ``[n, 5]`` = ``cx, cy, w, h, class_id`` (boxes normalised,
          class id as a number);
        * ``score``: float32 ``[n]``;
        * ``class_names``: list of ``n`` str;
        * ``image_size``: ``(width, height)`` tuple (graph-level; batches keep one
          tuple per graph);
        * ``num_nodes`` = ``n``, set explicitly so that empty graphs batch.

        Note: PyG's ``Data.subgraph`` takes any list or tuple whose length equals
        the node count for a node attribute, ``image_size`` included when
        ``n == 2``; select nodes with :func:`org_pyg.data.transforms.select_nodes`.
        """
        x = np.concatenate([self.boxes, self.class_ids[:, None].astype(np.float32)], axis=1)
        return Data(x=torch.from_numpy(np.ascontiguousarray(x, np.float32)),
                    score=torch.from_numpy(self.scores.copy()),
                    class_names=list(self.class_names), image_size=tuple(self.image_size),
                    num_nodes=len(self))

    @classmethod
    def from_data(cls, data: Data) -> "Detections":
        """Inverse of :meth:`to_data` (scores default to 1 when the graph has none;
        class names to ``str(class_id)``)."""
        x = data.x.detach().cpu().numpy() if data.x is not None else np.zeros((0, 5), np.float32)
        n = x.shape[0]
        score = getattr(data, "score", None)
        scores = np.ones(n, np.float32) if score is None else score.detach().cpu().numpy()
        ids = np.round(x[:, CLASS_COLUMN]).astype(np.int64)
        names = getattr(data, "class_names", None)
        if names is None:
            names = [str(i) for i in ids.tolist()]
        size = getattr(data, "image_size", None)
        return cls(x[:, BOX_COLUMNS], ids, scores, list(names),
                   AUTHORS_FRAME if size is None else tuple(size))


def detection_path(image_path: PathLike) -> pathlib.Path:
    """Where the detections of an image live: a sibling folder named after the
    image's folder with ``.npz`` appended, holding ``<name>.npz`` where ``<name>``
    is the file name without its last suffix.

    ``scene/seq-01/frame-000123.color.png`` → ``scene/seq-01.npz/frame-000123.color.npz``.
    """
    p = pathlib.Path(image_path)
    folder = p.parent
    if folder.name == "":
        folder = folder.absolute()
    if folder.name == "" or p.stem == "":
        raise ValueError(f"{image_path}: an image path needs a file name inside a folder")
    return folder.parent / (folder.name + ".npz") / (p.stem + ".npz")


def _clip(boxes: np.ndarray, where: str):
    """Clip normalised ``cx, cy, w, h`` boxes to the unit square; return them and
    the mask of boxes kept (those overlapping the image)."""
    x1 = boxes[:, 0] - boxes[:, 2] / 2
    x2 = boxes[:, 0] + boxes[:, 2] / 2
    y1 = boxes[:, 1] - boxes[:, 3] / 2
    y2 = boxes[:, 1] + boxes[:, 3] / 2
    keep = (x2 > 0) & (x1 < 1) & (y2 > 0) & (y1 < 1)
    x1, x2 = np.clip(x1, 0, 1), np.clip(x2, 0, 1)
    y1, y2 = np.clip(y1, 0, 1), np.clip(y2, 0, 1)
    out = np.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], axis=1)
    return out.astype(np.float32), keep


def _member(npz, key: str, where: str) -> np.ndarray:
    """The array ``key`` of an open archive; DataFileError naming the file and the
    field for a corrupt, pickled or unreadable member."""
    try:
        return npz[key]
    except ValueError as exc:  # object arrays need pickle; a bad .npy header
        if "pickle" not in str(exc):
            raise DataFileError(f"{where}: not an npz archive (a corrupt member, field "
                                f"{key!r}: {one_line(exc)})") from exc
        raise DataFileError(f"{where}: field {key!r} is a pickled object array, which is "
                            f"not read; store class names as a str array "
                            f"({one_line(exc)})") from exc
    # zipfile raises NotImplementedError for an unknown compression method and
    # RuntimeError for a member flagged as encrypted; a damaged shape may not fit
    except (zipfile.BadZipFile, zlib.error, EOFError, OSError, NotImplementedError,
            RuntimeError, MemoryError, OverflowError) as exc:
        raise DataFileError(f"{where}: not an npz archive (a truncated or corrupt zip, "
                            f"field {key!r}: {one_line(exc)})") from exc


def load_npz(path: PathLike, image_size: Optional[Sequence[int]] = None) -> Detections:
    """Read a detection file in the authors' format (see the module docstring).

    Pixel boxes are normalised by the frame they refer to: the file's
    ``image_size`` key when present, else 256×256. Boxes partly outside that frame
    are clipped to it; boxes entirely outside are dropped with a
    :class:`DetectionsWarning` that names the file and how many.

    Args:
        path: the ``.npz`` file.
        image_size: ``(width, height)`` in pixels of the real image, recorded on the
            result (boxes are normalised, so this only says which image they
            describe). Default: the file's ``image_size`` key, else ``(256, 256)``.

    Raises:
        FileNotFoundError: no such file.
        DataFileError: (a ValueError) naming the file and the field, for a file
            that is not an npz archive or is corrupt, missing or unknown keys,
            wrong shapes or dtypes, NaN / infinite values, negative sizes, or
            class ids and names whose lengths differ from the boxes'.
    """
    path = pathlib.Path(path)
    where = str(path)
    if not path.is_file():
        raise FileNotFoundError(f"{where}: no detection file (expected an .npz with keys "
                                f"{', '.join(_REQUIRED_KEYS)})")
    with open(path, "rb") as f:
        head = f.read(6)
    if head.startswith(b"\x93NUMPY"):
        raise DataFileError(f"{where}: not an npz archive (a single array was stored, "
                            f"as np.save writes)")
    if not head.startswith(b"PK"):
        what = "the file is empty" if not head else "no zip header; a text or other file?"
        raise DataFileError(f"{where}: not an npz archive ({what})")
    try:
        npz = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DataFileError(f"{where}: not an npz archive (a truncated or corrupt zip: "
                            f"{one_line(exc)})") from exc
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise DataFileError(f"{where}: not an npz archive (a single array was stored)")
    with npz:
        keys = list(npz.files)
        unknown = sorted(set(keys) - set(NPZ_KEYS))
        if unknown:
            raise DataFileError(f"{where}: unknown field(s) {unknown}; a detection file "
                                f"holds {', '.join(NPZ_KEYS)}")
        missing = [k for k in _REQUIRED_KEYS if k not in keys]
        if missing:
            raise DataFileError(f"{where}: missing field(s) {missing}; a detection file "
                                f"holds {', '.join(_REQUIRED_KEYS)} (and optionally "
                                f"image_size)")
        arrays = {k: _member(npz, k, where) for k in keys}

    frame = (_image_size(arrays["image_size"], where, err=DataFileError)
             if "image_size" in arrays else AUTHORS_FRAME)
    bbox = arrays["bbox"]
    if bbox.ndim != 2 or bbox.shape[1] != 5:
        raise DataFileError(f"{where}: field 'bbox' must have shape (n, 5) = [cy, cx, h, w, "
                            f"score]; got {bbox.shape}")
    if bbox.dtype.kind not in "iuf":
        raise DataFileError(f"{where}: field 'bbox' must be numeric; got dtype {bbox.dtype}")
    bbox = bbox.astype(np.float64)
    if not np.all(np.isfinite(bbox)):
        raise DataFileError(f"{where}: field 'bbox' holds NaN or infinite values")
    if np.any(bbox[:, 2:4] < 0):
        raise DataFileError(f"{where}: field 'bbox' holds negative box sizes (columns h, w)")
    fw, fh = frame
    boxes = np.stack([bbox[:, 1] / fw, bbox[:, 0] / fh, bbox[:, 3] / fw, bbox[:, 2] / fh], axis=1)
    boxes, class_ids, scores, class_names = _validate(
        boxes, arrays["idx"], bbox[:, 4], arrays["label_nm"], where,
        box_field="bbox", id_field="idx", score_field="bbox", name_field="label_nm",
        err=DataFileError)

    boxes, keep = _clip(boxes, where)
    if not keep.all():
        dropped = int((~keep).sum())
        warnings.warn(f"{where}: dropped {dropped} of {len(keep)} boxes lying entirely "
                      f"outside the {fw}x{fh} frame", DetectionsWarning, stacklevel=2)
        boxes, class_ids, scores = boxes[keep], class_ids[keep], scores[keep]
        class_names = [n for n, k in zip(class_names, keep.tolist()) if k]
    size = frame if image_size is None else _image_size(image_size, where, "image_size argument")
    return Detections(boxes, class_ids, scores, class_names, size)


def save_npz(path: PathLike, det: Detections) -> None:
    """Write ``det`` in the authors' format plus our ``image_size`` key.

    ``bbox`` holds ``[cy, cx, h, w, score]`` in pixels of ``det.image_size`` (which
    the ``image_size`` key records), ``idx`` the class ids, ``label_nm`` the names.
    Parent folders are created; the file is written to a temporary name in the same
    folder and renamed, so a reader never sees a partial file.
    """
    path = pathlib.Path(path)
    w, h = det.image_size
    b = det.boxes.astype(np.float64)
    bbox = np.stack([b[:, 1] * h, b[:, 0] * w, b[:, 3] * h, b[:, 2] * w,
                     det.scores.astype(np.float64)], axis=1).astype(np.float32).reshape(-1, 5)
    names = np.array(list(det.class_names), dtype=str).reshape(-1)
    if names.size == 0:
        names = np.zeros(0, dtype="<U1")
    with atomic_open(path, "wb") as f:  # creates the parent folders
        np.savez(f, bbox=bbox, idx=det.class_ids.astype(np.int64), label_nm=names,
                 image_size=np.array([w, h], np.int64))
