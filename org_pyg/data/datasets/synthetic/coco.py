r"""The synthetic scene's boxes in the COCO JSON format, for training and measuring a
detector: per split ``<scene>/<split>.coco.json`` (``train``, ``in_distribution``,
``shifted``, and ``test`` = ``shifted``), whose ``file_name`` entries are relative to
the scene folder (``seq-01/frame-000000.color.png``).

A box is the renderer's exact visible-pixel box (:func:`~.world.visible_boxes` of
the object-id image, occlusion and image borders respected) of every object of a
static class (:data:`~.objects.STATIC_CLASSES`, category ``i + 1`` for class ``i``)
that shows at least ``min_visible`` of the image: the noise-free detections of
:meth:`~.world.SyntheticWorld.detections`, without the moving classes.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from ...._io import atomic_write_json
from .config import SCENE, SPLIT_FILES
from .objects import STATIC_CLASSES

PathLike = Union[str, os.PathLike]

#: The COCO file of a split in the scene folder.
COCO_SUFFIX = ".coco.json"


def coco_path(root: PathLike, split: str) -> Path:
    """``<root>/synthetic/<split>.coco.json`` (``root``: the build)."""
    return Path(root) / SCENE / f"{split}{COCO_SUFFIX}"


def static_boxes(world, seq: str, frame: int,
                 objects: Optional[np.ndarray] = None) -> Tuple[np.ndarray, np.ndarray]:
    """The visible boxes of the static objects in frame ``frame`` of ``seq``.

    Args:
        world: the :class:`~.world.SyntheticWorld`.
        objects: the frame's object-id image ``[H, W]`` (default: rasterised here,
            as :meth:`~.world.SyntheticWorld.render` does).

    Returns:
        float64 ``[n, 4]`` ``x1, y1, x2, y2`` pixels (pixel ``j`` spans ``[j, j+1)``)
        and int64 ``[n]`` static class ids, in ascending object id.
    """
    from .render import rasterize
    from .world import visible_boxes

    if objects is None:
        mesh = world.frame_mesh(seq, frame)
        objects = rasterize(mesh, world.trajectories[seq].poses[frame], world.camera).objects(mesh)
    cfg = world.config
    _, class_ids = world.object_boxes(seq, frame)
    # the threshold of SyntheticWorld.detections
    boxes, ids = visible_boxes(objects, len(class_ids),
                               max(4, int(math.ceil(cfg.min_visible * cfg.width * cfg.height))))
    cls = class_ids[ids]
    keep = cls < len(STATIC_CLASSES)
    b, W, H = boxes[keep].astype(np.float64), cfg.width, cfg.height
    xyxy = np.stack([(b[:, 0] - b[:, 2] / 2) * W, (b[:, 1] - b[:, 3] / 2) * H,
                     (b[:, 0] + b[:, 2] / 2) * W, (b[:, 1] + b[:, 3] / 2) * H], axis=1)
    return np.round(xyxy, 3).reshape(-1, 4), cls[keep]  # integer pixel edges, float32-rounded


def coco_of(entries: Sequence[dict]) -> dict:
    """The COCO object of ``{"file_name", "width", "height", "boxes", "labels"}``
    entries (see :func:`org_pyg.detect.coco.coco_dict`)."""
    from ....detect.coco import coco_dict

    return coco_dict(entries, STATIC_CLASSES)


def write_coco(root: PathLike, world=None, entries: Optional[Dict[str, List[dict]]] = None,
               overwrite: bool = False) -> Dict[str, Path]:
    """Writes ``<split>.coco.json`` of every split of the build at ``root``.

    Args:
        root: the build (what :func:`~.build.build_synthetic` returns).
        world: its :class:`~.world.SyntheticWorld` (default: rebuilt from the
            build's metadata).
        entries: per sequence the frames' entries, when the caller has them
            (the build); else the frames are rasterised again (object ids only).
        overwrite: rewrite files that exist.

    Returns:
        split → file.
    """
    root = Path(root)
    paths = {split: coco_path(root, split) for split in SPLIT_FILES}
    if not overwrite and all(p.is_file() for p in paths.values()):
        return paths
    if world is None:
        from .build import read_metadata
        from .world import SyntheticWorld

        world = SyntheticWorld.from_metadata(read_metadata(root))
    if entries is None:
        entries = {seq: [frame_entry(world, seq, f) for f in range(world.config.frames)]
                   for seq in world.sequences}
    for split, path in paths.items():
        if path.is_file() and not overwrite:
            continue
        frames = [e for seq in world.split_sequences(split) for e in entries[seq]]
        atomic_write_json(path, coco_of(frames))
    return paths


def frame_entry(world, seq: str, frame: int, objects: Optional[np.ndarray] = None) -> dict:
    """The COCO entry of one frame (its image file relative to the scene folder)."""
    boxes, labels = static_boxes(world, seq, frame, objects)
    return {"file_name": f"{seq}/frame-{frame:06d}.color.png", "width": world.config.width,
            "height": world.config.height, "boxes": boxes, "labels": labels}
