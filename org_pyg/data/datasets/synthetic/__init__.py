r"""A procedurally generated, rendered scene in the 7-Scenes layout: the project's
own benchmark where the paper's claim can be tested without any download.

A hall (default 12 × 9 × 3.5 m) with a checkered floor, panelled walls and a
ceiling holds 20–60 static objects of ten classes along the walls and in the open
floor, and dynamic objects (``person``, ``car``) that walk or drive back and forth
between frames; the camera walks a few smooth closed routes. Everything is
deterministic from ``seed``. The test splits are ``in_distribution`` (held-out walks
of the training routes, with the training appearance and density of dynamic
objects) and ``shifted`` (other walks under another appearance: light direction and
colour, ambient tint, fog, blur, sensor noise, and more dynamic objects); the
layout is the same. ``test`` is the ``shifted`` split under its 7-Scenes name.

World frame: metres, ``z`` up, the floor at ``z = 0``, the hall spanning
``[0, Lx] × [0, Ly] × [0, Lz]``. Poses are camera-to-world with the OpenCV camera
axes (``x`` right, ``y`` down, ``z`` forward). The camera is a centred pinhole with
focal ``0.8 × width`` pixels (64° horizontal field of view) and the pixel convention
of :mod:`.render`. Dynamic objects' detections carry their class names, so
``FilterClasses(drop=["person", "car"])`` removes them.

Modules, each importing only those above it (:mod:`.config` imports
:mod:`.render` only when a config's camera is asked for):

- :mod:`.config`: :class:`SyntheticConfig`, :data:`PRESETS`, split names and file
  names (standard library only);
- :mod:`.render`: the software rasteriser;
- :mod:`.texture`: materials and procedural textures;
- :mod:`.objects`: class tables, per-class meshes, :class:`SceneObject`,
  :class:`DynamicObject`;
- :mod:`.appearance`: :class:`Appearance`, :data:`TRAIN_APPEARANCE`,
  :data:`TEST_APPEARANCE`;
- :mod:`.trajectory`: camera routes and walks;
- :mod:`.world`: :class:`SyntheticWorld`, rendering and detections;
- :mod:`.build`: the build cache, :func:`build_synthetic`, :func:`read_metadata`;
- :mod:`.dataset`: :class:`SyntheticScene`;
- :mod:`.coco`: the static objects' boxes in COCO format (:func:`write_coco`).

This package imports its modules lazily: ``import
org_pyg.data.datasets.synthetic.config`` loads neither numpy nor torch.

On disk (see :func:`build_synthetic`)::

    <root>/COMPLETE                            written last: the build is usable
    <root>/synthetic/TrainSplit.txt, TestSplit.txt   7-Scenes splits (test = shifted)
    <root>/synthetic/InDistributionSplit.txt, ShiftedSplit.txt   the two test splits
    <root>/synthetic/seq-01/frame-000000.color.png   RGB, width × height
                            frame-000000.depth.png   uint16 mm, 65535 = invalid
                            frame-000000.pose.txt    4×4 camera-to-world, metres
    <root>/synthetic/seq-01.npz/frame-000000.color.npz   detections (save_npz)
    <root>/synthetic/pose_stats.txt, stats.txt       from the training split
    <root>/synthetic/synthetic.json            metadata: classes, intrinsics, ...
    <root>/synthetic/objects.npz               3-D boxes of the objects
    <root>/synthetic/train.coco.json, in_distribution.coco.json, shifted.coco.json,
                     test.coco.json            the static objects' visible boxes
                                               in COCO format (:mod:`.coco`)

``SevenScenes(root, "synthetic", split)`` reads it unchanged;
:class:`SyntheticScene` builds it when needed and adds the metadata.
"""
from __future__ import annotations

from ...._lazy import attach

#: Public name → submodule that defines it.
_EXPORTS = {
    "SyntheticConfig": "config", "PRESETS": "config", "preset_config": "config",
    "SCENE": "config", "IN_DISTRIBUTION": "config", "SHIFTED": "config",
    "SPLIT_FILES": "config", "SPLIT_ALIASES": "config", "FORMAT_VERSION": "config",
    "COMPLETE_FILE": "config", "METADATA_FILE": "config", "OBJECTS_FILE": "config",
    "CLASS_NAMES": "objects", "STATIC_CLASSES": "objects", "DYNAMIC_CLASSES": "objects",
    "box_corners": "objects", "SceneObject": "objects", "DynamicObject": "objects",
    "Appearance": "appearance", "TRAIN_APPEARANCE": "appearance",
    "TEST_APPEARANCE": "appearance",
    "Trajectory": "trajectory", "camera_rotation": "trajectory",
    "SyntheticWorld": "world", "FrameRender": "world", "visible_boxes": "world",
    "build_synthetic": "build", "build_name": "build", "cache_dir": "build",
    "read_metadata": "build", "read_complete": "build",
    "SyntheticScene": "dataset",
    "write_coco": "coco", "coco_path": "coco", "static_boxes": "coco",
}
_SUBMODULES = frozenset({"config", "render", "texture", "objects", "appearance",
                         "trajectory", "world", "build", "dataset", "coco"})

__all__ = ["SyntheticScene", "SyntheticWorld", "SyntheticConfig", "PRESETS", "SCENE",
           "CLASS_NAMES", "STATIC_CLASSES", "DYNAMIC_CLASSES", "build_synthetic",
           "build_name", "cache_dir", "read_metadata", "read_complete", "visible_boxes",
           "preset_config", "box_corners", "camera_rotation", "Appearance",
           "TRAIN_APPEARANCE", "TEST_APPEARANCE", "FrameRender",
           "IN_DISTRIBUTION", "SHIFTED", "SPLIT_FILES", "write_coco", "coco_path",
           "static_boxes"]


__getattr__, __dir__, _ = attach(__name__, sorted(_SUBMODULES), _EXPORTS)
