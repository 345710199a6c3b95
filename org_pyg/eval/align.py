r"""Aligning two sets of points with a similarity transform (Umeyama, 1991), e.g. the
camera centres of a reconstruction in its own arbitrary frame and scale to the
ground-truth camera centres, and mapping camera poses by such a transform
(:func:`align_poses`): how poses regressed in a reconstruction's frame are compared
with poses measured in another."""
from __future__ import annotations

from typing import Tuple

import numpy as np

__all__ = ["umeyama", "align_poses"]


def umeyama(src: np.ndarray, dst: np.ndarray,
            with_scale: bool = True) -> Tuple[float, np.ndarray, np.ndarray]:
    r"""The similarity ``(s, R, t)`` minimising :math:`\sum_i \lVert d_i - (s R x_i + t)
    \rVert^2` over the point pairs, in closed form (Umeyama, PAMI 1991).

    Args:
        src: ``[N, D]`` points ``x_i`` (``N >= 2``; at least ``D`` points not on one
            line for a unique rotation).
        dst: ``[N, D]`` points ``d_i``, paired with ``src`` row by row.
        with_scale: estimate ``s``; ``False`` fixes ``s = 1`` (a rigid transform).

    Returns:
        ``(s, R, t)``: scale (float), rotation ``[D, D]`` (``det R = +1``) and
        translation ``[D]``, float64, so that ``dst ≈ s * src @ R.T + t``.
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.ndim != 2 or src.shape != dst.shape or len(src) < 2:
        raise ValueError(f"umeyama: expected two [N, D] arrays of one shape with N >= 2, got "
                         f"{src.shape} and {dst.shape}")
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = float((xs ** 2).sum()) / len(src)
    if var_s == 0.0:
        raise ValueError("umeyama: the source points are all the same point")
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.ones(len(d))
    if np.linalg.det(u) * np.linalg.det(vt) < 0:  # a reflection: flip the weakest axis
        sign[-1] = -1.0
    rot = (u * sign) @ vt
    scale = float((d * sign).sum() / var_s) if with_scale else 1.0
    return scale, rot, mu_d - scale * rot @ mu_s


def align_poses(poses: np.ndarray, scale: float, rotation: np.ndarray,
                translation: np.ndarray) -> np.ndarray:
    r"""Camera-to-world poses mapped into another world frame by the similarity
    ``(s, R, t)`` of :func:`umeyama` (source world → destination world).

    A camera's centre ``c`` becomes ``s R c + t`` and its camera-to-world rotation
    ``R_c`` becomes ``R R_c`` (the camera's own axes do not change; the scale does
    not touch rotations).

    Args:
        poses: ``[N, 4, 4]`` (or ``[N, 3, 4]``) camera-to-world poses in the source
            frame, e.g. predictions in a COLMAP reconstruction's frame.
        scale: ``s``, destination units per source unit.
        rotation: ``[3, 3]`` rotation ``R``.
        translation: ``[3]`` translation ``t``, in destination units.

    Returns:
        float64 ``[N, 4, 4]`` camera-to-world poses in the destination frame.

    Example: predictions of a model trained on SfM poses, in the renderer's frame::

        s, R, t = umeyama(train_sfm[:, :3, 3], train_truth[:, :3, 3])
        aligned = align_poses(pred_sfm, s, R, t)
    """
    poses = np.asarray(poses, dtype=np.float64)
    rot = np.asarray(rotation, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)) or rot.shape != (3, 3):
        raise ValueError(f"align_poses: expected poses [N, 4, 4] and a [3, 3] rotation, got "
                         f"{poses.shape} and {rot.shape}")
    out = np.tile(np.eye(4), (len(poses), 1, 1))
    out[:, :3, :3] = rot @ poses[:, :3, :3]
    out[:, :3, 3] = float(scale) * poses[:, :3, 3] @ rot.T + np.asarray(translation, np.float64)
    return out
