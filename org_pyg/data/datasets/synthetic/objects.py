"""The objects of the scene: the class-name tables, one procedural mesh per class
(boxes, cylinders, frustums and compositions of them, each with its size range and
colour family), their 3-D boxes (:func:`box_corners`), and the placed static
(:class:`SceneObject`) and moving (:class:`DynamicObject`) objects."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence, Tuple

import numpy as np

from .render import Mesh, box_mesh, concat_meshes, prism_mesh
from .texture import SHELVES

#: Static classes (ids 0..9) and dynamic ones (ids 10, 11).
STATIC_CLASSES: Tuple[str, ...] = ("crate", "barrel", "cabinet", "table", "chair", "sofa",
                                   "bookshelf", "plant", "lamp", "pillar")
DYNAMIC_CLASSES: Tuple[str, ...] = ("person", "car")
CLASS_NAMES: Tuple[str, ...] = STATIC_CLASSES + DYNAMIC_CLASSES


def _jitter_colour(rng: np.random.Generator, base: Sequence[float], spread: float = 0.08):
    return np.clip(np.asarray(base) * rng.uniform(0.85, 1.1) + rng.normal(0, spread, 3),
                   0.03, 1.0)


def object_shape(cls: str, rng: np.random.Generator) -> Tuple[Mesh, float]:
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
        return box_mesh((0, 0, h / 2), (d, w, h), colour=c, material=SHELVES), \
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


#: Classes placed against a wall, facing the room.
WALL_CLASSES = frozenset({"cabinet", "sofa", "bookshelf"})


def box_corners(centre: np.ndarray, size: np.ndarray, yaw: float) -> np.ndarray:
    """``[8, 3]`` corners of a box of ``size`` rotated by ``yaw`` about ``z`` around
    its ``centre`` (world, metres)."""
    s = np.asarray(size, np.float64) / 2
    c = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], np.float64)
    cz, sz = math.cos(yaw), math.sin(yaw)
    R = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return (c * s) @ R.T + np.asarray(centre, np.float64)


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
