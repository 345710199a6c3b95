r"""Object detection with torchvision's FCOS, producing :class:`~org_pyg.data.Detections`.

The detector is torchvision's FCOS built without any weights; its weights come
from a local file only and nothing is downloaded: a detector trained by
``org-pyg train-detector`` (whose file records its architecture and class names,
:mod:`.model`), or a ``fcos_resnet50_fpn`` state dict (a detector trained
elsewhere, or the COCO weights a user already has). Any
other torchvision-style detection model (``model(list of [3, H, W]) → list of
{"boxes" xyxy pixels, "labels", "scores"}``) can be passed in instead.

Outputs are filtered by score and by class (names, or the presets in
:data:`CLASS_PRESETS`), clipped to the image (boxes left with no area are dropped)
and converted to normalised ``cx, cy, w, h`` boxes of the input image.
"""
from __future__ import annotations

import os
import pathlib
import pickle
from typing import Callable, Iterable, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from .._device import resolve_device
from ..data.detections import Detections, detection_path, save_npz
from .model import build_detector, fit_message, is_detector_file, read_detector_file

PathLike = Union[str, os.PathLike]

#: COCO class names indexed by the label ids of torchvision's COCO detectors
#: (91 entries: 0 is the background, ``"N/A"`` marks ids unused in COCO 2017).
COCO_CATEGORIES: Tuple[str, ...] = (
    "__background__", "person", "bicycle", "car", "motorcycle", "airplane", "bus", "train",
    "truck", "boat", "traffic light", "fire hydrant", "N/A", "stop sign", "parking meter",
    "bench", "bird", "cat", "dog", "horse", "sheep", "cow", "elephant", "bear", "zebra",
    "giraffe", "N/A", "backpack", "umbrella", "N/A", "N/A", "handbag", "tie", "suitcase",
    "frisbee", "skis", "snowboard", "sports ball", "kite", "baseball bat", "baseball glove",
    "skateboard", "surfboard", "tennis racket", "bottle", "N/A", "wine glass", "cup", "fork",
    "knife", "spoon", "bowl", "banana", "apple", "sandwich", "orange", "broccoli", "carrot",
    "hot dog", "pizza", "donut", "cake", "chair", "couch", "potted plant", "bed", "N/A",
    "dining table", "N/A", "N/A", "toilet", "N/A", "tv", "laptop", "mouse", "remote",
    "keyboard", "cell phone", "microwave", "oven", "toaster", "sink", "refrigerator", "N/A",
    "book", "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)

#: Label names that are never reported (background and unused ids).
UNNAMED = frozenset({"__background__", "N/A", ""})

#: Static classes used for RobotCar in the paper (detector trained on street scenes).
OUTDOOR_STATIC = ("building", "street_lamp", "traffic_light", "street_sign", "bench",
                  "postbox", "trunk")
#: COCO classes of the supercategories furniture, electronic, appliance and indoor:
#: objects that stay put in indoor scenes. (Our choice; the paper used every class of
#: its COCO detector on 7-Scenes.)
INDOOR_STATIC = (
    "chair", "couch", "potted plant", "bed", "dining table", "toilet",
    "tv", "laptop", "mouse", "remote", "keyboard", "cell phone",
    "microwave", "oven", "toaster", "sink", "refrigerator",
    "book", "clock", "vase", "scissors", "teddy bear", "hair drier", "toothbrush",
)
#: Classes that move: COCO's person, vehicle and animal supercategories, plus
#: ``rider`` of street-scene label sets.
DYNAMIC = (
    "person", "rider", "bicycle", "car", "motorcycle", "airplane", "bus", "train", "truck",
    "boat", "bird", "cat", "dog", "horse", "sheep", "cow", "elephant", "bear", "zebra",
    "giraffe",
)
CLASS_PRESETS = {"outdoor_static": OUTDOOR_STATIC, "indoor_static": INDOOR_STATIC,
                 "dynamic": DYNAMIC}

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")
_CLS_KEY = "head.classification_head.cls_logits.weight"


def canonical(name: str) -> str:
    """Class name for matching: lower case, spaces and hyphens as underscores
    (``"Traffic light"`` and ``"traffic_light"`` match)."""
    return name.strip().lower().replace(" ", "_").replace("-", "_")


def resolve_classes(spec: Union[None, str, Iterable[str]]) -> Optional[frozenset]:
    """Canonical names of a class filter: ``None``, a preset name from
    :data:`CLASS_PRESETS`, comma-separated names, or an iterable of names and presets."""
    if spec is None:
        return None
    items = spec.split(",") if isinstance(spec, str) else list(spec)
    out = set()
    for item in items:
        item = item.strip()
        if not item:
            continue
        out.update(canonical(c) for c in CLASS_PRESETS.get(item, (item,)))
    return frozenset(out)


def read_class_names(path: PathLike) -> List[str]:
    """Class names from a text file, one per line, line ``i`` naming class id ``i``
    (blank lines and ``#`` comments are skipped)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no class-name file (expected one name per line)")
    names = [ln.split("#", 1)[0].strip() for ln in path.read_text().splitlines()]
    names = [n for n in names if n]
    if not names:
        raise ValueError(f"{path}: no class names found (expected one name per line)")
    return names


#: How an org-pyg training checkpoint begins (``org_pyg.train.checkpoint.MAGIC``; not
#: imported, as ``detect`` sits below ``train``).
_TRAINING_CHECKPOINT = b"org_pyg-checkpoint "


def _read_weights(path: pathlib.Path):
    """The object in a weights file, read with the weights-only loader."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no weights file (expected a local FCOS state dict "
                                f"or a detector trained by org-pyg train-detector; nothing "
                                f"is downloaded)")
    with open(path, "rb") as f:
        head = f.read(len(_TRAINING_CHECKPOINT))
    if head == _TRAINING_CHECKPOINT:
        raise ValueError(f"{path}: a training checkpoint written by org-pyg train, "
                         f"not an FCOS state dict; --weights / weights= takes "
                         f"fcos_resnet50_fpn weights saved with torch.save(model.state_dict()) "
                         f"or the detector.pt of org-pyg train-detector")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise ValueError(f"{path}: the weights file holds objects other than tensors, which "
                         f"are not loaded; save the FCOS model's state_dict() with "
                         f"torch.save") from exc
    except Exception as exc:
        detail = next((ln.strip() for ln in str(exc).splitlines() if ln.strip()), "")
        detail = f": {type(exc).__name__}: {detail}" if detail else f": {type(exc).__name__}"
        raise ValueError(f"{path}: not a torch file (expected an FCOS state dict saved with "
                         f"torch.save{detail})") from exc


