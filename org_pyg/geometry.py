r"""Rigid-body pose geometry: rotation matrices, unit quaternions, the MapNet log
map and pose errors.

Conventions used by every function here:

* Poses are **camera-to-world**: a 4×4 matrix
  :math:`\mathbf{T} = [\mathbf{R} \mid \mathbf{t}]` maps a point from the camera
  frame to the world frame, :math:`\mathbf{X}_w = \mathbf{R}\mathbf{X}_c + \mathbf{t}`,
  so :math:`\mathbf{t}` is the camera centre in world coordinates (metres).
* Quaternions are ``[w, x, y, z]`` (scalar first, Hamilton product). Conversions
  from matrices return unit quaternions with :math:`w \ge 0`.
* The rotation part of a 6-vector pose is the MapNet log quaternion
  :math:`\log \mathbf{q} = \arccos(w)\,\mathbf{v}/\lVert\mathbf{v}\rVert`, whose
  norm is **half** the rotation angle (radians).

All functions are batched over any leading dimensions and differentiable. They take
and return :class:`torch.Tensor`; when every array argument is a
:class:`numpy.ndarray`, the result is returned as NumPy arrays as well.
"""
from __future__ import annotations

import functools
import math
from typing import Callable, Tuple, Union

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "rotation_matrix_to_quaternion", "quaternion_to_rotation_matrix",
    "quaternion_multiply", "quaternion_conjugate", "normalize_quaternion",
    "quaternion_apply", "quaternion_slerp", "qlog", "qexp",
    "matrix_to_tq", "tq_to_matrix", "matrix_to_pose6", "pose6_to_matrix",
    "invert_pose", "relative_pose", "relative_tq", "relative_pose6",
    "translation_error", "quaternion_angular_error",
]

ArrayLike = Union[Tensor, np.ndarray]


