r"""Photometric augmentation of training images: colour cast, colour jitter, blur
and sensor noise, the appearance changes a relocalizer meets between mapping and
query time (MapNet and AtLoc train RobotCar with colour jitter).

The transforms take a float image ``[3, H, W]`` in ``[0, 1]`` (what
:class:`~org_pyg.data.datasets.common.RelocDataset` hands its ``image_transform``,
before pixel normalisation) and return one of the same shape, clamped to
``[0, 1]``. They draw from torch's global generator, which the training engine
seeds and checkpoints, so a resumed run repeats the same draws.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from torch import Tensor

__all__ = ["ColorCast", "RandomBlur", "GaussianNoise", "PhotometricAugment"]


def _check_image(img: Tensor) -> None:
    if not isinstance(img, Tensor) or img.dim() != 3 or img.size(0) != 3:
        raise ValueError(f"expected an image tensor [3, H, W], got "
                         f"{tuple(img.shape) if isinstance(img, Tensor) else type(img).__name__}")


class ColorCast(torch.nn.Module):
    r"""A colour cast: each channel scaled by its own gain :math:`1 + u_c`, with
    :math:`u_c` drawn uniformly from ``[-max_shift, max_shift]`` per image, clamped to
    ``[0, 1]``. This is what a light of another colour (a warmer lamp, daylight
    against tungsten, a camera's white balance) does to an image to first order;
    colour jitter's brightness, contrast and saturation leave the channels' ratios
    alone, and hue jitter rotates every colour by the same angle instead.

    Args:
        max_shift (float): largest change of a channel's gain, in ``[0, 1)``; ``0``
            disables the transform.

    Shapes:
        - **input / output:** :math:`(3, H, W)`
    """

    def __init__(self, max_shift: float):
        super().__init__()
        if not 0.0 <= max_shift < 1.0:
            raise ValueError(f"max_shift must be in [0, 1), got {max_shift}")
        self.max_shift = float(max_shift)

    def forward(self, img: Tensor) -> Tensor:
        _check_image(img)
        if self.max_shift == 0:
            return img
        gain = 1.0 + (torch.rand(3, dtype=img.dtype) * 2.0 - 1.0) * self.max_shift
        return (img * gain.view(3, 1, 1)).clamp_(0.0, 1.0)

    def extra_repr(self) -> str:
        return f"max_shift={self.max_shift}"


class RandomBlur(torch.nn.Module):
    r"""Gaussian blur with probability ``p`` and a standard deviation drawn
    uniformly from ``[0, max_sigma]`` pixels (of the image it is given).

    Args:
        max_sigma (float): largest blur in pixels; ``0`` disables the transform.
        p (float): probability of blurring an image. (default: ``0.5``)

    Shapes:
        - **input / output:** :math:`(3, H, W)`
    """

    def __init__(self, max_sigma: float, p: float = 0.5):
        super().__init__()
        if max_sigma < 0:
            raise ValueError(f"max_sigma must be >= 0, got {max_sigma}")
        if not 0.0 <= p <= 1.0:
            raise ValueError(f"p must be in [0, 1], got {p}")
        self.max_sigma, self.p = float(max_sigma), float(p)

    def forward(self, img: Tensor) -> Tensor:
        _check_image(img)
        if self.max_sigma == 0 or float(torch.rand(())) >= self.p:
            return img
        sigma = float(torch.rand(())) * self.max_sigma
        if sigma < 0.1:
            return img
        import cv2  # a separable blur in C, with reflected borders

        hwc = np.ascontiguousarray(img.permute(1, 2, 0).numpy(), dtype=np.float32)
        out = cv2.GaussianBlur(hwc, (0, 0), sigma, borderType=cv2.BORDER_REFLECT_101)
        return torch.from_numpy(out.reshape(hwc.shape)).permute(2, 0, 1).to(img.dtype)

    def extra_repr(self) -> str:
        return f"max_sigma={self.max_sigma}, p={self.p}"


class GaussianNoise(torch.nn.Module):
    r"""Additive sensor noise :math:`x + \mathcal{N}(0, s^2)`, with ``s`` drawn
    uniformly from ``[0, max_std]`` per image, clamped to ``[0, 1]``.

    Args:
        max_std (float): largest noise standard deviation (image units);
            ``0`` disables the transform.

    Shapes:
        - **input / output:** :math:`(3, H, W)`
    """

    def __init__(self, max_std: float):
        super().__init__()
        if max_std < 0:
            raise ValueError(f"max_std must be >= 0, got {max_std}")
        self.max_std = float(max_std)

    def forward(self, img: Tensor) -> Tensor:
        _check_image(img)
        if self.max_std == 0:
            return img
        std = float(torch.rand(())) * self.max_std
        return (img + torch.randn(img.shape, dtype=img.dtype) * std).clamp_(0.0, 1.0)

    def extra_repr(self) -> str:
        return f"max_std={self.max_std}"


class PhotometricAugment(torch.nn.Module):
    r"""Colour cast, then colour jitter, then blur, then noise: the training-time
    appearance augmentation of ``augment.color_cast`` / ``color_jitter`` / ``hue`` /
    ``blur`` / ``noise``.

    Args:
        color_jitter (float): brightness, contrast and saturation jitter strength
            of :class:`torchvision.transforms.ColorJitter`. (default: ``0``)
        hue (float): hue jitter in ``[0, 0.5]``. (default: ``0``)
        blur (float): largest blur sigma in pixels, applied to half the images.
            (default: ``0``)
        noise (float): largest noise standard deviation. (default: ``0``)
        color_cast (float): largest change of a channel's gain
            (:class:`ColorCast`). (default: ``0``)

    Shapes:
        - **input / output:** :math:`(3, H, W)` in ``[0, 1]``
    """

    def __init__(self, color_jitter: float = 0.0, hue: float = 0.0, blur: float = 0.0,
                 noise: float = 0.0, color_cast: float = 0.0):
        super().__init__()
        # a part at 0 is off; any other value goes to its class, which refuses a bad one
        self.cast = ColorCast(color_cast) if color_cast != 0 else None
        self.jitter: Optional[torch.nn.Module] = None
        if color_jitter != 0 or hue != 0:
            from torchvision.transforms import ColorJitter

            self.jitter = ColorJitter(brightness=color_jitter, contrast=color_jitter,
                                      saturation=color_jitter, hue=hue)
        self.blur = RandomBlur(blur) if blur != 0 else None
        self.noise = GaussianNoise(noise) if noise != 0 else None

    @property
    def is_identity(self) -> bool:
        """Whether every part is off (the transform returns its input)."""
        return (self.cast is None and self.jitter is None and self.blur is None
                and self.noise is None)

    def forward(self, img: Tensor) -> Tensor:
        _check_image(img)
        for step in (self.cast, self.jitter, self.blur, self.noise):
            if step is not None:
                img = step(img)
        return img.clamp(0.0, 1.0)