def _state_dict(path: pathlib.Path, obj=None) -> dict:
    obj = _read_weights(path) if obj is None else obj
    for key in ("model", "state_dict"):
        if isinstance(obj, dict) and key in obj and isinstance(obj[key], dict):
            obj = obj[key]
    if not isinstance(obj, dict) or not all(isinstance(v, Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected a state dict of tensors (or a checkpoint with a "
                         f"'model' / 'state_dict' entry)")
    if obj and all(k.startswith("module.") for k in obj):
        obj = {k[len("module."):]: v for k, v in obj.items()}
    return obj


def _num_classes_in(state: dict, path: pathlib.Path) -> int:
    if _CLS_KEY not in state:
        raise ValueError(f"{path}: field {_CLS_KEY!r} missing; not an fcos_resnet50_fpn "
                         f"state dict")
    return int(state[_CLS_KEY].shape[0])


#: FCOS keyword arguments → the keys of a trained detector's architecture they set.
_INFERENCE_KEYS = {"min_size": "min_size", "max_size": "max_size",
                   "score_thresh": "score_threshold", "nms_thresh": "nms_threshold",
                   "detections_per_img": "detections_per_img"}


def load_fcos(weights: PathLike, num_classes: Optional[int] = None, **kwargs):
    r"""Like :func:`build_fcos`, and also returns the class names a trained
    detector file stores: ``(model, class_names or None, architecture or None)``."""
    path = pathlib.Path(weights)
    obj = _read_weights(path)
    if is_detector_file(obj):
        state, names, arch = read_detector_file(obj, path)
        if num_classes is not None and int(num_classes) != arch["num_classes"]:
            raise ValueError(f"{path}: the weights hold a {arch['num_classes']}-class head but "
                             f"num_classes={num_classes} was asked for")
        unknown = sorted(set(kwargs) - set(_INFERENCE_KEYS))
        if unknown:
            raise ValueError(f"{path}: a trained detector takes only "
                             f"{sorted(_INFERENCE_KEYS)}; got {unknown[0]!r}")
        arch.update({_INFERENCE_KEYS[k]: v for k, v in kwargs.items() if v is not None})
        model = build_detector(arch)
        parts = fit_message(model, state)
        if parts:
            raise ValueError(f"{path}: the weights do not fit the architecture they "
                             f"record: " + "; ".join(parts))
        model.load_state_dict(state)
        return model, names, arch
    return _build_stock(path, _state_dict(path, obj), num_classes, **kwargs), None, None


def build_fcos(weights: PathLike, num_classes: Optional[int] = None, **kwargs):
    r"""An FCOS detector with weights read from the local file ``weights``.

    Args:
        weights: a detector trained by ``org-pyg train-detector`` (its
            ``detector.pt``, which records its architecture and class names, see
            :mod:`org_pyg.detect.model`), or a ``fcos_resnet50_fpn`` state dict
            saved with ``torch.save`` (optionally under a ``"model"`` or
            ``"state_dict"`` key, optionally with DDP's ``module.`` prefix).
        num_classes (int, optional): size of the classification head; inferred
            from the file when omitted, checked against it when given.
        **kwargs: passed to torchvision's FCOS (``min_size``, ``max_size``,
            ``score_thresh``, ``nms_thresh``, ``detections_per_img``, ...); for a
            trained detector they replace what its file records (``None``: keep it).

    Raises:
        ValueError: naming the file, when the weights do not fit the model
            (missing, unexpected or differently shaped entries).
    """
    return load_fcos(weights, num_classes, **kwargs)[0]


def _build_stock(path: pathlib.Path, state: dict, num_classes: Optional[int], **kwargs):
    """``fcos_resnet50_fpn`` with the bare state dict ``state``."""
    from torchvision.models.detection import fcos_resnet50_fpn

    kwargs = {k: v for k, v in kwargs.items() if v is not None}
    found = _num_classes_in(state, path)
    if num_classes is not None and int(num_classes) != found:
        raise ValueError(f"{path}: the weights hold a {found}-class head but "
                         f"num_classes={num_classes} was asked for")
    model = fcos_resnet50_fpn(weights=None, weights_backbone=None, num_classes=found, **kwargs)
    parts = fit_message(model, state)
    if parts:
        raise ValueError(f"{path}: the weights do not fit fcos_resnet50_fpn("
                         f"num_classes={found}): " + "; ".join(parts))
    model.load_state_dict(state)
    return model


def read_image(path: PathLike) -> Tensor:
    """An image file as an RGB float tensor ``[3, H, W]`` in ``[0, 1]``."""
    import cv2

    path = pathlib.Path(path)
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise ValueError(f"{path}: cannot read image (missing, or not an image OpenCV reads)")
    img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1).float().div_(255)


def default_device() -> torch.device:
    """The current accelerator when one is present, else the CPU."""
    acc = getattr(torch, "accelerator", None)
    if acc is not None and acc.is_available():
        return torch.device(acc.current_accelerator())
    return torch.device("cpu")


class FCOSDetector:
    r"""Runs a detector on images and returns :class:`~org_pyg.data.Detections`.

    Args:
        weights (path, optional): a local weights file: a detector of
            ``org-pyg train-detector`` or a ``fcos_resnet50_fpn`` state dict (see
            :func:`build_fcos`). Exactly one of ``weights`` and ``model``.
        model (torch.nn.Module, optional): a torchvision-style detection model to
            use instead (e.g. a small randomly initialised ``FCOS``).
        class_names (sequence of str, optional): name of each class id. Default:
            those a trained detector's file stores, else :data:`COCO_CATEGORIES` for
            a 91-class head; required otherwise.
        num_classes (int, optional): checked against the weights.
        score_threshold (float, optional): detections scoring below are dropped;
            also FCOS's own pre-NMS threshold when built from ``weights``.
            (default: what a trained detector's file records, else ``0.3``)
        keep, drop: class filters: a preset name (``"outdoor_static"``,
            ``"indoor_static"``, ``"dynamic"``), comma-separated names, or an
            iterable of names / presets; matched case-insensitively with spaces,
            hyphens and underscores alike. Background / ``"N/A"`` labels are always
            dropped.
        batch_size (int): images per forward pass. (default: ``4``)
        device: where the model runs. (default: the model's device for ``model``,
            else :func:`default_device`)
        **fcos_kwargs: passed to torchvision's FCOS when built from ``weights``
            (e.g. ``min_size``, ``max_size``, ``detections_per_img``).
    """

    def __init__(self, weights: Optional[PathLike] = None, *, model: Optional[torch.nn.Module] = None,
                 class_names: Optional[Sequence[str]] = None, num_classes: Optional[int] = None,
                 score_threshold: Optional[float] = None, keep=None, drop=None, batch_size: int = 4,
                 device: Union[None, str, torch.device] = None, **fcos_kwargs):
        if (weights is None) == (model is None):
            raise ValueError("FCOSDetector needs exactly one of weights= (a local file; nothing "
                             "is downloaded) and model=")
        if device is not None:  # checked first: one line for a device this machine lacks
            device = resolve_device(device)
        if model is None:
            if score_threshold is not None:
                fcos_kwargs.setdefault("score_thresh", float(score_threshold))
            model, stored_names, arch = load_fcos(weights, num_classes, **fcos_kwargs)
            if class_names is None:
                class_names = stored_names
            if score_threshold is None:
                score_threshold = arch["score_threshold"] if arch else 0.3
                if arch is None:
                    model.score_thresh = score_threshold
            source = str(weights)
        else:
            source = type(model).__name__
            score_threshold = 0.3 if score_threshold is None else score_threshold
        head = getattr(getattr(model, "head", None), "classification_head", None)
        n_model = getattr(head, "num_classes", None)
        if class_names is None:
            if n_model == len(COCO_CATEGORIES):
                class_names = COCO_CATEGORIES
            else:
                raise ValueError(f"{source}: a {n_model}-class detector needs class_names "
                                 f"(one name per class id)")
        class_names = [str(c) for c in class_names]
        if n_model is not None and len(class_names) != n_model:
            raise ValueError(f"{source}: class_names has {len(class_names)} names for a "
                             f"{n_model}-class detector")
        if batch_size < 1:
            raise ValueError(f"batch_size must be >= 1; got {batch_size}")
        self.class_names = class_names
        self.score_threshold = float(score_threshold)
        self.keep = resolve_classes(keep)
        self.drop = resolve_classes(drop)
        self.batch_size = int(batch_size)
        if device is None:
            p = next(model.parameters(), None)
            device = p.device if (weights is None and p is not None) else default_device()
        self.device = torch.device(device)
        self.model = model.to(self.device).eval()
        canon = [canonical(c) for c in class_names]
        allowed = [c not in {canonical(u) for u in UNNAMED}
                   and (self.keep is None or c in self.keep)
                   and (self.drop is None or c not in self.drop) for c in canon]
        self._allowed = torch.tensor(allowed, dtype=torch.bool)

    def _convert(self, out: dict, width: int, height: int) -> Detections:
        boxes = out["boxes"].detach().float().cpu()
        labels = out["labels"].detach().long().cpu()
        scores = out["scores"].detach().float().cpu()
        valid = (labels >= 0) & (labels < len(self.class_names))
        ok = valid & (scores >= self.score_threshold)
        ok[valid] &= self._allowed[labels[valid]]
        boxes, labels, scores = boxes[ok], labels[ok], scores[ok]
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0, width)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0, height)
        area = (boxes[:, 2] > boxes[:, 0]) & (boxes[:, 3] > boxes[:, 1])
        boxes, labels, scores = boxes[area], labels[area], scores[area]
        size = torch.tensor([width, height, width, height], dtype=torch.float32)
        cxcywh = torch.stack([(boxes[:, 0] + boxes[:, 2]) / 2, (boxes[:, 1] + boxes[:, 3]) / 2,
                              boxes[:, 2] - boxes[:, 0], boxes[:, 3] - boxes[:, 1]], dim=1) / size
        return Detections(cxcywh.numpy().reshape(-1, 4), labels.numpy(), scores.numpy(),
                          [self.class_names[i] for i in labels.tolist()], (width, height))

    @torch.no_grad()
    def __call__(self, images: Sequence[Tensor]) -> List[Detections]:
        """Detections of each image (RGB ``[3, H, W]``, float in ``[0, 1]`` or
        uint8), in batches of :attr:`batch_size`."""
        if isinstance(images, Tensor) and images.dim() == 3:
            images = [images]
        result = []
        for start in range(0, len(images), self.batch_size):
            chunk = []
            for img in images[start:start + self.batch_size]:
                if img.dim() != 3 or img.shape[0] != 3:
                    raise ValueError(f"images must be [3, H, W]; got {tuple(img.shape)}")
                img = img.float().div(255) if img.dtype == torch.uint8 else img.float()
                chunk.append(img.to(self.device))
            outputs = self.model(chunk)
            result += [self._convert(o, int(i.shape[-1]), int(i.shape[-2]))
                       for o, i in zip(outputs, chunk)]
        return result

    def detect_files(self, paths: Sequence[PathLike], progress: bool = True,
                     on_bad_image: Optional[Callable[[pathlib.Path, Exception], None]] = None
                     ) -> Iterator[Tuple[pathlib.Path, Detections]]:
        """``(path, detections)`` of each image file, read and run a batch at a time,
        with a progress bar.

        Args:
            on_bad_image: called with ``(path, error)`` for an image that cannot be
                read, which is then left out; without it the error is raised.
        """
        from tqdm.auto import tqdm

        paths = [pathlib.Path(p) for p in paths]
        with tqdm(total=len(paths), desc="detect", unit="img", disable=not progress) as bar:
            for start in range(0, len(paths), self.batch_size):
                chunk, images = [], []
                for p in paths[start:start + self.batch_size]:
                    try:
                        images.append(read_image(p))
                    except (OSError, ValueError) as e:
                        if on_bad_image is None:
                            raise
                        on_bad_image(p, e)
                        continue
                    chunk.append(p)
                if chunk:
                    yield from zip(chunk, self(images))
                bar.update(len(paths[start:start + self.batch_size]))

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(model={type(self.model).__name__}, "
                f"classes={len(self.class_names)}, score_threshold={self.score_threshold}, "
                f"device={self.device})")


