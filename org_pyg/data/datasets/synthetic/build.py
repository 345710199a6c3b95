"""Rendering a scene to disk once: the cache folder (:func:`cache_dir`), the
fingerprint of a build (format version, preset, seed and options) and its folder name
(:func:`build_name`), the writer of the 7-Scenes layout plus detections, 3-D boxes,
statistics and metadata, :func:`build_synthetic` (atomic: built in a temporary
sibling and renamed into place, ``COMPLETE`` written last) and the readers of a
build (:func:`read_complete`, :func:`read_metadata`)."""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Dict, List, Optional, Union

import cv2
import numpy as np

from ...detections import detection_path, save_npz
from ...stats import (PIXEL_STATS_FILE, POSE_STATS_FILE, compute_pixel_stats,
                      compute_pose_stats, write_pixel_stats, write_pose_stats)
from .coco import frame_entry, write_coco
from .config import (COMPLETE_FILE, FORMAT_VERSION, METADATA_FILE, OBJECTS_FILE, PRESETS,
                     SCENE, SPLIT_FILES, SyntheticConfig, preset_config)
from .objects import CLASS_NAMES, DYNAMIC_CLASSES, STATIC_CLASSES
from .world import SyntheticWorld

PathLike = Union[str, os.PathLike]


def cache_dir() -> Path:
    """Folder of the cached builds: ``$ORG_PYG_CACHE/synthetic`` if set, else
    ``$XDG_CACHE_HOME/org_pyg/synthetic`` (default ``~/.cache/org_pyg/synthetic``)."""
    if os.environ.get("ORG_PYG_CACHE"):
        return Path(os.environ["ORG_PYG_CACHE"]) / "synthetic"
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "org_pyg" / "synthetic"


def _fingerprint(preset: str, seed: int, config: SyntheticConfig) -> dict:
    return {"format_version": FORMAT_VERSION, "preset": preset, "seed": int(seed),
            "config": config.to_dict()}


def _digest(fp: dict) -> str:
    return hashlib.sha1(json.dumps(fp, sort_keys=True).encode()).hexdigest()[:10]


def build_name(preset: str = "small", seed: int = 0, **overrides) -> str:
    """Folder name of a build in :func:`cache_dir`: ``<preset>-<seed>``, plus a hash
    of the options when they differ from the preset's."""
    config = preset_config(preset, **overrides)
    name = f"{preset}-{int(seed)}"
    if config != PRESETS[preset]:
        name += "-" + _digest(_fingerprint(preset, seed, config))
    return name


def read_complete(root: PathLike) -> Optional[dict]:
    """The fingerprint in ``<root>/COMPLETE`` (None when the build is absent or
    unfinished)."""
    path = Path(root) / COMPLETE_FILE
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _write_pose(path: Path, T: np.ndarray) -> None:
    path.write_text("".join("\t".join(f"{v:.9e}" for v in row) + "\t\n" for row in T))


