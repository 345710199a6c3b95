r"""A small z-buffered polygon rasteriser in numpy / OpenCV.

Geometry is a :class:`Mesh` of planar convex polygons (triangles, quads and the
n-gon caps of prisms) in a world frame, metres. A camera is a pinhole
(:class:`Camera`) with the OpenCV axes: ``x`` right, ``y`` down, ``z`` forward;
poses are camera-to-world ``[4, 4]`` matrices, so a world point ``X`` lies at
``R^T (X - t)`` in the camera frame.

Pixel convention: pixel ``(i, j)`` (row, column) covers ``[j, j + 1) x [i, i + 1)``
in image coordinates and its centre is ``(j + 0.5, i + 0.5)``; the principal point
of a centred camera is ``(W / 2, H / 2)``. A point projects to
``u = fx x / z + cx``, ``v = fy y / z + cy``.

:func:`rasterize` draws every front-facing polygon (after clipping it to the
view frustum) on the pixels whose centres it covers (edge functions over its
bounding box) and keeps, per pixel, the nearest one: the inverse depth ``1 / z``
of a plane is affine in ``(u, v)``, so each polygon's exact per-pixel depth is one
multiply-add over its bounding box, tested against the z-buffer. The result is a
per-pixel polygon index and z-depth, from which :func:`shade` makes a Lambert-lit
colour image and callers read object ids. Silhouettes are exact to the pixel
centres: an object's visible-pixel box lies within half a pixel of the
projection of its geometry.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

#: Frustum margin in pixels for clipping (polygons are clipped slightly outside the image).
_MARGIN = 2.0


@dataclass(frozen=True)
class Camera:
    """A pinhole camera.

    Attributes:
        width, height: image size in pixels.
        fx, fy: focal lengths in pixels.
        cx, cy: principal point in pixels (see the module's pixel convention).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def centred(cls, width: int, height: int, focal_ratio: float = 0.8) -> "Camera":
        """Square pixels, focal ``focal_ratio * width``, principal point at the centre
        (``focal_ratio = 0.8`` gives a horizontal field of view of 64°)."""
        f = float(focal_ratio) * width
        return cls(int(width), int(height), f, f, width / 2.0, height / 2.0)

    @property
    def K(self) -> np.ndarray:
        """``[3, 3]`` camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def project(self, points_cam: np.ndarray) -> np.ndarray:
        """``[..., 3]`` camera-frame points (``z > 0``) → ``[..., 2]`` pixels ``(u, v)``."""
        p = np.asarray(points_cam, dtype=np.float64)
        return np.stack([self.fx * p[..., 0] / p[..., 2] + self.cx,
                         self.fy * p[..., 1] / p[..., 2] + self.cy], axis=-1)


def world_to_camera(points: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """``[..., 3]`` world points → camera frame, for a camera-to-world ``pose [4, 4]``."""
    pose = np.asarray(pose, dtype=np.float64)
    return (np.asarray(points, dtype=np.float64) - pose[:3, 3]) @ pose[:3, :3]


@dataclass
class Mesh:
    r"""Planar convex polygons.

    Attributes:
        vertices: float64 ``[V, 3]`` world coordinates, metres.
        faces: int64 ``[F, P]`` vertex indices of each polygon, counter-clockwise
            seen from its front (outside), padded to ``P`` columns by repeating the
            first vertex.
        counts: int64 ``[F]`` number of vertices of each polygon (``>= 3``).
        colours: float32 ``[F, 3]`` linear RGB albedo in ``[0, 1]``.
        objects: int64 ``[F]`` object id of each polygon (``-1``: scenery).
        materials: int64 ``[F]`` material id (free for the caller's textures).
    """

    vertices: np.ndarray
    faces: np.ndarray
    counts: np.ndarray
    colours: np.ndarray
    objects: np.ndarray
    materials: np.ndarray

    @classmethod
    def empty(cls) -> "Mesh":
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, np.int64),
                   np.zeros((0, 3), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64))

    @classmethod
    def from_polygons(cls, vertices: np.ndarray, polygons: Sequence[Sequence[int]],
                      colour: Sequence[float], obj: int = -1, material: int = 0) -> "Mesh":
        """One mesh from polygons (lists of vertex indices), one colour for all."""
        P = max(len(p) for p in polygons)
        faces = np.array([list(p) + [p[0]] * (P - len(p)) for p in polygons], np.int64)
        F = len(polygons)
        return cls(np.asarray(vertices, np.float64), faces,
                   np.array([len(p) for p in polygons], np.int64),
                   np.tile(np.asarray(colour, np.float32), (F, 1)),
                   np.full(F, obj, np.int64), np.full(F, material, np.int64))

    @property
    def num_faces(self) -> int:
        return int(self.faces.shape[0])

    def transformed(self, R: np.ndarray, t: np.ndarray) -> "Mesh":
        """The mesh with vertices mapped by ``X -> R X + t``."""
        return Mesh(self.vertices @ np.asarray(R).T + np.asarray(t), self.faces, self.counts,
                    self.colours, self.objects, self.materials)

    def with_object(self, obj: int) -> "Mesh":
        return Mesh(self.vertices, self.faces, self.counts, self.colours,
                    np.full_like(self.objects, obj), self.materials)

    def normals(self) -> np.ndarray:
        """float64 ``[F, 3]`` unit outward normals (Newell's method)."""
        v = self.vertices[self.faces]                       # [F, P, 3]
        w = np.roll(v, -1, axis=1)
        n = np.stack([((v[..., 1] - w[..., 1]) * (v[..., 2] + w[..., 2])).sum(1),
                      ((v[..., 2] - w[..., 2]) * (v[..., 0] + w[..., 0])).sum(1),
                      ((v[..., 0] - w[..., 0]) * (v[..., 1] + w[..., 1])).sum(1)], axis=1)
        return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)


def concat_meshes(meshes: Sequence[Mesh]) -> Mesh:
    """One mesh holding all polygons of ``meshes`` (faces padded to a common width)."""
    meshes = [m for m in meshes if m.num_faces]
    if not meshes:
        return Mesh.empty()
    P = max(m.faces.shape[1] for m in meshes)
    faces, offset = [], 0
    for m in meshes:
        f = m.faces + offset
        if f.shape[1] < P:
            f = np.concatenate([f, np.repeat(f[:, :1], P - f.shape[1], axis=1)], axis=1)
        faces.append(f)
        offset += m.vertices.shape[0]
    return Mesh(np.concatenate([m.vertices for m in meshes]), np.concatenate(faces),
                np.concatenate([m.counts for m in meshes]),
                np.concatenate([m.colours for m in meshes]),
                np.concatenate([m.objects for m in meshes]),
                np.concatenate([m.materials for m in meshes]))


# --------------------------------------------------------------------------- primitives
def _rot_z(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def box_mesh(centre: Sequence[float], size: Sequence[float], yaw: float = 0.0,
             colour: Sequence[float] = (0.5, 0.5, 0.5), obj: int = -1, material: int = 0,
             inward: bool = False) -> Mesh:
    """An oriented box: ``centre`` ``[3]``, ``size`` ``(sx, sy, sz)`` metres before
    the rotation by ``yaw`` (radians) about the world ``z`` axis; six quads facing
    out (``inward=True``: facing in, for a room seen from inside)."""
    sx, sy, sz = (float(s) / 2 for s in size)
    corners = np.array([[x, y, z] for z in (-sz, sz) for y in (-sy, sy) for x in (-sx, sx)])
    # vertex k = x + 2 y + 4 z bits; quads counter-clockwise seen from outside
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2),
             (1, 3, 7, 5)]
    if inward:
        quads = [q[::-1] for q in quads]
    v = corners @ _rot_z(yaw).T + np.asarray(centre, np.float64)
    return Mesh.from_polygons(v, quads, colour, obj, material)


def prism_mesh(base: Sequence[float], r_bottom: float, r_top: float, height: float,
               sides: int = 12, yaw: float = 0.0, colour: Sequence[float] = (0.5, 0.5, 0.5),
               obj: int = -1, material: int = 0) -> Mesh:
    """A vertical cylinder / frustum / (nearly) cone: ``sides`` quads and two
    ``sides``-gon caps; ``base`` ``[3]`` is the centre of the bottom cap, radii and
    ``height`` in metres (``r_top`` may be 0: the top cap is then dropped)."""
    a = yaw + 2 * np.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(sides)], axis=1)
    bottom = ring * r_bottom
    top = ring * max(r_top, 1e-4) + np.array([0.0, 0.0, height])
    v = np.concatenate([bottom, top]) + np.asarray(base, np.float64)
    polys: List[Sequence[int]] = [(i, (i + 1) % sides, sides + (i + 1) % sides, sides + i)
                                  for i in range(sides)]
    polys.append(tuple(range(sides - 1, -1, -1)))
    if r_top > 0:
        polys.append(tuple(range(sides, 2 * sides)))
    return Mesh.from_polygons(v, polys, colour, obj, material)


