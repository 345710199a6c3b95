r"""A procedurally generated, rendered scene in the 7-Scenes layout: the project's
own benchmark where the paper's claim can be tested without any download.

The scene
    A hall (default 12 × 9 × 3.5 m) with a checkered floor, panelled walls of four
    different colours and a ceiling; 20–60 static objects of ten classes, each with
    its own shape (boxes, cylinders, frustums and compositions of them), size
    range and colour family, spread along the walls and in the open floor so that
    most views see several of them; and dynamic objects (``person``, ``car``) that
    walk or drive back and forth between frames. Everything is deterministic
    from ``seed``.

The camera
    A few routes (default one per training sequence), each a smooth closed loop
    of its own radius, centre, direction and height, with a heading that turns
    relative to the motion (looking ahead, sideways, backwards), a slight
    downward pitch and roll. Each sequence is a walk around a route (sequence
    ``k``, counting train then test, walks route ``k mod routes``) that starts
    elsewhere on it and perturbs its centre, size, heading, height and pitch, so
    test poses are new but lie near the training poses, as in 7-Scenes. The test
    splits are ``in_distribution`` (held-out walks of the training routes, with
    the training appearance and density of dynamic objects) and ``shifted``
    (other walks under another appearance: light direction and colour, ambient
    tint, fog, blur, sensor noise, and more dynamic objects); the layout is the
    same. ``test`` is the ``shifted`` split under its 7-Scenes name.

World frame
    Metres, ``z`` up, the floor at ``z = 0``, the hall spanning
    ``[0, Lx] × [0, Ly] × [0, Lz]``. Poses are camera-to-world with the OpenCV
    camera axes (``x`` right, ``y`` down, ``z`` forward). The camera is a centred
    pinhole with focal ``0.8 × width`` pixels (64° horizontal field of view) and
    the pixel convention of :mod:`~org_pyg.data.datasets.render`.

Detections
    The 2-D box of every object with at least ``min_visible`` of the image area
    visible, from the rendered per-pixel object ids (so occlusion and image
    borders are respected): ``[x_min, x_max + 1) × [y_min, y_max + 1)`` of its
    visible pixels. With ``detection_noise`` (default) each box is missed with
    probability ``miss_rate``, its centre shifted by ``N(0, box_jitter × size)``
    and its width / height scaled by ``exp(N(0, box_jitter))``, scores drawn from
    ``U(0.5, 1)``, and ``Poisson(false_positive_rate)`` false boxes of random
    static classes (scores ``U(0.3, 0.6)``) are added per frame. Dynamic objects
    carry their class names, so ``FilterClasses(drop=["person", "car"])`` removes
    them.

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

``SevenScenes(root, "synthetic", split)`` reads it unchanged;
:class:`SyntheticScene` builds it when needed and adds the metadata.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import cv2
import numpy as np

from ...detections import Detections, detection_path, save_npz
from ...stats import (PIXEL_STATS_FILE, POSE_STATS_FILE, PoseStats, compute_pixel_stats,
                      compute_pose_stats, write_pixel_stats, write_pose_stats)
from ..common import RelocDataset
from .render import (Camera, Lighting, Mesh, Raster, box_mesh, concat_meshes, prism_mesh,
                     rasterize, shade, world_points)
from ..seven_scenes import SevenScenes

PathLike = Union[str, os.PathLike]

#: Version of the on-disk format; a build of another version is rebuilt.
FORMAT_VERSION = 2
#: Name of the scene folder under a build's root.
SCENE = "synthetic"
#: Marker file written last into a finished build.
COMPLETE_FILE = "COMPLETE"
#: Metadata file in the scene folder.
METADATA_FILE = "synthetic.json"
#: 3-D object boxes in the scene folder.
OBJECTS_FILE = "objects.npz"

#: Static classes (ids 0..9) and dynamic ones (ids 10, 11).
STATIC_CLASSES: Tuple[str, ...] = ("crate", "barrel", "cabinet", "table", "chair", "sofa",
                                   "bookshelf", "plant", "lamp", "pillar")
DYNAMIC_CLASSES: Tuple[str, ...] = ("person", "car")
CLASS_NAMES: Tuple[str, ...] = STATIC_CLASSES + DYNAMIC_CLASSES

#: The two test splits: held-out walks with the training appearance, and walks
#: under the appearance shift with more dynamic objects.
IN_DISTRIBUTION, SHIFTED = "in_distribution", "shifted"
#: 7-Scenes split names of the synthetic splits.
SPLIT_ALIASES = {"test": SHIFTED}
#: Split → split file written into the scene folder (``test`` is ``shifted``).
SPLIT_FILES = {"train": "TrainSplit.txt", "test": "TestSplit.txt",
               IN_DISTRIBUTION: "InDistributionSplit.txt", SHIFTED: "ShiftedSplit.txt"}

# materials of the procedural textures
_PLAIN, _FLOOR, _WALL, _CEILING, _SHELVES = range(5)


# --------------------------------------------------------------------------- config
@dataclass(frozen=True)
class SyntheticConfig:
    """Everything that defines a synthetic scene besides its seed.

    Attributes:
        width, height: image size in pixels.
        focal_ratio: focal length in units of the image width.
        train_sequences: number of training sequences.
        test_sequences: number of ``shifted`` test sequences (the 7-Scenes ``test``
            split).
        in_distribution_sequences: number of ``in_distribution`` test sequences.
        routes: distinct camera routes (0: one per training sequence); sequence
            ``k`` (train, then shifted, then in-distribution) walks route
            ``k mod routes``.
        frames: frames per sequence (one loop of the trajectory).
        num_objects: static objects (20-60 is the intended range).
        room: hall size ``(Lx, Ly, Lz)`` in metres.
        train_dynamic, test_dynamic: ``(persons, cars)`` per sequence.
        detection_noise: jitter, misses and false positives on (else exact boxes,
            score 1).
        box_jitter: std of the box centre shift (fraction of the box size) and of
            the log of the size scale.
        miss_rate: probability that a visible object is not detected.
        false_positive_rate: mean number of false boxes per frame.
        min_visible: smallest visible area (fraction of the image) detected.
        test_appearance: apply the appearance shift to the shifted split.
    """

    width: int = 160
    height: int = 120
    focal_ratio: float = 0.8
    train_sequences: int = 4
    test_sequences: int = 2
    in_distribution_sequences: int = 2
    routes: int = 0
    frames: int = 100
    num_objects: int = 36
    room: Tuple[float, float, float] = (12.0, 9.0, 3.5)
    train_dynamic: Tuple[int, int] = (2, 1)
    test_dynamic: Tuple[int, int] = (5, 2)
    detection_noise: bool = True
    box_jitter: float = 0.04
    miss_rate: float = 0.08
    false_positive_rate: float = 0.3
    min_visible: float = 0.002
    test_appearance: bool = True

    def __post_init__(self):
        if int(self.in_distribution_sequences) < 0:
            raise ValueError(f"SyntheticConfig: in_distribution_sequences must be >= 0, got "
                             f"{self.in_distribution_sequences!r}")
        for name in ("width", "height", "train_sequences", "test_sequences", "frames"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"SyntheticConfig: {name} must be >= 1, got "
                                 f"{getattr(self, name)!r}")
        if self.routes < 0:
            raise ValueError(f"SyntheticConfig: routes must be >= 0, got {self.routes!r}")
        if not 1 <= self.num_objects <= 200:
            raise ValueError(f"SyntheticConfig: num_objects must be in [1, 200], got "
                             f"{self.num_objects!r}")
        if not 0 <= self.miss_rate < 1:
            raise ValueError(f"SyntheticConfig: miss_rate must be in [0, 1), got "
                             f"{self.miss_rate!r}")
        object.__setattr__(self, "room", tuple(float(v) for v in self.room))
        object.__setattr__(self, "train_dynamic", tuple(int(v) for v in self.train_dynamic))
        object.__setattr__(self, "test_dynamic", tuple(int(v) for v in self.test_dynamic))

    @property
    def camera(self) -> Camera:
        return Camera.centred(self.width, self.height, self.focal_ratio)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}


#: Size presets. ``tiny``: tests (2 + 1 sequences × 12 frames at 80×60, under a
#: second); ``small``: the demo (6 + 2 walks of 3 routes × 80 frames at 160×120,
#: about 10 s); ``full``: benchmarks (6 + 4 × 250 frames at 320×240).
PRESETS: Dict[str, SyntheticConfig] = {
    "tiny": SyntheticConfig(width=80, height=60, train_sequences=2, test_sequences=1,
                            in_distribution_sequences=1, frames=12, num_objects=24),
    "small": SyntheticConfig(train_sequences=6, test_sequences=2, routes=3, frames=80),
    "full": SyntheticConfig(width=320, height=240, train_sequences=6, test_sequences=4,
                            in_distribution_sequences=4, frames=250, num_objects=48),
}


def preset_config(preset: str, **overrides) -> SyntheticConfig:
    """The :class:`SyntheticConfig` of ``preset`` with fields replaced by ``overrides``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown synthetic preset {preset!r}; expected one of "
                         f"{sorted(PRESETS)}")
    fields = {f.name for f in dataclasses.fields(SyntheticConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown synthetic scene option(s) {unknown}; expected fields of "
                         f"SyntheticConfig: {sorted(fields)}")
    return dataclasses.replace(PRESETS[preset], **overrides)


# --------------------------------------------------------------------------- classes
def _jitter_colour(rng: np.random.Generator, base: Sequence[float], spread: float = 0.08):
    return np.clip(np.asarray(base) * rng.uniform(0.85, 1.1) + rng.normal(0, spread, 3),
                   0.03, 1.0)


def _shape(cls: str, rng: np.random.Generator) -> Tuple[Mesh, float]:
    """Local mesh of one object of class ``cls`` (base centred at the origin, front
    towards ``+x``) and the radius of its footprint."""
    u = rng.uniform
    if cls == "crate":
        s = u(0.45, 0.75)
        c = _jitter_colour(rng, (0.78, 0.5, 0.22))
        return box_mesh((0, 0, s / 2), (s, s, s), colour=c), s * 0.71
    if cls == "barrel":
        r, h = u(0.25, 0.35), u(0.8, 1.05)
        c = _jitter_colour(rng, (0.12, 0.3, 0.85))
        return prism_mesh((0, 0, 0), r, r, h, 12, colour=c), r
    if cls == "cabinet":
        w, d, h = u(0.6, 1.0), u(0.4, 0.55), u(1.2, 1.8)
        c = _jitter_colour(rng, (0.45, 0.62, 0.45))
        return box_mesh((0, 0, h / 2), (d, w, h), colour=c), 0.5 * math.hypot(w, d)
    if cls == "table":
        w, d, h = u(1.0, 1.6), u(0.6, 0.9), u(0.7, 0.8)
        c = _jitter_colour(rng, (0.9, 0.9, 0.86), 0.04)
        parts = [box_mesh((0, 0, h - 0.03), (d, w, 0.06), colour=c)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(box_mesh((sx * (d / 2 - 0.06), sy * (w / 2 - 0.06), (h - 0.06) / 2),
                                      (0.06, 0.06, h - 0.06), colour=c * 0.6))
        return concat_meshes(parts), 0.5 * math.hypot(w, d)
    if cls == "chair":
        s, h = u(0.42, 0.5), u(0.42, 0.48)
        c = _jitter_colour(rng, (0.85, 0.12, 0.12))
        parts = [box_mesh((0, 0, h), (s, s, 0.06), colour=c),
                 box_mesh((-s / 2 + 0.03, 0, h + 0.25), (0.06, s, 0.45), colour=c)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(box_mesh((sx * (s / 2 - 0.03), sy * (s / 2 - 0.03), h / 2),
                                      (0.05, 0.05, h), colour=c * 0.5))
        return concat_meshes(parts), 0.71 * s
    if cls == "sofa":
        w, d = u(1.6, 2.2), u(0.8, 0.95)
        c = _jitter_colour(rng, (0.5, 0.22, 0.62))
        parts = [box_mesh((0, 0, 0.22), (d, w, 0.44), colour=c),
                 box_mesh((-d / 2 + 0.12, 0, 0.6), (0.24, w, 0.32), colour=c * 0.85),
                 box_mesh((0, w / 2 - 0.1, 0.55), (d, 0.2, 0.22), colour=c * 0.9),
                 box_mesh((0, -w / 2 + 0.1, 0.55), (d, 0.2, 0.22), colour=c * 0.9)]
        return concat_meshes(parts), 0.5 * math.hypot(w, d)
    if cls == "bookshelf":
        w, d, h = u(0.9, 1.3), u(0.3, 0.4), u(1.8, 2.3)
        c = _jitter_colour(rng, (0.42, 0.25, 0.12))
        return box_mesh((0, 0, h / 2), (d, w, h), colour=c, material=_SHELVES), \
            0.5 * math.hypot(w, d)
    if cls == "plant":
        r, h = u(0.18, 0.25), u(0.7, 1.1)
        pot = _jitter_colour(rng, (0.75, 0.35, 0.2))
        leaves = _jitter_colour(rng, (0.15, 0.65, 0.15))
        parts = [prism_mesh((0, 0, 0), r * 0.8, r, 0.35, 10, colour=pot),
                 prism_mesh((0, 0, 0.35), r * 1.6, 0.03, h, 10, colour=leaves)]
        return concat_meshes(parts), r * 1.6
    if cls == "lamp":
        h = u(1.5, 1.8)
        c = _jitter_colour(rng, (0.97, 0.85, 0.25), 0.04)
        parts = [prism_mesh((0, 0, 0), 0.18, 0.18, 0.04, 10, colour=(0.15, 0.15, 0.15)),
                 prism_mesh((0, 0, 0.04), 0.035, 0.035, h - 0.3, 8, colour=(0.2, 0.2, 0.2)),
                 prism_mesh((0, 0, h - 0.3), 0.3, 0.16, 0.32, 12, colour=c)]
        return concat_meshes(parts), 0.3
    if cls == "pillar":
        r = u(0.2, 0.3)
        c = _jitter_colour(rng, (0.25, 0.72, 0.75), 0.04)
        return prism_mesh((0, 0, 0), r, r, 3.0, 14, colour=c), r
    if cls == "person":
        k = u(0.9, 1.08)
        shirt = rng.uniform(0.1, 0.95, 3)
        trousers = rng.uniform(0.05, 0.5, 3)
        skin = _jitter_colour(rng, (0.85, 0.65, 0.5), 0.05)
        parts = [box_mesh((0, 0, 0.42 * k), (0.22, 0.36, 0.84 * k), colour=trousers),
                 box_mesh((0, 0, 1.14 * k), (0.26, 0.46, 0.6 * k), colour=shirt),
                 box_mesh((0, 0, 1.56 * k), (0.2, 0.18, 0.24 * k), colour=skin)]
        return concat_meshes(parts), 0.3
    if cls == "car":
        L, W = u(2.4, 2.9), u(1.3, 1.5)
        body = rng.uniform(0.1, 0.95, 3)
        parts = [box_mesh((0, 0, 0.5), (L, W, 0.6), colour=body),
                 box_mesh((-0.1, 0, 1.0), (L * 0.55, W * 0.9, 0.42), colour=body * 0.7)]
        for sx in (-1, 1):
            for sy in (-1, 1):
                parts.append(box_mesh((sx * L * 0.32, sy * (W / 2 + 0.02), 0.22),
                                      (0.5, 0.12, 0.44), colour=(0.05, 0.05, 0.05)))
        return concat_meshes(parts), 0.5 * math.hypot(L, W)
    raise ValueError(f"unknown synthetic class {cls!r}; expected one of {list(CLASS_NAMES)}")


_WALL_CLASSES = frozenset({"cabinet", "sofa", "bookshelf"})


def _local_box(mesh: Mesh) -> Tuple[np.ndarray, np.ndarray]:
    """Centre and size ``[3]`` of the axis-aligned box of a local mesh."""
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    return (lo + hi) / 2, hi - lo


def box_corners(centre: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """``[8, 3]`` corners of a box of ``size`` rotated by ``yaw`` about ``z`` around
    its ``centre`` (world, metres)."""
    s = np.asarray(size, np.float64) / 2
    c = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float64)
    cz, sz = math.cos(yaw), math.sin(yaw)
    R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return (c * s) @ R.T + np.asarray(centre, np.float64)


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# --------------------------------------------------------------------------- world parts
@dataclass
class SceneObject:
    """A static object.

    Attributes:
        id: object id (index among the static objects).
        class_name, class_id: its class (id into :data:`CLASS_NAMES`).
        position: ``[3]`` world position of its base centre, metres.
        yaw: rotation about ``z``, radians.
        local: its mesh in object coordinates.
        centre, size: its 3-D bounding box (world centre, size before ``yaw``).
    """

    id: int
    class_name: str
    class_id: int
    position: np.ndarray
    yaw: float
    local: Mesh
    centre: np.ndarray
    size: np.ndarray

    def corners(self) -> np.ndarray:
        return box_corners(self.centre, self.size, self.yaw)


@dataclass
class DynamicObject:
    """A person or car moving back and forth between ``start`` and ``end`` (world
    ``[2]``, metres) at ``speed`` metres per frame, from ``phase`` metres along
    the way."""

    class_name: str
    class_id: int
    local: Mesh
    start: np.ndarray
    end: np.ndarray
    speed: float
    phase: float

    def placement(self, frame: int) -> Tuple[np.ndarray, float]:
        """``(position [3], yaw)`` at ``frame``."""
        d = self.end - self.start
        L = float(np.linalg.norm(d))
        s = (self.phase + self.speed * frame) % (2 * L)
        forward = s <= L
        a = s / L if forward else 2 - s / L
        pos = self.start + a * d
        yaw = math.atan2(d[1], d[0]) + (0.0 if forward else math.pi)
        return np.array([pos[0], pos[1], 0.0]), yaw

    def xy(self, frames: np.ndarray) -> np.ndarray:
        return np.stack([self.placement(int(f))[0][:2] for f in frames])


@dataclass(frozen=True)
class Appearance:
    """How a split looks: lighting, fog, blur, noise and exposure.

    Attributes:
        lighting: the :class:`~org_pyg.data.datasets.render.Lighting`.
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


@dataclass
class Trajectory:
    """One sequence: its name, split, camera-to-world poses ``[F, 4, 4]`` and the
    dynamic objects seen in it."""

    name: str
    number: int
    split: str
    poses: np.ndarray
    dynamic: List[DynamicObject] = field(default_factory=list)


def camera_rotation(heading: float, pitch: float, roll: float) -> np.ndarray:
    """Camera-to-world rotation ``[3, 3]`` (OpenCV camera axes, world ``z`` up)
    looking along ``heading`` (radians from ``+x`` towards ``+y``), raised by
    ``pitch`` (positive up) and rolled by ``roll`` about the optical axis."""
    f = np.array([math.cos(pitch) * math.cos(heading), math.cos(pitch) * math.sin(heading),
                  math.sin(pitch)])
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(f, x)
    c, s = math.cos(roll), math.sin(roll)
    x, y = c * x + s * y, -s * x + c * y
    return np.stack([x, y, f], axis=1)


def _trajectory_poses(route: np.random.Generator, walk: np.random.Generator, frames: int,
                      room) -> np.ndarray:
    """Poses ``[frames, 4, 4]`` of one walk around a route.

    The route (drawn from ``route``) is a closed loop: an ellipse with a second
    harmonic wobble, a direction, and heading offset / height / pitch profiles as
    functions of the angle along the loop, so that a place on the route is seen
    from about the same direction on every walk. The walk (drawn from ``walk``)
    starts anywhere on the loop and perturbs its centre (±0.25 m), radii (±8 %),
    heading (σ 12°), height (±0.1 m), pitch and roll.
    """
    Lx, Ly, _ = room
    s = np.arange(frames) / frames * 2 * math.pi
    centre = np.array([Lx / 2, Ly / 2]) + route.uniform(-0.8, 0.8, 2) * np.array([Lx, Ly]) / 12
    ax = route.uniform(0.12, 0.22) * Lx
    ay = route.uniform(0.12, 0.22) * Ly
    direction = route.choice([-1.0, 1.0])
    w2, p2 = route.uniform(0.15, 0.35), route.uniform(0, 2 * math.pi)
    o0, oa = route.uniform(-math.pi, math.pi), route.uniform(0.3, 0.9)
    om, op = int(route.integers(1, 3)), route.uniform(0, 2 * math.pi)
    h0, hp = route.uniform(1.2, 1.7), route.uniform(0, 2 * math.pi)
    p0, pp = route.uniform(-12, -4), route.uniform(0, 2 * math.pi)
    # the walk
    centre = centre + walk.uniform(-0.25, 0.25, 2)
    ax, ay = ax * walk.uniform(0.92, 1.08), ay * walk.uniform(0.92, 1.08)
    o0 = o0 + np.deg2rad(walk.normal(0, 12))
    h0 = h0 + walk.uniform(-0.1, 0.1)
    p0 = p0 + walk.uniform(-2, 2)
    rp = walk.uniform(0, 2 * math.pi)
    ang = direction * s + walk.uniform(0, 2 * math.pi)
    x = centre[0] + ax * np.cos(ang) + w2 * np.cos(2 * ang + p2)
    y = centre[1] + ay * np.sin(ang) + w2 * np.sin(3 * ang + p2)
    dx = -ax * np.sin(ang) - 2 * w2 * np.sin(2 * ang + p2)
    dy = ay * np.cos(ang) + 3 * w2 * np.cos(3 * ang + p2)
    motion = np.arctan2(direction * dy, direction * dx)
    heading = motion + o0 + oa * np.sin(om * ang + op)
    height = h0 + 0.15 * np.sin(2 * ang + hp)
    pitch = np.deg2rad(p0 + 4 * np.sin(ang + pp))
    roll = np.deg2rad(2.5 * np.sin(3 * s + rp))
    x = np.clip(x, 1.0, Lx - 1.0)
    y = np.clip(y, 1.0, Ly - 1.0)
    poses = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        poses[i, :3, :3] = camera_rotation(heading[i], pitch[i], roll[i])
        poses[i, :3, 3] = (x[i], y[i], height[i])
    return poses


# --------------------------------------------------------------------------- the world
@dataclass
class FrameRender:
    """One rendered frame.

    Attributes:
        colour: uint8 ``[H, W, 3]`` RGB.
        depth: uint16 ``[H, W]`` z-depth in millimetres, 65535 invalid.
        objects: int64 ``[H, W]`` object id per pixel (static ids ``0..N-1``,
            dynamic ``N..``; ``-1`` for the room).
        raster: the :class:`~org_pyg.data.datasets.render.Raster`.
    """

    colour: np.ndarray
    depth: np.ndarray
    objects: np.ndarray
    raster: Raster


class SyntheticWorld:
    r"""The generated scene: static objects, room, trajectories and dynamic
    objects, all drawn from ``seed`` (NumPy ``default_rng`` streams keyed by
    ``(seed, purpose, sequence, frame)``, so any frame can be re-rendered alone).

    Args:
        config: the :class:`SyntheticConfig`.
        seed: the scene seed.

    Attributes:
        camera: the :class:`~org_pyg.data.datasets.render.Camera`.
        objects: the static :class:`SceneObject` list.
        trajectories: ``{sequence name: Trajectory}``, train sequences first.
    """

    def __init__(self, config: SyntheticConfig, seed: int = 0):
        self.config = config
        self.seed = int(seed)
        self.camera = config.camera
        self.trajectories: Dict[str, Trajectory] = {}
        n_train = config.train_sequences
        n_routes = config.routes or n_train
        n_shifted = config.test_sequences
        for k in range(n_train + n_shifted + config.in_distribution_sequences):
            split = ("train" if k < n_train else SHIFTED if k < n_train + n_shifted
                     else IN_DISTRIBUTION)
            route = np.random.default_rng([self.seed, 1, k % n_routes])
            walk = np.random.default_rng([self.seed, 5, k])
            name = f"seq-{k + 1:02d}"
            self.trajectories[name] = Trajectory(
                name, k + 1, split, _trajectory_poses(route, walk, config.frames, config.room))
        self.room_mesh = self._room()
        self.objects = self._place_objects()
        self.static_mesh = concat_meshes([self.room_mesh] + [
            o.local.transformed(_rz(o.yaw), o.position).with_object(o.id)
            for o in self.objects])
        for k, traj in enumerate(self.trajectories.values()):
            traj.dynamic = self._dynamic(traj, k)

    # ----------------------------------------------------------- generation
    def _room(self) -> Mesh:
        Lx, Ly, Lz = self.config.room
        rng = np.random.default_rng([self.seed, 0, 0])
        room = box_mesh((Lx / 2, Ly / 2, Lz / 2), (Lx, Ly, Lz), inward=True)
        # face order of box_mesh: floor, ceiling, y=0, y=Ly, x=0, x=Lx
        walls = np.array([[0.85, 0.8, 0.62], [0.55, 0.7, 0.85], [0.82, 0.6, 0.58],
                          [0.62, 0.8, 0.6]])[rng.permutation(4)]
        room.colours = np.concatenate([[[0.72, 0.72, 0.7], [0.92, 0.92, 0.9]],
                                       walls]).astype(np.float32)
        room.materials = np.array([_FLOOR, _CEILING, _WALL, _WALL, _WALL, _WALL], np.int64)
        return room

    def _camera_xy(self) -> np.ndarray:
        return np.concatenate([t.poses[:, :2, 3] for t in self.trajectories.values()])

    def _place_objects(self) -> List[SceneObject]:
        cfg = self.config
        Lx, Ly, _ = cfg.room
        rng = np.random.default_rng([self.seed, 0, 1])
        cams = self._camera_xy()
        n = cfg.num_objects
        # one of every class first (so each gets a place), then random extras
        first = [STATIC_CLASSES[i] for i in rng.permutation(len(STATIC_CLASSES))][:n]
        classes = first + list(rng.choice(STATIC_CLASSES, max(0, n - len(first))))
        placed: List[Tuple[np.ndarray, float]] = []
        objects: List[SceneObject] = []
        for cls in classes:
            local, radius = _shape(cls, rng)
            for attempt in range(300):
                clearance = 0.6 if attempt < 200 else 0.35
                if cls in _WALL_CLASSES:
                    wall = int(rng.integers(4))
                    depth = local.vertices[:, 0].max() - local.vertices[:, 0].min()
                    off = depth / 2 + 0.05
                    if wall == 0:
                        xy, yaw = np.array([rng.uniform(1, Lx - 1), off]), math.pi / 2
                    elif wall == 1:
                        xy, yaw = np.array([rng.uniform(1, Lx - 1), Ly - off]), -math.pi / 2
                    elif wall == 2:
                        xy, yaw = np.array([off, rng.uniform(1, Ly - 1)]), 0.0
                    else:
                        xy, yaw = np.array([Lx - off, rng.uniform(1, Ly - 1)]), math.pi
                else:
                    m = radius + 0.1
                    xy = np.array([rng.uniform(m, Lx - m), rng.uniform(m, Ly - m)])
                    yaw = float(rng.uniform(-math.pi, math.pi))
                if np.min(np.linalg.norm(cams - xy, axis=1)) < radius + clearance:
                    continue
                if any(np.linalg.norm(p - xy) < r + radius + 0.1 for p, r in placed):
                    continue
                placed.append((xy, radius))
                pos = np.array([xy[0], xy[1], 0.0])
                c_local, size = _local_box(local)
                centre = pos + _rz(yaw) @ c_local
                objects.append(SceneObject(len(objects), cls, CLASS_NAMES.index(cls), pos,
                                           float(yaw), local, centre, size))
                break
        return objects

    def _dynamic(self, traj: Trajectory, k: int) -> List[DynamicObject]:
        cfg = self.config
        Lx, Ly, _ = cfg.room
        rng = np.random.default_rng([self.seed, 2, k])
        persons, cars = cfg.test_dynamic if traj.split == SHIFTED else cfg.train_dynamic
        frames = np.arange(cfg.frames)
        cam = traj.poses[:, :2, 3]
        step = float(np.mean(np.linalg.norm(np.diff(cam, axis=0), axis=1))) if len(cam) > 1 \
            else 0.1
        out: List[DynamicObject] = []
        for cls, count in (("person", persons), ("car", cars)):
            for _ in range(count):
                local, radius = _shape(cls, rng)
                speed = step * (rng.uniform(0.8, 1.3) if cls == "person" else
                                rng.uniform(1.0, 1.6))
                obj = None
                clearance = 0.6 if cls == "person" else 0.3  # metres from the camera path
                for _attempt in range(100):
                    m = radius + 0.3
                    a = np.array([rng.uniform(m, Lx - m), rng.uniform(m, Ly - m)])
                    b = np.array([rng.uniform(m, Lx - m), rng.uniform(m, Ly - m)])
                    if np.linalg.norm(b - a) < 2.0:
                        continue
                    obj = DynamicObject(cls, CLASS_NAMES.index(cls), local, a, b, speed,
                                        float(rng.uniform(0, 2 * np.linalg.norm(b - a))))
                    if np.min(np.linalg.norm(obj.xy(frames) - cam, axis=1)) > radius + clearance:
                        break
                    obj = None
                if obj is not None:
                    out.append(obj)
        return out

    # ----------------------------------------------------------- per frame
    @property
    def sequences(self) -> List[str]:
        return list(self.trajectories)

    def split_sequences(self, split: str) -> List[str]:
        """Sequence names of ``split`` (``train``, ``in_distribution``, ``shifted``;
        ``test`` is ``shifted``)."""
        split = SPLIT_ALIASES.get(split, split)
        return [n for n, t in self.trajectories.items() if t.split == split]

    def frame_mesh(self, seq: str, frame: int) -> Mesh:
        """The static mesh plus the dynamic objects of ``seq`` placed at ``frame``
        (dynamic object ``j`` gets id ``len(objects) + j``)."""
        traj = self.trajectories[seq]
        n = len(self.objects)
        parts = [self.static_mesh]
        for j, d in enumerate(traj.dynamic):
            pos, yaw = d.placement(frame)
            parts.append(d.local.transformed(_rz(yaw), pos).with_object(n + j))
        return concat_meshes(parts)

    def object_boxes(self, seq: str, frame: int) -> Tuple[np.ndarray, np.ndarray]:
        """3-D boxes of every object id in ``seq`` at ``frame``: corners ``[M, 8, 3]``
        (world, metres) and class ids ``[M]``, indexed by object id."""
        corners = [o.corners() for o in self.objects]
        ids = [o.class_id for o in self.objects]
        for d in self.trajectories[seq].dynamic:
            pos, yaw = d.placement(frame)
            c, size = _local_box(d.local)
            corners.append(box_corners(pos + _rz(yaw) @ c, size, yaw))
            ids.append(d.class_id)
        return np.stack(corners), np.asarray(ids, np.int64)

    def appearance(self, split: str) -> Appearance:
        if SPLIT_ALIASES.get(split, split) == SHIFTED and self.config.test_appearance:
            return TEST_APPEARANCE
        return TRAIN_APPEARANCE

    def render(self, seq: str, frame: int,
               appearance: Optional[Appearance] = None) -> FrameRender:
        """Render frame ``frame`` of sequence ``seq`` (with its split's appearance
        unless ``appearance`` is given)."""
        traj = self.trajectories[seq]
        pose = traj.poses[frame]
        mesh = self.frame_mesh(seq, frame)
        cam = self.camera
        raster = rasterize(mesh, pose, cam)
        look = self.appearance(traj.split) if appearance is None else appearance
        albedo = _texture(raster, mesh, pose, cam)
        lin = shade(raster, mesh, look.lighting, albedo)
        z = np.where(np.isfinite(raster.depth), raster.depth, 1e3).astype(np.float32)
        if math.isfinite(look.fog_distance):
            a = np.exp(-z / look.fog_distance)[..., None]
            lin = lin * a + np.asarray(look.fog_colour, np.float32) * (1 - a)
        img = np.clip(lin * look.exposure, 0, 1) ** (1 / 2.2)
        if look.blur > 0:
            img = cv2.GaussianBlur(img, (0, 0), look.blur * cam.width / 160)
        if look.noise > 0:
            rng = np.random.default_rng([self.seed, 3, traj.number, frame])
            img = img + rng.normal(0, look.noise, img.shape).astype(np.float32)
        colour = np.clip(np.round(img * 255), 0, 255).astype(np.uint8)
        mm = np.round(raster.depth.astype(np.float64) * 1000)
        depth = np.where(np.isfinite(mm) & (mm < 65535), mm, 65535).astype(np.uint16)
        return FrameRender(colour, depth, raster.objects(mesh), raster)

    def detections(self, seq: str, frame: int, render: Optional[FrameRender] = None,
                   noise: Optional[bool] = None) -> Detections:
        """Detections of frame ``frame`` of ``seq`` (see the module docstring);
        ``noise`` overrides the config's ``detection_noise``."""
        if render is None:
            render = self.render(seq, frame)
        cfg = self.config
        noise = cfg.detection_noise if noise is None else noise
        _, class_ids = self.object_boxes(seq, frame)
        boxes, ids = visible_boxes(render.objects, len(class_ids),
                                   max(4, int(math.ceil(cfg.min_visible * cfg.width
                                                        * cfg.height))))
        W, H = cfg.width, cfg.height
        cls = class_ids[ids]
        if not noise:
            scores = np.ones(len(ids), np.float32)
        else:
            traj = self.trajectories[seq]
            rng = np.random.default_rng([self.seed, 4, traj.number, frame])
            keep = rng.random(len(ids)) >= cfg.miss_rate
            boxes, cls = boxes[keep], cls[keep]
            n = len(cls)
            j = cfg.box_jitter
            boxes = boxes.copy()
            boxes[:, 0] += rng.normal(0, j, n) * boxes[:, 2]
            boxes[:, 1] += rng.normal(0, j, n) * boxes[:, 3]
            boxes[:, 2:] *= np.exp(rng.normal(0, j, (n, 2)))
            scores = rng.uniform(0.5, 1.0, n)
            nf = int(rng.poisson(cfg.false_positive_rate))
            fp = np.stack([rng.uniform(0.05, 0.95, nf), rng.uniform(0.05, 0.95, nf),
                           rng.uniform(0.05, 0.3, nf), rng.uniform(0.05, 0.3, nf)], axis=1)
            boxes = np.concatenate([boxes, fp.reshape(-1, 4)])
            cls = np.concatenate([cls, rng.integers(0, len(STATIC_CLASSES), nf)])
            scores = np.concatenate([scores, rng.uniform(0.3, 0.6, nf)])
            boxes = _clip_boxes(boxes, W, H)
            order = np.argsort(-scores, kind="stable")
            boxes, cls, scores = boxes[order], cls[order], scores[order]
        return Detections(boxes, cls, scores, [CLASS_NAMES[c] for c in cls.tolist()], (W, H))


def visible_boxes(objects: np.ndarray, num_objects: int, min_pixels: int = 1
                  ) -> Tuple[np.ndarray, np.ndarray]:
    """Boxes of the visible pixels of each object in an object-id image.

    Args:
        objects: int ``[H, W]`` object id per pixel (``< 0``: none).
        num_objects: ids range over ``0..num_objects-1``.
        min_pixels: objects with fewer visible pixels are left out.

    Returns:
        float32 ``[n, 4]`` boxes ``cx, cy, w, h`` normalised by the image size,
        spanning ``[x_min, x_max + 1) × [y_min, y_max + 1)`` in pixels, and the
        int64 ``[n]`` object ids, ascending.
    """
    H, W = objects.shape
    flat = objects.ravel()
    valid = flat >= 0
    o = flat[valid]
    rows, cols = np.divmod(np.flatnonzero(valid), W)
    count = np.bincount(o, minlength=num_objects)
    x0 = np.full(num_objects, W)
    x1 = np.full(num_objects, -1)
    y0 = np.full(num_objects, H)
    y1 = np.full(num_objects, -1)
    np.minimum.at(x0, o, cols)
    np.maximum.at(x1, o, cols)
    np.minimum.at(y0, o, rows)
    np.maximum.at(y1, o, rows)
    ids = np.flatnonzero(count >= max(1, min_pixels))
    x0, x1, y0, y1 = x0[ids], x1[ids] + 1, y0[ids], y1[ids] + 1
    boxes = np.stack([(x0 + x1) / 2 / W, (y0 + y1) / 2 / H, (x1 - x0) / W, (y1 - y0) / H],
                     axis=1).astype(np.float32).reshape(-1, 4)
    return boxes, ids.astype(np.int64)


def _clip_boxes(boxes: np.ndarray, W: int, H: int) -> np.ndarray:
    x1 = np.clip(boxes[:, 0] - boxes[:, 2] / 2, 0, 1)
    x2 = np.clip(boxes[:, 0] + boxes[:, 2] / 2, 0, 1)
    y1 = np.clip(boxes[:, 1] - boxes[:, 3] / 2, 0, 1)
    y2 = np.clip(boxes[:, 1] + boxes[:, 3] / 2, 0, 1)
    out = np.stack([(x1 + x2) / 2, (y1 + y2) / 2, x2 - x1, y2 - y1], axis=1)
    return out.astype(np.float32).reshape(-1, 4)


def _texture(raster: Raster, mesh: Mesh, pose: np.ndarray, cam: Camera) -> np.ndarray:
    """Per-pixel albedo ``[H, W, 3]``: flat colours, with procedural patterns in
    world coordinates on the floor (checker), walls (panels and a dado band),
    ceiling (tiles) and shelves (horizontal bands)."""
    hit = raster.face >= 0
    H, W = raster.face.shape
    albedo = np.zeros((H, W, 3), np.float32)
    faces = raster.face[hit]
    albedo[hit] = mesh.colours[faces]
    mat = np.full((H, W), -1, np.int64)
    mat[hit] = mesh.materials[faces]
    textured = mat > _PLAIN
    if not textured.any():
        return albedo
    p = world_points(raster, pose, cam)[textured]
    m = mat[textured]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    k = np.ones(len(m), np.float64)
    floor = m == _FLOOR
    chk = (np.floor(x[floor] / 0.75) + np.floor(y[floor] / 0.75)) % 2
    k[floor] = (0.72 + 0.28 * chk) * (1 + 0.06 * np.sin(9 * x[floor]) * np.sin(7 * y[floor]))
    wall = m == _WALL
    along = x[wall] + y[wall]
    k[wall] = np.where(np.abs((along % 1.5) - 0.75) > 0.7, 0.7, 1.0) * np.where(
        z[wall] < 1.0, 0.82, 1.0) * np.where(np.abs(z[wall] - 1.0) < 0.04, 0.6, 1.0)
    ceil = m == _CEILING
    k[ceil] = np.where((np.abs(x[ceil] % 1.2 - 0.6) > 0.56) | (np.abs(y[ceil] % 1.2 - 0.6)
                                                                 > 0.56), 0.8, 1.0)
    shelves = m == _SHELVES
    k[shelves] = np.where((z[shelves] % 0.4) < 0.05, 1.6, 0.85)
    albedo[textured] *= k[:, None].astype(np.float32)
    return albedo


# --------------------------------------------------------------------------- build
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


# --------------------------------------------------------------------------- dataset
class SyntheticScene(SevenScenes):
    r"""The synthetic scene as a dataset, built into the cache on first use.

    Args:
        root (str or Path, optional): the build folder (see
            :func:`build_synthetic`); default the cache.
        preset (str): ``"tiny"``, ``"small"`` or ``"full"``.
        seed (int): the scene seed.
        split (str): ``"train"``, ``"in_distribution"`` (held-out walks, training
            appearance) or ``"shifted"`` (appearance-shifted, more dynamic objects;
            ``"test"`` is the same frames).
        options (dict, optional): :class:`SyntheticConfig` fields to override.
        build (bool): build when missing (else a missing build is an error).
        **kwargs: see :class:`~org_pyg.data.datasets.common.RelocDataset`
            (``image_size``, ``detections``, ``transform``, ...).

    Targets are normalised by the training split's ``pose_stats.txt`` (mean /
    std of the camera centres), images by its ``stats.txt``.

    Attributes (besides :class:`SevenScenes`'):
        metadata (dict): the build's ``synthetic.json``.
        class_names (list of str): class of each class id.
        world: the :class:`SyntheticWorld` (generated on first access).
    """

    name = "synthetic"

    def __init__(self, root: Optional[PathLike] = None, preset: str = "small", seed: int = 0,
                 split: str = "train", *, options: Optional[dict] = None, build: bool = True,
                 **kwargs):
        options = dict(options or {})
        if build:
            root = build_synthetic(preset, seed, root=root, **options)
        else:
            root = Path(root) if root is not None else cache_dir() / build_name(
                preset, seed, **options)
            if read_complete(root) is None:
                raise FileNotFoundError(f"{root}: no finished synthetic build ({COMPLETE_FILE} "
                                        f"missing); build it with build_synthetic or "
                                        f"`org-pyg synth`")
        self.preset, self.seed, self.options = preset, int(seed), options
        super().__init__(root, SCENE, split, **kwargs)
        self.metadata = read_metadata(self.root / SCENE)
        self.class_names: List[str] = list(self.metadata["class_names"])
        self._world: Optional[SyntheticWorld] = None

    @property
    def world(self) -> SyntheticWorld:
        if self._world is None:
            m = self.metadata
            cfg = SyntheticConfig(**{k: tuple(v) if isinstance(v, list) else v
                                     for k, v in m["config"].items()})
            self._world = SyntheticWorld(cfg, m["seed"])
        return self._world

    def intrinsics(self, index: int = 0) -> np.ndarray:
        """``[3, 3]`` camera matrix in pixels of the stored image."""
        i = self.metadata["intrinsics"]
        return np.array([[i["fx"], 0, i["cx"]], [0, i["fy"], i["cy"]], [0, 0, 1]], np.float64)

    @classmethod
    def training_pose_stats(cls, dataset: RelocDataset) -> PoseStats:
        """Mean / std of the training camera centres (the build writes these)."""
        return compute_pose_stats(dataset.poses)

    @classmethod
    def write_stats(cls, root: PathLike, scene: str = SCENE, **kwargs):
        """Recompute ``pose_stats.txt`` / ``stats.txt`` of a build (``root`` as
        returned by :func:`build_synthetic`); arguments as
        :meth:`RelocDataset.write_stats`, pose statistics computed from the poses."""
        kwargs.setdefault("pose_mode", "computed")
        return SevenScenes.write_stats.__func__(SevenScenes, root, scene, **kwargs)

    def __repr__(self) -> str:
        return (f"SyntheticScene(preset={self.preset!r}, seed={self.seed}, split="
                f"{self.split!r}, frames={len(self)}, root={str(self.root)!r})")


__all__ = ["SyntheticScene", "SyntheticWorld", "SyntheticConfig", "PRESETS", "SCENE",
           "CLASS_NAMES", "STATIC_CLASSES", "DYNAMIC_CLASSES", "build_synthetic",
           "build_name", "cache_dir", "read_metadata", "read_complete", "visible_boxes",
           "preset_config", "box_corners", "camera_rotation", "Appearance",
           "TRAIN_APPEARANCE", "TEST_APPEARANCE", "FrameRender",
           "IN_DISTRIBUTION", "SHIFTED", "SPLIT_FILES"]
