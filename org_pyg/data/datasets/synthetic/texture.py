"""Surface materials (``Mesh.materials``) and their procedural textures: the
albedo of a rendered frame, patterned in world coordinates so that the floor,
walls, ceiling and shelves carry texture for the images and the pose regressor."""
from __future__ import annotations

import numpy as np

from .render import Camera, Mesh, Raster, world_points

#: Materials of the procedural textures (``Mesh.materials``; :data:`PLAIN` is untextured).
PLAIN, FLOOR, WALL, CEILING, SHELVES = range(5)


def texture(raster: Raster, mesh: Mesh, pose: np.ndarray, cam: Camera) -> np.ndarray:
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
    textured = mat > PLAIN
    if not textured.any():
        return albedo
    p = world_points(raster, pose, cam)[textured]
    m = mat[textured]
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    k = np.ones(len(m), np.float64)
    floor = m == FLOOR
    chk = (np.floor(x[floor] / 0.75) + np.floor(y[floor] / 0.75)) % 2
    k[floor] = (0.72 + 0.28 * chk) * (1 + 0.06 * np.sin(9 * x[floor]) * np.sin(7 * y[floor]))
    wall = m == WALL
    along = x[wall] + y[wall]
    k[wall] = np.where(np.abs((along % 1.5) - 0.75) > 0.7, 0.7, 1.0) * np.where(
        z[wall] < 1.0, 0.82, 1.0) * np.where(np.abs(z[wall] - 1.0) < 0.04, 0.6, 1.0)
    ceil = m == CEILING
    k[ceil] = np.where((np.abs(x[ceil] % 1.2 - 0.6) > 0.56) | (np.abs(y[ceil] % 1.2 - 0.6)
                                                                 > 0.56), 0.8, 1.0)
    shelves = m == SHELVES
    k[shelves] = np.where((z[shelves] % 0.4) < 0.05, 1.6, 0.85)
    albedo[textured] *= k[:, None].astype(np.float32)
    return albedo