def _numpy_io(fn: Callable) -> Callable:
    """Lets a torch function accept NumPy arrays and return NumPy arrays for them."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        values = list(args) + list(kwargs.values())
        if not any(isinstance(v, np.ndarray) for v in values):
            return fn(*args, **kwargs)
        if any(isinstance(v, Tensor) for v in values):
            raise TypeError(f"{fn.__name__}: mix of NumPy arrays and torch tensors; "
                            f"pass one kind")
        conv = lambda v: torch.from_numpy(np.asarray(v)) if isinstance(v, np.ndarray) else v
        out = fn(*[conv(a) for a in args], **{k: conv(v) for k, v in kwargs.items()})
        if isinstance(out, tuple):
            return tuple(o.detach().cpu().numpy() for o in out)
        return out.detach().cpu().numpy()

    return wrapper


def _check_last(name: str, x: Tensor, *sizes: int) -> None:
    if x.dim() < len(sizes) or tuple(x.shape[x.dim() - len(sizes):]) != sizes:
        want = "[..., " + ", ".join(str(s) for s in sizes) + "]"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")


def _float(x: Tensor) -> Tensor:
    return x if x.is_floating_point() else x.to(torch.get_default_dtype())


# ---------------------------------------------------------------------------
# Quaternion algebra
# ---------------------------------------------------------------------------
@_numpy_io
def normalize_quaternion(q: ArrayLike, eps: float = 1e-12) -> Tensor:
    r"""Scales ``q`` to unit norm and flips its sign so that :math:`w \ge 0`.

    :math:`\mathbf{q}` and :math:`-\mathbf{q}` are the same rotation; the
    canonical one has a non-negative scalar part.

    Args:
        q: quaternions ``[..., 4]`` as ``[w, x, y, z]``.
        eps (float): lower bound on the norm to avoid division by zero.

    Returns:
        unit quaternions ``[..., 4]`` with ``w >= 0``.
    """
    q = _float(q)
    _check_last("q", q, 4)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    return torch.where(q[..., :1] < 0, -q, q)


@_numpy_io
def quaternion_conjugate(q: ArrayLike) -> Tensor:
    r"""Conjugate :math:`\bar{\mathbf{q}} = [w, -x, -y, -z]`, the inverse rotation of a
    unit quaternion.

    Args:
        q: quaternions ``[..., 4]`` as ``[w, x, y, z]``.

    Returns:
        ``[..., 4]``.
    """
    _check_last("q", q, 4)
    return torch.cat([q[..., :1], -q[..., 1:]], dim=-1)


@_numpy_io
def quaternion_multiply(a: ArrayLike, b: ArrayLike) -> Tensor:
    r"""Hamilton product :math:`\mathbf{a} \otimes \mathbf{b}`: the rotation that
    applies ``b`` first, then ``a`` (:math:`\mathbf{R}(\mathbf{a}\otimes\mathbf{b})
    = \mathbf{R}(\mathbf{a})\mathbf{R}(\mathbf{b})`).

    Args:
        a, b: quaternions ``[..., 4]`` as ``[w, x, y, z]``, broadcastable.

    Returns:
        ``[..., 4]`` (not sign-normalised).
    """
    _check_last("a", a, 4)
    _check_last("b", b, 4)
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


@_numpy_io
def quaternion_apply(q: ArrayLike, v: ArrayLike) -> Tensor:
    r"""Rotates vectors by unit quaternions, :math:`\mathbf{R}(\mathbf{q})\mathbf{v}`.

    Args:
        q: unit quaternions ``[..., 4]`` as ``[w, x, y, z]``.
        v: vectors ``[..., 3]``, broadcastable with ``q``'s leading dims.

    Returns:
        rotated vectors ``[..., 3]``.
    """
    _check_last("q", q, 4)
    _check_last("v", v, 3)
    w, u = q[..., :1], q[..., 1:]
    u, v = torch.broadcast_tensors(u, v)
    c = 2.0 * torch.linalg.cross(u, v, dim=-1)
    return v + w * c + torch.linalg.cross(u, c, dim=-1)


@_numpy_io
def quaternion_slerp(q0: ArrayLike, q1: ArrayLike, t: Union[ArrayLike, float]) -> Tensor:
    r"""Spherical linear interpolation along the shorter arc,
    :math:`\mathbf{q}(t) = \frac{\sin((1-t)\Omega)}{\sin\Omega}\mathbf{q}_0 +
    \frac{\sin(t\Omega)}{\sin\Omega}\mathbf{q}_1`, with :math:`\cos\Omega =
    |\langle\mathbf{q}_0, \mathbf{q}_1\rangle|` (``q1`` is negated when the dot
    product is negative). Falls back to normalised linear interpolation when the
    two are nearly equal.

    Args:
        q0, q1: unit quaternions ``[..., 4]`` as ``[w, x, y, z]``.
        t: interpolation fraction, a float or a tensor broadcastable to
            ``q0.shape[:-1]``; ``0`` gives ``q0``, ``1`` gives ``q1``.

    Returns:
        unit quaternions ``[..., 4]`` with ``w >= 0``.
    """
    q0, q1 = _float(q0), _float(q1)
    _check_last("q0", q0, 4)
    _check_last("q1", q1, 4)
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device).unsqueeze(-1)
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    near = dot > 1.0 - 1e-6
    omega = torch.acos(torch.where(near, torch.zeros_like(dot), dot))
    sin_omega = torch.where(near, torch.ones_like(omega), torch.sin(omega))
    w0 = torch.where(near, 1.0 - t, torch.sin((1.0 - t) * omega) / sin_omega)
    w1 = torch.where(near, t, torch.sin(t * omega) / sin_omega)
    return normalize_quaternion(w0 * q0 + w1 * q1)


# ---------------------------------------------------------------------------
# Rotation matrices
# ---------------------------------------------------------------------------
@_numpy_io
def rotation_matrix_to_quaternion(R: ArrayLike) -> Tensor:
    r"""Rotation matrices to unit quaternions ``[w, x, y, z]`` with :math:`w \ge 0`.

    Uses Shepperd's method: of the four equivalent formulas, each row takes the
    one whose divisor (:math:`4\max(|w|, |x|, |y|, |z|) \ge 2`) is largest, so the
    result is accurate for every rotation including 180° turns.

    Args:
        R: rotation matrices ``[..., 3, 3]``.

    Returns:
        unit quaternions ``[..., 4]``.
    """
    R = _float(R)
    _check_last("R", R, 3, 3)
    m00, m01, m02 = R[..., 0, 0], R[..., 0, 1], R[..., 0, 2]
    m10, m11, m12 = R[..., 1, 0], R[..., 1, 1], R[..., 1, 2]
    m20, m21, m22 = R[..., 2, 0], R[..., 2, 1], R[..., 2, 2]
    trace = m00 + m11 + m22
    diag = torch.stack([trace, m00, m11, m22], dim=-1)
    # 4 * (w^2, x^2, y^2, z^2); the clamp only touches rows that are not selected.
    sq = torch.stack([1 + trace, 1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                      1 - m00 - m11 + m22], dim=-1)
    s = 2.0 * sq.clamp_min(1e-8).sqrt()  # 4 * |component|
    d21, d02, d10 = m21 - m12, m02 - m20, m10 - m01
    s01, s02, s12 = m01 + m10, m02 + m20, m12 + m21
    cands = torch.stack([
        torch.stack([s[..., 0] / 4, d21 / s[..., 0], d02 / s[..., 0], d10 / s[..., 0]], -1),
        torch.stack([d21 / s[..., 1], s[..., 1] / 4, s01 / s[..., 1], s02 / s[..., 1]], -1),
        torch.stack([d02 / s[..., 2], s01 / s[..., 2], s[..., 2] / 4, s12 / s[..., 2]], -1),
        torch.stack([d10 / s[..., 3], s02 / s[..., 3], s12 / s[..., 3], s[..., 3] / 4], -1),
    ], dim=-2)  # [..., 4 candidates, 4]
    best = diag.argmax(dim=-1)
    index = best[..., None, None].expand(*best.shape, 1, 4)
    q = cands.gather(-2, index).squeeze(-2)
    return normalize_quaternion(q)


@_numpy_io
def quaternion_to_rotation_matrix(q: ArrayLike) -> Tensor:
    r"""Quaternions ``[w, x, y, z]`` to rotation matrices. The input is normalised
    first, so any non-zero quaternion is accepted; ``q`` and ``-q`` give the same
    matrix.

    Args:
        q: quaternions ``[..., 4]``.

    Returns:
        rotation matrices ``[..., 3, 3]``.
    """
    q = _float(q)
    _check_last("q", q, 4)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    w, x, y, z = q.unbind(-1)
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    rows = [
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    ]
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


# ---------------------------------------------------------------------------
# Log / exp maps (MapNet convention)
# ---------------------------------------------------------------------------
def _small(dtype: torch.dtype) -> float:
    return math.sqrt(torch.finfo(dtype).eps)


@_numpy_io
def qlog(q: ArrayLike) -> Tensor:
    r"""MapNet's logarithm of a unit quaternion,

    .. math::
        \log\mathbf{q} = \arccos(w)\,\frac{\mathbf{v}}{\lVert\mathbf{v}\rVert},
        \qquad \log [1, \mathbf{0}] = \mathbf{0},

    with :math:`\mathbf{q} = [w, \mathbf{v}]`. For a rotation by angle
    :math:`\theta` about axis :math:`\mathbf{a}` and :math:`w \ge 0` this is
    :math:`\frac{\theta}{2}\mathbf{a}`, so :math:`\lVert\log\mathbf{q}\rVert =
    \theta/2 \in [0, \pi/2]`.

    The angle is computed as :math:`\mathrm{atan2}(\lVert\mathbf{v}\rVert, w)`, which
    equals :math:`\arccos w` for unit quaternions, stays accurate near 0° and 180°,
    and is the angle of :math:`\mathbf{q}/\lVert\mathbf{q}\rVert` otherwise. Near the
    identity a Taylor expansion keeps the value and the gradient finite. The sign of
    ``q`` is used as given: canonicalise with :func:`normalize_quaternion` for the
    half-angle to lie in :math:`[0, \pi/2]`.

    Args:
        q: quaternions ``[..., 4]`` as ``[w, x, y, z]``.

    Returns:
        log quaternions ``[..., 3]`` (radians, half the rotation angle in norm).
    """
    q = _float(q)
    _check_last("q", q, 4)
    w, v = q[..., :1], q[..., 1:]
    s2 = (v * v).sum(-1, keepdim=True)
    small = (s2 < _small(q.dtype) ** 2) & (w > 0)
    s = torch.where(small, torch.ones_like(s2), s2).clamp_min(torch.finfo(q.dtype).tiny).sqrt()
    w_safe = torch.where(small, w, torch.ones_like(w))
    # atan2(s, w) / s = (1 / w) (1 - s^2 / (3 w^2) + ...) as s -> 0 with w > 0.
    taylor = (1.0 - s2 / (3.0 * w_safe * w_safe)) / w_safe
    factor = torch.where(small, taylor, torch.atan2(s, w) / s)
    return factor * v


@_numpy_io
def qexp(u: ArrayLike) -> Tensor:
    r"""Inverse of :func:`qlog`:
    :math:`\exp\mathbf{u} = [\cos\lVert\mathbf{u}\rVert,\;
    \sin\lVert\mathbf{u}\rVert\,\mathbf{u}/\lVert\mathbf{u}\rVert]`, a unit quaternion
    for the rotation by angle :math:`2\lVert\mathbf{u}\rVert` about
    :math:`\mathbf{u}`. Value and gradient are finite at :math:`\mathbf{u} = 0`.
    For :math:`\lVert\mathbf{u}\rVert \le \pi/2` the result has :math:`w \ge 0`.

    Args:
        u: log quaternions ``[..., 3]`` (radians).

    Returns:
        unit quaternions ``[..., 4]`` as ``[w, x, y, z]``.
    """
    u = _float(u)
    _check_last("u", u, 3)
    n2 = (u * u).sum(-1, keepdim=True)
    small = n2 < _small(u.dtype) ** 2
    n = torch.where(small, torch.ones_like(n2), n2).sqrt()
    w = torch.where(small, 1.0 - n2 / 2.0, torch.cos(n))
    f = torch.where(small, 1.0 - n2 / 6.0, torch.sin(n) / n)
    return torch.cat([w, f * u], dim=-1)


# ---------------------------------------------------------------------------
# Poses
# ---------------------------------------------------------------------------
@_numpy_io
def matrix_to_tq(T: ArrayLike) -> Tuple[Tensor, Tensor]:
    r"""Splits 4×4 camera-to-world poses into translation and quaternion.

    Args:
        T: poses ``[..., 4, 4]`` (or ``[..., 3, 4]``); only the top 3×4 block is read.

    Returns:
        ``(t, q)``: camera centres ``[..., 3]`` in world coordinates (metres) and
        unit quaternions ``[..., 4]`` ``[w, x, y, z]`` with ``w >= 0``.
    """
    T = _float(T)
    if T.dim() < 2 or T.shape[-1] != 4 or T.shape[-2] not in (3, 4):
        raise ValueError(f"T must have shape [..., 4, 4] or [..., 3, 4], got {tuple(T.shape)}")
    return T[..., :3, 3], rotation_matrix_to_quaternion(T[..., :3, :3])


@_numpy_io
def tq_to_matrix(t: ArrayLike, q: ArrayLike) -> Tensor:
    r"""Builds 4×4 camera-to-world poses from translation and quaternion.

    Args:
        t: camera centres ``[..., 3]`` (metres).
        q: quaternions ``[..., 4]`` as ``[w, x, y, z]`` (normalised internally).

    Returns:
        poses ``[..., 4, 4]`` with last row ``[0, 0, 0, 1]``.
    """
    t, q = _float(t), _float(q)
    _check_last("t", t, 3)
    R = quaternion_to_rotation_matrix(q)
    batch = torch.broadcast_shapes(t.shape[:-1], R.shape[:-2])
    T = R.new_zeros(*batch, 4, 4)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


@_numpy_io
def matrix_to_pose6(T: ArrayLike) -> Tensor:
    r"""4×4 camera-to-world poses to the 6-vector ``[t, qlog(q)]`` regressed by
    PoseNet / MapNet (``q`` with ``w >= 0``).

    Args:
        T: poses ``[..., 4, 4]``.

    Returns:
        ``[..., 6]``: camera centre (metres) and log quaternion (radians).
    """
    t, q = matrix_to_tq(T)
    return torch.cat([t, qlog(q)], dim=-1)


@_numpy_io
def pose6_to_matrix(p: ArrayLike) -> Tensor:
    r"""Inverse of :func:`matrix_to_pose6`.

    Args:
        p: ``[..., 6]`` as ``[t, qlog(q)]``.

    Returns:
        camera-to-world poses ``[..., 4, 4]``.
    """
    p = _float(p)
    _check_last("p", p, 6)
    return tq_to_matrix(p[..., :3], qexp(p[..., 3:]))


@_numpy_io
def invert_pose(T: ArrayLike) -> Tensor:
    r"""Inverse of rigid transforms, :math:`[\mathbf{R}^\top \mid -\mathbf{R}^\top
    \mathbf{t}]` (e.g. camera-to-world → world-to-camera).

    Args:
        T: rigid transforms ``[..., 4, 4]``.

    Returns:
        ``[..., 4, 4]``.
    """
    T = _float(T)
    _check_last("T", T, 4, 4)
    Rt = T[..., :3, :3].transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -(Rt @ T[..., :3, 3:]).squeeze(-1)
    out[..., 3, 3] = 1.0
    return out


@_numpy_io
def relative_pose(T_a: ArrayLike, T_b: ArrayLike) -> Tensor:
    r"""Relative pose :math:`\mathbf{T}_a^{-1}\mathbf{T}_b` of two camera-to-world
    poses: the pose of camera ``b`` expressed in camera ``a``'s frame (it maps points
    from ``b``'s camera frame to ``a``'s), so ``T_b = T_a @ relative_pose(T_a, T_b)``.

    Args:
        T_a, T_b: camera-to-world poses ``[..., 4, 4]``, broadcastable.

    Returns:
        ``[..., 4, 4]``.
    """
    _check_last("T_b", T_b, 4, 4)
    return invert_pose(T_a) @ _float(T_b)


@_numpy_io
def relative_tq(t_a: ArrayLike, q_a: ArrayLike, t_b: ArrayLike,
                q_b: ArrayLike) -> Tuple[Tensor, Tensor]:
    r""":func:`relative_pose` in ``(t, q)`` form: :math:`\mathbf{t}_{ab} =
    \mathbf{R}_a^\top(\mathbf{t}_b - \mathbf{t}_a)` and :math:`\mathbf{q}_{ab} =
    \bar{\mathbf{q}}_a \otimes \mathbf{q}_b` (canonicalised to ``w >= 0``).

    Args:
        t_a, t_b: camera centres ``[..., 3]`` (metres).
        q_a, q_b: unit quaternions ``[..., 4]`` ``[w, x, y, z]``.

    Returns:
        ``(t_ab [..., 3], q_ab [..., 4])``.
    """
    _check_last("t_a", t_a, 3)
    _check_last("t_b", t_b, 3)
    q_a_inv = quaternion_conjugate(q_a)
    t = quaternion_apply(q_a_inv, t_b - t_a)
    q = normalize_quaternion(quaternion_multiply(q_a_inv, q_b))
    return t, q


@_numpy_io
def relative_pose6(p_a: ArrayLike, p_b: ArrayLike) -> Tensor:
    r""":func:`relative_pose` of two 6-vector poses ``[t, qlog(q)]``, returned as a
    6-vector: ``[R_a^T (t_b - t_a), qlog(q̄_a ⊗ q_b)]`` with the relative quaternion
    canonicalised to ``w >= 0``. Differentiable in both arguments.

    Args:
        p_a, p_b: ``[..., 6]`` (metres, radians).

    Returns:
        ``[..., 6]``.
    """
    p_a, p_b = _float(p_a), _float(p_b)
    _check_last("p_a", p_a, 6)
    _check_last("p_b", p_b, 6)
    t, q = relative_tq(p_a[..., :3], qexp(p_a[..., 3:]), p_b[..., :3], qexp(p_b[..., 3:]))
    return torch.cat([t, qlog(q)], dim=-1)


# ---------------------------------------------------------------------------
# Errors
# ---------------------------------------------------------------------------
@_numpy_io
def translation_error(t_hat: ArrayLike, t: ArrayLike) -> Tensor:
    r"""Euclidean distance :math:`\lVert\hat{\mathbf{t}} - \mathbf{t}\rVert_2` between
    camera centres, in the units of the inputs (metres for poses in metres).

    Args:
        t_hat, t: ``[..., 3]``, broadcastable.

    Returns:
        ``[...]``.
    """
    _check_last("t_hat", t_hat, 3)
    _check_last("t", t, 3)
    return (_float(t_hat) - _float(t)).norm(dim=-1)


@_numpy_io
def quaternion_angular_error(q_hat: ArrayLike, q: ArrayLike) -> Tensor:
    r"""Angle of the rotation between two orientations in **degrees**,
    :math:`2\arccos|\langle\hat{\mathbf{q}}, \mathbf{q}\rangle|` with both inputs
    normalised and the dot product clamped to ``[0, 1]``; independent of the signs
    of the quaternions, in ``[0, 180]``.

    Args:
        q_hat, q: quaternions ``[..., 4]`` as ``[w, x, y, z]``, broadcastable.

    Returns:
        ``[...]`` degrees.
    """
    q_hat, q = _float(q_hat), _float(q)
    _check_last("q_hat", q_hat, 4)
    _check_last("q", q, 4)
    q_hat = q_hat / q_hat.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    d = (q_hat * q).sum(-1).abs().clamp(max=1.0)
    return torch.rad2deg(2.0 * torch.acos(d))
