"""The generated world (:class:`SyntheticWorld`): room, static objects, camera
trajectories and dynamic objects drawn from the seed, and per frame the rendered
colour, depth and object ids (:class:`FrameRender`) and the detections: the 2-D box
of every object with at least ``min_visible`` of the image area visible, from the
object-id image (:func:`visible_boxes`: occlusion and image borders respected), with
``detection_noise`` missed with probability ``miss_rate``, its centre shifted by
``N(0, box_jitter × size)`` and its width / height scaled by ``exp(N(0,
box_jitter))``, scores ``U(0.5, 1)``, plus ``Poisson(false_positive_rate)`` false
boxes of random static classes (scores ``U(0.3, 0.6)``) per frame."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, List, Optional, Tuple

import cv2
import numpy as np

from ...detections import Detections
from .appearance import TEST_APPEARANCE, TRAIN_APPEARANCE, Appearance
from .config import IN_DISTRIBUTION, SHIFTED, SPLIT_ALIASES, SyntheticConfig
from .objects import (CLASS_NAMES, STATIC_CLASSES, WALL_CLASSES, DynamicObject, SceneObject,
                      box_corners, object_shape)
from .render import Mesh, Raster, box_mesh, concat_meshes, rasterize, shade
from .texture import CEILING, FLOOR, WALL, texture
from .trajectory import Trajectory, trajectory_poses


def _local_box(mesh: Mesh) -> Tuple[np.ndarray, np.ndarray]:
    """Centre and size ``[3]`` of the axis-aligned box of a local mesh."""
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    return (lo + hi) / 2, hi - lo


def _rz(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@dataclass
class FrameRender:
    """One rendered frame.

    Attributes:
        colour: uint8 ``[H, W, 3]`` RGB.
        depth: uint16 ``[H, W]`` z-depth in millimetres, 65535 invalid.
        objects: int64 ``[H, W]`` object id per pixel (static ids ``0..N-1``,
            dynamic ``N..``; ``-1`` for the room).
        raster: the :class:`~org_pyg.data.datasets.synthetic.render.Raster`.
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
        camera: the :class:`~org_pyg.data.datasets.synthetic.render.Camera`.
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
                name, k + 1, split, trajectory_poses(route, walk, config.frames, config.room))
        self.room_mesh = self._room()
        self.objects = self._place_objects()
        self.static_mesh = concat_meshes([self.room_mesh] + [
            o.local.transformed(_rz(o.yaw), o.position).with_object(o.id)
            for o in self.objects])
        for k, traj in enumerate(self.trajectories.values()):
            traj.dynamic = self._dynamic(traj, k)

    @classmethod
    def from_metadata(cls, metadata: dict) -> "SyntheticWorld":
        """The world of a build, from its ``synthetic.json``
        (:func:`~org_pyg.data.datasets.synthetic.build.read_metadata`)."""
        config = SyntheticConfig(**{k: tuple(v) if isinstance(v, list) else v
                                    for k, v in metadata["config"].items()})
        return cls(config, metadata["seed"])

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
        room.materials = np.array([FLOOR, CEILING, WALL, WALL, WALL, WALL], np.int64)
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
            local, radius = object_shape(cls, rng)
            for attempt in range(300):
                clearance = 0.6 if attempt < 200 else 0.35
                if cls in WALL_CLASSES:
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
                local, radius = object_shape(cls, rng)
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
        albedo = texture(raster, mesh, pose, cam)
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
