"""The camera: a few routes, each a smooth closed loop of its own radius, centre,
direction and height, with a heading that turns relative to the motion (looking
ahead, sideways, backwards), a slight downward pitch and roll; a sequence
(:class:`Trajectory`) is a walk around a route that starts elsewhere on it and
perturbs its centre, size, heading, height and pitch (:func:`trajectory_poses`), so
test poses are new but lie near the training poses, as in 7-Scenes."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List

import numpy as np

from .objects import DynamicObject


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


def trajectory_poses(route: np.random.Generator, walk: np.random.Generator, frames: int,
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
