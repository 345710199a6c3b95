"""How a split looks (:class:`Appearance`: lighting, fog, blur, sensor noise and
exposure) and the two looks of the scene: :data:`TRAIN_APPEARANCE` for the training
and ``in_distribution`` splits, :data:`TEST_APPEARANCE` (another light direction and
colour, ambient tint, fog, blur and more noise) for the ``shifted`` split."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

from .render import Lighting


@dataclass(frozen=True)
class Appearance:
    """How a split looks: lighting, fog, blur, noise and exposure.

    Attributes:
        lighting: the :class:`~org_pyg.data.datasets.synthetic.render.Lighting`.
        fog_distance: metres at which ``1 - 1/e`` of a surface's colour is fog
            (``inf``: no fog); fog_colour linear RGB.
        blur: Gaussian blur sigma in units of ``width / 160`` pixels (0: none).
        noise: std of additive Gaussian noise on ``[0, 1]`` pixel values.
        exposure: factor on the linear image.
    """

    lighting: Lighting
    fog_distance: float = math.inf
    fog_colour: Tuple[float, float, float] = (0.6, 0.62, 0.66)
    blur: float = 0.0
    noise: float = 0.01
    exposure: float = 1.0


TRAIN_APPEARANCE = Appearance(Lighting((0.35, 0.25, 1.0), (0.7, 0.7, 0.68), (0.4, 0.4, 0.42)))
TEST_APPEARANCE = Appearance(Lighting((-0.7, -0.45, 0.55), (0.9, 0.66, 0.42),
                                      (0.22, 0.26, 0.42)),
                             fog_distance=12.0, blur=1.0, noise=0.03, exposure=0.9)
