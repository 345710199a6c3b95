r"""Aligning two sets of points with a similarity transform (Umeyama, 1991), e.g. the
camera centres of a reconstruction in its own arbitrary frame and scale to the
ground-truth camera centres."""
from __future__ import annotations

from typing import Tuple

import numpy as np

__all__ = ["umeyama"]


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