def _write_build(out: Path, world: SyntheticWorld, preset: str,
                 progress: bool = False) -> None:
    cfg = world.config
    scene = out / SCENE
    scene.mkdir(parents=True)
    for split, fname in SPLIT_FILES.items():
        (scene / fname).write_text("".join(f"sequence{world.trajectories[s].number}\n"
                                           for s in world.split_sequences(split)))
    total = len(world.sequences) * cfg.frames
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=total, desc=f"rendering synthetic {preset}", unit="frame")
    train_images: List[Path] = []
    train_poses: List[np.ndarray] = []
    dyn_arrays: Dict[str, np.ndarray] = {}
    coco: Dict[str, list] = {}  # per sequence the frames' static boxes, as COCO entries
    for seq, traj in world.trajectories.items():
        seq_dir = scene / seq
        seq_dir.mkdir()
        dyn_corners = []
        for f in range(cfg.frames):
            r = world.render(seq, f)
            stem = seq_dir / f"frame-{f:06d}"
            image = Path(f"{stem}.color.png")
            if not cv2.imwrite(str(image), cv2.cvtColor(r.colour, cv2.COLOR_RGB2BGR)):
                raise OSError(f"could not write {image}")
            if not cv2.imwrite(f"{stem}.depth.png", r.depth):
                raise OSError(f"could not write {stem}.depth.png")
            _write_pose(Path(f"{stem}.pose.txt"), traj.poses[f])
            save_npz(detection_path(image), world.detections(seq, f, r))
            coco.setdefault(seq, []).append(frame_entry(world, seq, f, r.objects))
            corners, _ = world.object_boxes(seq, f)
            dyn_corners.append(corners[len(world.objects):])
            if traj.split == "train":
                train_images.append(image)
                train_poses.append(traj.poses[f])
            if bar is not None:
                bar.update()
        dyn_arrays[f"{seq}.dynamic_corners"] = np.asarray(dyn_corners, np.float64).reshape(
            cfg.frames, len(traj.dynamic), 8, 3)
        dyn_arrays[f"{seq}.dynamic_class_ids"] = np.array(
            [d.class_id for d in traj.dynamic], np.int64)
    if bar is not None:
        bar.close()
    write_pose_stats(scene / POSE_STATS_FILE, compute_pose_stats(np.stack(train_poses)),
                     overwrite=True)
    # pixel statistics of the stored training images, read back one at a time
    rgb = (cv2.cvtColor(cv2.imread(str(p), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
           for p in train_images)
    write_pixel_stats(scene / PIXEL_STATS_FILE, compute_pixel_stats(rgb), overwrite=True)
    write_coco(out, world, coco)
    np.savez(scene / OBJECTS_FILE,
             static_corners=np.stack([o.corners() for o in world.objects]).reshape(-1, 8, 3),
             static_class_ids=np.array([o.class_id for o in world.objects], np.int64),
             **dyn_arrays)
    cam = world.camera
    meta = {
        "format": "org_pyg.synthetic", "format_version": FORMAT_VERSION,
        "preset": preset, "seed": world.seed, "config": cfg.to_dict(),
        "class_names": list(CLASS_NAMES), "static_classes": list(STATIC_CLASSES),
        "dynamic_classes": list(DYNAMIC_CLASSES),
        "intrinsics": {"width": cam.width, "height": cam.height, "fx": cam.fx, "fy": cam.fy,
                       "cx": cam.cx, "cy": cam.cy,
                       "pixel_convention": "pixel (row i, column j) covers [j, j+1) x [i, i+1);"
                                           " u = fx x / z + cx, v = fy y / z + cy"},
        "pose": "4x4 camera-to-world, metres; camera axes x right, y down, z forward",
        "world": {"up": "z", "floor_z": 0.0, "room": list(cfg.room)},
        "depth": {"unit": "mm", "kind": "z-depth", "invalid": 65535},
        "sequences": {split: world.split_sequences(split) for split in SPLIT_FILES},
        "dynamic_objects": {seq: [d.class_name for d in t.dynamic]
                            for seq, t in world.trajectories.items()},
        "objects": [{"id": o.id, "class": o.class_name, "class_id": o.class_id,
                     "position": o.position.tolist(), "yaw": o.yaw,
                     "box_centre": o.centre.tolist(), "box_size": o.size.tolist()}
                    for o in world.objects],
        "objects_file": {"static_corners": "[N, 8, 3] world corners of the static objects' "
                                           "3-D boxes (object id = row)",
                         "<seq>.dynamic_corners": "[F, M, 8, 3] per frame, dynamic object "
                                                  "id = N + column",
                         "<seq>.dynamic_class_ids": "[M]"},
    }
    (scene / METADATA_FILE).write_text(json.dumps(meta, indent=1))
    fp = _fingerprint(preset, world.seed, cfg)
    (out / COMPLETE_FILE).write_text(json.dumps(fp, sort_keys=True))


def _looks_like_build(path: Path) -> bool:
    entries = {p.name for p in path.iterdir()}
    return entries <= {SCENE, COMPLETE_FILE}


def build_synthetic(preset: str = "small", seed: int = 0, root: Optional[PathLike] = None,
                    overwrite: bool = False, progress: bool = False, **overrides) -> Path:
    """Render a synthetic scene into ``root`` once, and return ``root``.

    A finished build holds ``COMPLETE`` (written last, with the build's preset,
    seed and options); a folder with the same fingerprint is reused as it is. The
    build is written into a temporary sibling folder that is renamed into place
    at the end, so an interrupted build leaves nothing half-made; a folder left
    without ``COMPLETE`` (only ``synthetic/`` inside) is rebuilt.

    Args:
        preset: ``"tiny"``, ``"small"`` or ``"full"`` (see :data:`PRESETS`).
        seed: the scene seed.
        root: folder of the build (the dataset root: the scene is
            ``<root>/synthetic``); default ``cache_dir() / build_name(...)``.
        overwrite: rebuild even if a finished build is there; also needed to
            replace a finished build of another preset / seed / options in a
            ``root`` you name (a stale build in the cache, e.g. of an older
            format version, is replaced without asking).
        progress: show a progress bar.
        **overrides: fields of :class:`SyntheticConfig` to change.

    Returns:
        ``root``: pass it to ``SevenScenes(root, "synthetic", split)``.
    """
    config = preset_config(preset, **overrides)
    cached = root is None
    root = Path(root) if root is not None else cache_dir() / build_name(preset, seed,
                                                                        **overrides)
    fp = _fingerprint(preset, seed, config)
    done = read_complete(root)
    if done == fp and not overwrite:
        return root
    if root.exists():
        if not root.is_dir():
            raise FileExistsError(f"{root}: exists and is not a folder (expected a synthetic "
                                  f"scene build)")
        if done is not None and not (overwrite or cached):
            raise FileExistsError(
                f"{root}: holds a synthetic build of {done.get('preset')!r} seed "
                f"{done.get('seed')} with other options (its {COMPLETE_FILE} differs); pass "
                f"overwrite=True to replace it or choose another root")
        if not _looks_like_build(root):
            raise FileExistsError(f"{root}: exists and holds files other than a synthetic "
                                  f"build ({SCENE}/, {COMPLETE_FILE}); refusing to replace it")
    root.parent.mkdir(parents=True, exist_ok=True)
    world = SyntheticWorld(config, seed)
    tmp = Path(tempfile.mkdtemp(prefix=f".{root.name}.building-", dir=root.parent))
    try:
        _write_build(tmp, world, preset, progress=progress)
        if not overwrite and read_complete(root) == fp:  # built meanwhile by another process
            shutil.rmtree(tmp, ignore_errors=True)
            return root
        if root.exists():
            trash = Path(tempfile.mkdtemp(prefix=f".{root.name}.old-", dir=root.parent))
            os.replace(root, trash / "old")
            shutil.rmtree(trash, ignore_errors=True)
        try:
            os.replace(tmp, root)
        except OSError:
            if read_complete(root) == fp:  # another process finished the same build first
                shutil.rmtree(tmp, ignore_errors=True)
                return root
            raise
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return root


def read_metadata(root: PathLike) -> dict:
    """The ``synthetic.json`` of a build (``root`` as returned by
    :func:`build_synthetic`, or its scene folder)."""
    root = Path(root)
    path = root / METADATA_FILE if (root / METADATA_FILE).is_file() else \
        root / SCENE / METADATA_FILE
    if not path.is_file():
        raise FileNotFoundError(f"synthetic scene metadata not found: {path} (expected a "
                                f"build of build_synthetic)")
    meta = json.loads(path.read_text())
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: field 'format_version' is {meta.get('format_version')!r}, "
                         f"expected {FORMAT_VERSION} (rebuild with overwrite=True)")
    return meta