# --------------------------------------------------------------------------- rasteriser
@dataclass
class Raster:
    """Per-pixel output of :func:`rasterize`.

    Attributes:
        face: int64 ``[H, W]`` polygon index into the mesh, ``-1`` where nothing
            was drawn.
        depth: float32 ``[H, W]`` z-depth (distance along the optical axis),
            metres; ``inf`` where nothing was drawn.
    """

    face: np.ndarray
    depth: np.ndarray

    def objects(self, mesh: Mesh) -> np.ndarray:
        """int64 ``[H, W]`` object id per pixel (``-1``: scenery or nothing)."""
        out = np.full(self.face.shape, -1, np.int64)
        hit = self.face >= 0
        out[hit] = mesh.objects[self.face[hit]]
        return out


def _frustum_planes(cam: Camera, near: float) -> np.ndarray:
    """``[5, 4]`` planes ``(a, b, c, d)``, inside where ``a x + b y + c z + d >= 0``."""
    m = _MARGIN
    return np.array([[0.0, 0.0, 1.0, -near],
                     [cam.fx, 0.0, cam.cx + m, 0.0],
                     [-cam.fx, 0.0, cam.width + m - cam.cx, 0.0],
                     [0.0, cam.fy, cam.cy + m, 0.0],
                     [0.0, -cam.fy, cam.height + m - cam.cy, 0.0]])