def find_images(root: PathLike, pattern: Optional[str] = None) -> List[pathlib.Path]:
    """Image files under ``root`` (recursively), sorted; ``pattern`` is a glob such as
    ``"*.color.png"`` (default: every common image suffix). Folders ending in ``.npz``
    are skipped."""
    root = pathlib.Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no image folder")
    if pattern:
        files = root.rglob(pattern)
    else:
        files = (p for p in root.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES)
    return sorted(p for p in files if p.is_file()
                  and not any(part.endswith(".npz") for part in p.relative_to(root).parts[:-1]))


def output_path(image: PathLike, images_root: PathLike, out_root: PathLike) -> pathlib.Path:
    """Where :func:`detect_folder` writes the detections of ``image``: the
    :func:`~org_pyg.data.detection_path` of the image's place under ``out_root``
    mirrored from ``images_root``. With ``out_root == images_root`` that is exactly
    where the dataset loaders look."""
    rel = pathlib.Path(image).relative_to(images_root)
    return detection_path(pathlib.Path(out_root) / rel)


def detect_folder(detector: FCOSDetector, images_root: PathLike,
                  out_root: Optional[PathLike] = None, pattern: Optional[str] = None,
                  overwrite: bool = False, progress: bool = True,
                  on_bad_image: Optional[Callable[[pathlib.Path, Exception], None]] = None
                  ) -> List[pathlib.Path]:
    """Detects objects in every image under ``images_root`` and writes one ``.npz``
    per image (see :func:`output_path`; ``out_root`` defaults to ``images_root``).
    Images whose file exists already are skipped unless ``overwrite``, so an
    interrupted run resumes. An image that cannot be read raises an error naming it,
    or with ``on_bad_image`` is reported to it and left out (``--skip-bad``).
    Returns the files written."""
    images_root = pathlib.Path(images_root)
    out_root = images_root if out_root is None else pathlib.Path(out_root)
    images = find_images(images_root, pattern)
    if not images:
        raise FileNotFoundError(f"{images_root}: no images found"
                                + (f" matching {pattern!r}" if pattern else ""))
    todo = [p for p in images if overwrite or not output_path(p, images_root, out_root).exists()]
    written = []
    for path, det in detector.detect_files(todo, progress=progress, on_bad_image=on_bad_image):
        target = output_path(path, images_root, out_root)
        save_npz(target, det)
        written.append(target)
    return written
