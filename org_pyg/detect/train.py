r"""The training images of a detector: a COCO file's images and boxes, with the
photometric augmentation of the image models
(:class:`~org_pyg.data.image_transforms.PhotometricAugment`) and horizontal flips
that flip their boxes too, nothing else. The training loop is
:mod:`org_pyg.train.detector`."""
from __future__ import annotations

from typing import Dict, List, Optional, Sequence, Tuple

import torch
from torch import Tensor

from .._errors import DataFileError
from .coco import CocoBoxes
from .fcos import read_image

Target = Dict[str, Tensor]


def hflip(image: Tensor, boxes: Tensor) -> Tuple[Tensor, Tensor]:
    """The image ``[3, H, W]`` mirrored left-right and its boxes ``[n, 4]``
    (``x1, y1, x2, y2`` pixels) with it."""
    w = image.shape[-1]
    flipped = boxes.clone()
    flipped[:, 0] = w - boxes[:, 2]
    flipped[:, 2] = w - boxes[:, 0]
    return image.flip(-1), flipped


class DetectionImages(torch.utils.data.Dataset):
    r"""The images of a COCO file as detector training items.

    Args:
        coco: the checked file (:func:`~org_pyg.detect.coco.read_coco`).
        augment (callable, optional): photometric augmentation of a ``[3, H, W]``
            image in ``[0, 1]``.
        flip (float): probability of a horizontal flip. (default: ``0.5``)

    Items are ``(image [3, H, W] float in [0, 1], {"boxes": [n, 4] x1 y1 x2 y2
    pixels, "labels": [n] int64})``, what torchvision's detection models take.
    Random draws come from torch's global generator (seeded and checkpointed by
    the training loop).
    """

    def __init__(self, coco: CocoBoxes, augment=None, flip: float = 0.5):
        self.coco = coco
        self.augment = augment
        self.flip = float(flip)

    def __len__(self) -> int:
        return len(self.coco.images)

    def __getitem__(self, i: int) -> Tuple[Tensor, Target]:
        im = self.coco.images[i]
        try:
            image = read_image(im.path)
        except ValueError as e:
            raise DataFileError(f"{self.coco.path}: images: image {im.id}: {e}") from None
        if tuple(image.shape[1:]) != (im.height, im.width):
            raise DataFileError(f"{self.coco.path}: images: image {im.id} ({im.path}) is "
                                f"{image.shape[2]}x{image.shape[1]}, its entry says "
                                f"{im.width}x{im.height}")
        boxes = torch.from_numpy(im.boxes.copy())
        if self.flip > 0 and float(torch.rand(())) < self.flip:
            image, boxes = hflip(image, boxes)
        if self.augment is not None:
            image = self.augment(image)
        return image, {"boxes": boxes, "labels": torch.from_numpy(im.labels.copy())}


def collate(items: Sequence[Tuple[Tensor, Target]]) -> Tuple[List[Tensor], List[Target]]:
    """Lists of images and targets (the images may differ in size)."""
    return [i for i, _ in items], [t for _, t in items]


def detection_loss(model: torch.nn.Module, images: Sequence[Tensor], targets: Sequence[Target],
                   device: Optional[torch.device] = None) -> Tuple[Tensor, Dict[str, float]]:
    """The summed FCOS training loss of a batch and its parts (classification,
    bbox_regression, bbox_ctrness) as floats."""
    if device is not None:
        images = [i.to(device, non_blocking=True) for i in images]
        targets = [{k: v.to(device, non_blocking=True) for k, v in t.items()} for t in targets]
    parts = model(list(images), list(targets))
    loss = sum(parts.values())
    return loss, {k: float(v.detach()) for k, v in parts.items()}