def _clip_polygon(poly: np.ndarray, planes: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clipping of a convex polygon ``[n, 3]`` by ``planes``."""
    for plane in planes:
        if len(poly) == 0:
            break
        d = poly @ plane[:3] + plane[3]
        out = []
        n = len(poly)
        for i in range(n):
            a, b = poly[i], poly[(i + 1) % n]
            da, db = d[i], d[(i + 1) % n]
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                out.append(a + (b - a) * (da / (da - db)))
        poly = np.array(out) if out else np.zeros((0, 3))
    return poly


def rasterize(mesh: Mesh, pose: np.ndarray, cam: Camera, near: float = 0.05) -> Raster:
    """Draw ``mesh`` seen from the camera-to-world ``pose`` ``[4, 4]`` (metres).

    Back faces (normal pointing away from the camera) are culled, the rest clipped
    to the view frustum and the near plane ``z = near`` metres; each pixel keeps
    the polygon nearest along the optical axis (ties: the later polygon loses).
    """
    H, W = cam.height, cam.width
    face_buf = np.full((H, W), -1, np.int64)
    iz_buf = np.zeros((H, W), np.float64)          # inverse depth; 0 = nothing
    if mesh.num_faces == 0:
        return Raster(face_buf, np.full((H, W), np.inf, np.float32))
    pose = np.asarray(pose, dtype=np.float64)
    R, t = pose[:3, :3], pose[:3, 3]
    normals_w = mesh.normals()
    first = mesh.vertices[mesh.faces[:, 0]]
    front = np.einsum("fi,fi->f", normals_w, first - t) < 0
    vc = world_to_camera(mesh.vertices, pose)
    polys = vc[mesh.faces]                                          # [F, P, 3]
    planes = _frustum_planes(cam, near)
    dist = polys @ planes[:, :3].T + planes[:, 3]                   # [F, P, 5]
    outside = (dist < 0).all(axis=1).any(axis=1)
    inside = (dist >= 0).all(axis=(1, 2))
    normals_c = normals_w @ R                                       # [F, 3]
    us = np.arange(W) + 0.5
    vs = np.arange(H) + 0.5
    for f in np.flatnonzero(front & ~outside):
        poly = polys[f, :mesh.counts[f]]
        if not inside[f]:
            poly = _clip_polygon(poly, planes)
            if len(poly) < 3:
                continue
        n = normals_c[f]
        d = float(n @ poly[0])
        if d >= -1e-12:  # plane through the camera centre: seen edge-on
            continue
        uv = cam.project(poly)
        x0 = max(int(np.floor(uv[:, 0].min() - 0.5)), 0)
        x1 = min(int(np.ceil(uv[:, 0].max() + 0.5)), W)
        y0 = max(int(np.floor(uv[:, 1].min() - 0.5)), 0)
        y1 = min(int(np.ceil(uv[:, 1].max() + 0.5)), H)
        if x1 <= x0 or y1 <= y0:
            continue
        # pixel centres inside the polygon: all edge functions of one sign
        area = float(np.sum(uv[:, 0] * np.roll(uv[:, 1], -1) - np.roll(uv[:, 0], -1) * uv[:, 1]))
        if area == 0.0:
            continue
        pu = us[None, x0:x1]
        pv = vs[y0:y1, None]
        mask = np.ones((y1 - y0, x1 - x0), bool)
        sign = 1.0 if area > 0 else -1.0
        for (ua, va), (ub, vb) in zip(uv, np.roll(uv, -1, axis=0)):
            mask &= sign * ((ub - ua) * (pv - va) - (vb - va) * (pu - ua)) >= 0
        # 1/z = (n . r) / d with r = ((u - cx) / fx, (v - cy) / fy, 1)
        a = n[0] / (cam.fx * d)
        b = n[1] / (cam.fy * d)
        c = (n[2] - n[0] * cam.cx / cam.fx - n[1] * cam.cy / cam.fy) / d
        iz = a * us[None, x0:x1] + b * vs[y0:y1, None] + c
        iz = np.minimum(iz, 1.0 / near)
        zb = iz_buf[y0:y1, x0:x1]
        win = mask & (iz > zb)
        zb[win] = iz[win]
        face_buf[y0:y1, x0:x1][win] = f
    depth = np.full((H, W), np.inf, np.float32)
    hit = face_buf >= 0
    depth[hit] = (1.0 / iz_buf[hit]).astype(np.float32)
    return Raster(face_buf, depth)


# --------------------------------------------------------------------------- shading
@dataclass(frozen=True)
class Lighting:
    """A directional light plus ambient light.

    Attributes:
        direction: ``[3]`` world direction *towards* the light (normalised on use).
        colour: ``[3]`` linear RGB intensity of the light.
        ambient: ``[3]`` linear RGB ambient intensity.
    """

    direction: Tuple[float, float, float] = (0.3, 0.2, 1.0)
    colour: Tuple[float, float, float] = (0.75, 0.75, 0.75)
    ambient: Tuple[float, float, float] = (0.35, 0.35, 0.35)


def world_points(raster: Raster, pose: np.ndarray, cam: Camera) -> np.ndarray:
    """float64 ``[H, W, 3]`` world point of every pixel centre (``inf`` where
    nothing was drawn)."""
    H, W = raster.depth.shape
    u = (np.arange(W) + 0.5 - cam.cx) / cam.fx
    v = (np.arange(H) + 0.5 - cam.cy) / cam.fy
    z = raster.depth.astype(np.float64)
    pc = np.stack([u[None, :] * z, v[:, None] * z, z], axis=-1)
    pose = np.asarray(pose, dtype=np.float64)
    return pc @ pose[:3, :3].T + pose[:3, 3]


def shade(raster: Raster, mesh: Mesh, lighting: Lighting,
          albedo: Optional[np.ndarray] = None,
          background: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    r"""Lambert shading: ``albedo * (ambient + colour * max(0, n . l))`` per pixel.

    Args:
        albedo: float ``[H, W, 3]`` per-pixel albedo (e.g. textured); default the
            polygons' flat colours.
        background: colour where nothing was drawn.

    Returns:
        float32 ``[H, W, 3]`` linear RGB (not clipped).
    """
    H, W = raster.face.shape
    hit = raster.face >= 0
    out = np.empty((H, W, 3), np.float32)
    out[:] = np.asarray(background, np.float32)
    if not hit.any():
        return out
    faces = raster.face[hit]
    l = np.asarray(lighting.direction, np.float64)
    l = l / np.linalg.norm(l)
    lambert = np.maximum(mesh.normals() @ l, 0.0).astype(np.float32)          # [F]
    light = (np.asarray(lighting.ambient, np.float32)[None, :]
             + lambert[:, None] * np.asarray(lighting.colour, np.float32)[None, :])
    base = mesh.colours[faces] if albedo is None else albedo[hit]
    out[hit] = base * light[faces]
    return out


__all__ = ["Camera", "Mesh", "Raster", "Lighting", "concat_meshes", "box_mesh", "prism_mesh",
           "rasterize", "shade", "world_points", "world_to_camera"]
