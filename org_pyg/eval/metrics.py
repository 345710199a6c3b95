r"""Metrics for camera relocalization: pose errors and their summaries
(:func:`pose_errors`, :func:`summarize`), and RIO10's dense correspondence
re-projection error with its aggregates and Score (:func:`dcre`,
:func:`dcre_summary`).

Conventions (shared with :mod:`org_pyg.geometry`):

* Poses are **camera-to-world**, either 4×4 matrices ``[N, 4, 4]`` or ``(t, q)``
  pairs with camera centres ``t [N, 3]`` (metres) and unit quaternions
  ``q [N, 4]`` as ``[w, x, y, z]``.
* Translation error is :math:`\lVert\hat{\mathbf{t}} - \mathbf{t}\rVert_2` in
  metres; rotation error is :math:`2\arccos|\langle\hat{\mathbf{q}},
  \mathbf{q}\rangle|` in degrees, in ``[0, 180]``, independent of quaternion signs.
* A missing prediction is written as NaN (any non-finite entry in a predicted
  pose marks it missing); both its errors are NaN, it is left out of medians and
  means and counts as outside every threshold; its DCRE is NaN, which
  :func:`dcre_summary` counts as a failure.

Every function accepts NumPy arrays or torch tensors and returns NumPy arrays /
Python floats, so results can go straight into tables and JSON.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch import Tensor

from ..geometry import matrix_to_tq, quaternion_angular_error, translation_error

__all__ = [
    "THRESHOLDS", "threshold_key", "pose_errors", "ErrorSummary", "summarize", "mean_pose",
    "constant_pose_errors",
    "INVALID_DEPTH", "DCRE_THRESHOLDS", "OUTLIER_THRESHOLD", "dcre", "dcre_batch", "dcre_summary",
]

ArrayLike = Union[Tensor, np.ndarray]
PoseLike = Union[ArrayLike, Tuple[ArrayLike, ArrayLike]]

#: ``(metres, degrees)`` pairs reported by :func:`summarize`: the 7-Scenes
#: "5 cm, 5°" accuracy, and the fine / medium / coarse RobotCar-style bins.
THRESHOLDS: Tuple[Tuple[float, float], ...] = ((0.05, 5.0), (0.25, 2.0), (0.5, 5.0),
                                               (5.0, 10.0))


def threshold_key(metres: float, degrees: float) -> str:
    """Key of a threshold pair in :func:`summarize`'s output, e.g.
    ``threshold_key(0.05, 5) == "within_0.05m_5deg"``."""
    return f"within_{metres:g}m_{degrees:g}deg"


def _as_tensor(x, name: str) -> Tensor:
    if isinstance(x, Tensor):
        t = x.detach().cpu()
    else:
        a = np.asarray(x)
        if a.dtype.kind not in "iuf":
            raise TypeError(f"{name}: expected a numeric NumPy array or torch tensor, got "
                            f"{type(x).__name__} of dtype {a.dtype}")
        return torch.from_numpy(np.array(a, dtype=np.float64))  # a copy: input may be read-only
    if not (t.is_floating_point() or t.dtype in (torch.int32, torch.int64)):
        raise TypeError(f"{name}: expected a numeric array, got dtype {t.dtype}")
    return t.to(torch.float64)


def _to_tq(pose: PoseLike, name: str) -> Tuple[Tensor, Tensor]:
    """``[..., 4, 4]`` matrices or a ``(t, q)`` pair → ``(t [..., 3], q [..., 4])``."""
    if isinstance(pose, (tuple, list)):
        if len(pose) != 2:
            raise ValueError(f"{name}: a (t, q) pair must have 2 entries, got {len(pose)}")
        t, q = _as_tensor(pose[0], f"{name}[0] (t)"), _as_tensor(pose[1], f"{name}[1] (q)")
        if t.dim() < 1 or t.shape[-1] != 3:
            raise ValueError(f"{name}[0] (t) must have shape [N, 3], got {tuple(t.shape)}")
        if q.dim() < 1 or q.shape[-1] != 4:
            raise ValueError(f"{name}[1] (q) must have shape [N, 4] as [w, x, y, z], got "
                             f"{tuple(q.shape)}")
        if t.shape[:-1] != q.shape[:-1]:
            raise ValueError(f"{name}: t {tuple(t.shape)} and q {tuple(q.shape)} have "
                             f"different numbers of poses")
        return t, q
    T = _as_tensor(pose, name)
    if T.dim() < 2 or T.shape[-1] != 4 or T.shape[-2] not in (3, 4):
        raise ValueError(f"{name} must be camera-to-world poses [N, 4, 4] (or a (t, q) "
                         f"pair), got shape {tuple(T.shape)}")
    return matrix_to_tq(T)


def pose_errors(pred: PoseLike, gt: PoseLike) -> Dict[str, np.ndarray]:
    r"""Per-frame translation and rotation errors of predicted poses.

    Args:
        pred: predicted camera-to-world poses: ``[N, 4, 4]`` (or ``[N, 3, 4]``)
            matrices, or a pair ``(t [N, 3], q [N, 4])`` with quaternions
            ``[w, x, y, z]`` (need not be normalised; sign is irrelevant). NumPy or
            torch; any leading shape ``[...]`` works in place of ``[N]``.
        gt: ground truth in either of the same forms (the two may differ in form).

    Returns:
        ``{"translation": [N] metres, "rotation": [N] degrees}`` as float64 NumPy
        arrays; ``translation = ‖t̂ − t‖₂`` and ``rotation = 2·arccos(|⟨q̂, q⟩|)``
        with the dot product of the normalised quaternions clamped to ``[0, 1]``.
        Frames whose prediction holds a NaN / infinite entry get NaN for both.

    Example:
        >>> import numpy as np
        >>> T = np.tile(np.eye(4), (2, 1, 1)); P = T.copy(); P[:, 0, 3] = 0.3
        >>> pose_errors(P, T)["translation"]
        array([0.3, 0.3])
    """
    t_hat, q_hat = _to_tq(pred, "pred")
    t, q = _to_tq(gt, "gt")
    if t_hat.shape != t.shape:
        raise ValueError(f"pred and gt hold different numbers of poses: "
                         f"{tuple(t_hat.shape[:-1])} vs {tuple(t.shape[:-1])}")
    te = translation_error(t_hat, t)
    re = quaternion_angular_error(q_hat, q)
    # A prediction with any non-finite entry is missing: both errors NaN.
    missing = ~(torch.isfinite(t_hat).all(-1) & torch.isfinite(q_hat).all(-1))
    nan = torch.full_like(te, float("nan"))
    return {
        "translation": torch.where(missing, nan, te).numpy(),
        "rotation": torch.where(missing, nan, re).numpy(),
    }


def mean_pose(poses: ArrayLike) -> Tuple[np.ndarray, np.ndarray]:
    r"""The mean camera centre and the chordal :math:`L_2` mean orientation (the
    principal eigenvector of :math:`\sum_i q_i q_i^\top`, blind to the sign of
    each quaternion) of camera-to-world poses ``[N, 4, 4]``.

    Returns:
        ``(t [3], q [4])`` as float64 NumPy arrays, ``q`` unit ``[w, x, y, z]``.
    """
    t, q = matrix_to_tq(np.asarray(poses, dtype=np.float64))
    q = np.asarray(q, dtype=np.float64)
    if q.shape[0] == 0:
        raise ValueError("mean_pose: no poses")
    w, v = np.linalg.eigh(q.T @ q)
    return np.asarray(t).mean(axis=0), v[:, np.argmax(w)]


def constant_pose_errors(reference: ArrayLike, poses: ArrayLike) -> Dict[str, np.ndarray]:
    """:func:`pose_errors` of predicting :func:`mean_pose` of ``reference`` (e.g.
    the training split) for every pose of ``poses``: the errors of a regressor
    that has learned nothing about its input."""
    t, q = mean_pose(reference)
    n = len(poses)
    return pose_errors((np.tile(t, (n, 1)), np.tile(q, (n, 1))), poses)


def _stat(fn, x: np.ndarray, keep: np.ndarray) -> float:
    x = x[keep]
    return float(fn(x)) if x.size else float("nan")


@dataclass(frozen=True)
class ErrorSummary:
    r"""Median / mean pose errors and accuracy fractions of a set of frames, as
    :func:`summarize` computes them.

    Attributes:
        count: number of frames N (missing ones included).
        missing: how many have a NaN error.
        median_translation, mean_translation: metres, over the frames whose two
            errors are finite (NaN when there is none).
        median_rotation, mean_rotation: degrees, over the same frames.
        within: :func:`threshold_key` (e.g. ``"within_0.05m_5deg"``) → the
            fraction of **all** N frames within that pair, missing frames
            counting as outside.
    """

    count: int
    missing: int
    median_translation: float
    mean_translation: float
    median_rotation: float
    mean_rotation: float
    within: Mapping[str, float] = field(default_factory=dict)

    #: The error fields, in the order of the flat form.
    ERRORS = ("median_translation", "mean_translation", "median_rotation", "mean_rotation")

    def to_dict(self) -> Dict[str, float]:
        """The flat form written to ``metrics.json``: ``count``, ``missing``, the
        four errors and one key per threshold pair."""
        out: Dict[str, Any] = {"count": self.count, "missing": self.missing}
        out.update({k: getattr(self, k) for k in self.ERRORS})
        out.update(self.within)
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], source: str = "summary") -> "ErrorSummary":
        """Reads the flat form of :meth:`to_dict` (``None`` for NaN, as JSON has it).

        Raises:
            ValueError: naming ``source`` and the key that is missing or not a number.
        """
        if not isinstance(d, Mapping):
            raise ValueError(f"{source}: expected an object of error statistics, got "
                             f"{type(d).__name__}")

        def number(key):
            if key not in d:
                raise ValueError(f"{source}: key {key!r} is missing")
            v = d[key]
            if v is None:
                return float("nan")
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ValueError(f"{source}: key {key!r} is {v!r}, expected a number")
            return float(v)

        within = {k: number(k) for k in d if isinstance(k, str) and k.startswith("within_")}
        return cls(count=int(number("count")), missing=int(number("missing")),
                   **{k: number(k) for k in cls.ERRORS}, within=within)


def summarize(errors: Mapping[str, ArrayLike],
              thresholds: Sequence[Tuple[float, float]] = THRESHOLDS) -> ErrorSummary:
    r"""Median / mean errors and accuracy fractions of a set of frames.

    Args:
        errors: ``{"translation": [N] metres, "rotation": [N] degrees}``, as
            returned by :func:`pose_errors`. NaN marks a failed / missing frame.
        thresholds: ``(metres, degrees)`` pairs; a frame is *within* a pair when
            both its errors are at most (``<=``) the thresholds.

    Returns:
        the :class:`ErrorSummary` (``.to_dict()`` for its flat JSON form).
    """
    for key in ("translation", "rotation"):
        if key not in errors:
            raise KeyError(f"errors: missing key {key!r} (expected the dict returned by "
                           f"pose_errors)")
    te = np.asarray(_as_tensor(errors["translation"], "errors['translation']")).reshape(-1)
    re = np.asarray(_as_tensor(errors["rotation"], "errors['rotation']")).reshape(-1)
    if te.shape != re.shape:
        raise ValueError(f"errors: 'translation' has {te.size} frames, 'rotation' {re.size}")
    n = te.size
    bad = ~(np.isfinite(te) & np.isfinite(re))
    within = {}
    with np.errstate(invalid="ignore"):
        for m, d in thresholds:
            ok = (te <= m) & (re <= d) & ~bad
            within[threshold_key(m, d)] = float(ok.mean()) if n else float("nan")
    return ErrorSummary(count=n, missing=int(bad.sum()),
                        median_translation=_stat(np.median, te, ~bad),
                        mean_translation=_stat(np.mean, te, ~bad),
                        median_rotation=_stat(np.median, re, ~bad),
                        mean_rotation=_stat(np.mean, re, ~bad), within=within)


# ---------------------------------------------------------------------------
# DCRE: dense correspondence re-projection error (RIO10)
# ---------------------------------------------------------------------------
#: Raw depth value that marks an invalid pixel in 7-Scenes' depth images.
INVALID_DEPTH = 65535

#: Thresholds of the DCRE family in :func:`dcre_summary`.
DCRE_THRESHOLDS: Tuple[float, float] = (0.05, 0.15)
OUTLIER_THRESHOLD: float = 0.5


def _pose_tensor(x, name: str, device) -> Tensor:
    """Small float64 array (intrinsics, poses) as a tensor on ``device``."""
    if isinstance(x, Tensor):
        t = x.detach()
        if t.dtype == torch.bool or t.is_complex():
            raise TypeError(f"{name}: expected a real numeric array, got dtype {t.dtype}")
        return t.to(device=device, dtype=torch.float64)
    a = np.asarray(x)
    if a.dtype.kind not in "iuf":
        raise TypeError(f"{name}: expected a numeric NumPy array or torch tensor, got "
                        f"{type(x).__name__} of dtype {a.dtype}")
    return torch.from_numpy(np.array(a, dtype=np.float64)).to(device)


def _depth_input(x, name: str):
    """Depth as given: a NumPy array (CPU, no copy) or a torch tensor."""
    if isinstance(x, Tensor):
        d = x.detach()
        if d.dtype == torch.bool or d.is_complex():
            raise TypeError(f"{name}: expected real depth values, got dtype {d.dtype}")
        return d
    d = np.asarray(x)
    if d.dtype.kind not in "iuf":
        raise TypeError(f"{name}: expected a numeric depth array, got {type(x).__name__} of "
                        f"dtype {d.dtype}")
    return d


def _scaled_intrinsics(K: Tensor, K_size, depth_hw: Tuple[int, int]) -> Tensor:
    """Rescales ``K [F, 3, 3]`` from resolution ``K_size = (width, height)`` to the
    depth resolution ``(H, W)``: ``fx, cx`` by ``W / width``, ``fy, cy`` by
    ``H / height``."""
    if K_size is None:
        return K
    try:
        kw, kh = (float(v) for v in K_size)
    except (TypeError, ValueError) as e:
        raise ValueError(f"K_size must be (width, height) of the image K refers to, got "
                         f"{K_size!r}") from e
    if not (kw > 0 and kh > 0):
        raise ValueError(f"K_size must be positive (width, height), got {K_size!r}")
    h, w = depth_hw
    S = torch.tensor([[w / kw, 0.0, 0.0], [0.0, h / kh, 0.0], [0.0, 0.0, 1.0]],
                     dtype=K.dtype, device=K.device)
    return S @ K


def _dcre_frame_numpy(depth: np.ndarray, H: np.ndarray, e: np.ndarray, depth_scale: float,
                      invalid_depth: Optional[float], min_depth: float, dtype) -> float:
    """DCRE of one ``[H, W]`` raw depth frame on the CPU, in place where possible."""
    h, w = depth.shape
    H, e = H.astype(dtype), e.astype(dtype)
    u = np.arange(w, dtype=dtype)[None, :]
    v = np.arange(h, dtype=dtype)[:, None]
    valid = depth > 0
    if depth.dtype.kind == "f":
        valid &= np.isfinite(depth)
    if invalid_depth is not None:
        valid &= depth != invalid_depth
    n = np.count_nonzero(valid)
    if n == 0:
        return float("nan")
    z = depth.astype(dtype)
    z *= dtype(1.0 / depth_scale)
    z[~valid] = 0.0  # keeps NaN / inf out of the arithmetic
    den = (H[2, 0] * u + H[2, 2]) + H[2, 1] * v
    den *= z
    den += e[2]
    front = den > min_depth
    np.copyto(den, dtype(1.0), where=~front)
    np.reciprocal(den, out=den)
    a = (H[0, 0] * u + H[0, 2]) + H[0, 1] * v
    a *= z
    a += e[0]
    a *= den
    a -= u
    b = (H[1, 0] * u + H[1, 2]) + H[1, 1] * v
    b *= z
    b += e[1]
    b *= den
    b -= v
    np.hypot(a, b, out=a)
    a *= dtype(1.0 / math.hypot(h, w))
    np.minimum(a, dtype(1.0), out=a)
    np.copyto(a, dtype(1.0), where=~front)
    return float(a.sum(where=valid, dtype=np.float64)) / n


def _dcre_frames_torch(depth: Tensor, H: Tensor, e: Tensor, depth_scale: float,
                       invalid_depth: Optional[float], min_depth: float,
                       dtype: torch.dtype) -> Tensor:
    """DCRE of ``[F, H, W]`` raw depth frames with torch (any device); ``[F]``."""
    f, h, w = depth.shape
    H, e = H.to(dtype), e.to(dtype)
    valid = depth > 0
    if depth.is_floating_point():
        valid &= torch.isfinite(depth)
    if invalid_depth is not None:
        valid &= depth != invalid_depth
    z = torch.where(valid, depth.to(dtype) / depth_scale, 0.0)
    u = torch.arange(w, dtype=dtype, device=depth.device).view(1, 1, w)
    v = torch.arange(h, dtype=dtype, device=depth.device).view(1, h, 1)
    Hc = [[H[:, i, j].view(f, 1, 1) for j in range(3)] for i in range(3)]
    ec = [e[:, i].view(f, 1, 1) for i in range(3)]
    ray = [Hc[i][0] * u + Hc[i][1] * v + Hc[i][2] for i in range(3)]
    den = z * ray[2] + ec[2]
    front = den > min_depth
    inv = 1.0 / torch.where(front, den, 1.0)
    du = (z * ray[0] + ec[0]) * inv - u
    dv = (z * ray[1] + ec[1]) * inv - v
    err = torch.where(front, (torch.hypot(du, dv) / math.hypot(h, w)).clamp(max=1.0), 1.0)
    n = valid.sum(dim=(1, 2))
    tot = torch.where(valid, err, 0.0).sum(dim=(1, 2), dtype=torch.float64)
    return torch.where(n > 0, tot / n.clamp_min(1), float("nan"))


def dcre(depth, K, T_gt, T_pred, depth_scale: float = 1000.0, K_size=None, *,
         invalid_depth: Optional[float] = INVALID_DEPTH, min_depth: float = 1e-6,
         dtype: str = "float32"):
    r"""Dense correspondence re-projection error (DCRE) of predicted poses, RIO10's
    metric.

    For each pixel :math:`\mathbf{p} = (u, v)` with valid depth :math:`d`, the
    point is back-projected with the ground truth and re-projected with the
    prediction,

    .. math::
        \mathbf{X} = d\,\mathbf{K}^{-1}[u, v, 1]^\top, \qquad
        \mathbf{X}' = \mathbf{T}_{pred}^{-1}\,\mathbf{T}_{gt}\,\mathbf{X}, \qquad
        \mathbf{p}' = \pi(\mathbf{K}\mathbf{X}'),

    and the frame's DCRE is the mean over valid pixels of
    :math:`\min(1, \lVert\mathbf{p}' - \mathbf{p}\rVert_2 / \sqrt{W^2 + H^2})`,
    in ``[0, 1]``. A point that lands on or behind the predicted camera's image
    plane (:math:`z' \le` ``min_depth``) cannot be projected and counts as the
    maximum, 1. Pixel coordinates are integer pixel indices (``u`` the column,
    ``v`` the row), the same convention as ``K``.

    Args:
        depth: raw depth ``[H, W]`` of one frame or ``[F, H, W]`` of several
            (uint16 millimetres as stored by RIO10 / 7-Scenes, or float). A pixel is
            valid when its value is finite, ``> 0`` and not ``invalid_depth``.
        K: pinhole intrinsics ``[3, 3]`` (shared) or ``[F, 3, 3]``, in pixels of
            the resolution ``K_size`` (default: the depth resolution).
        T_gt: ground-truth camera-to-world poses ``[4, 4]`` / ``[F, 4, 4]``.
        T_pred: predicted camera-to-world poses, same shape. A pose with a
            non-finite entry is a missing prediction and gets NaN.
        depth_scale (float): raw depth units per metre (1000 for millimetres); the
            poses' translations are in metres.
        K_size: ``(width, height)`` of the image ``K`` was calibrated for; when it
            differs from the depth's ``(W, H)``, ``fx, cx`` are scaled by
            ``W / width`` and ``fy, cy`` by ``H / height``.
        invalid_depth: raw value that marks no measurement (7-Scenes' 65535);
            ``None`` to accept every positive value.
        min_depth (float): smallest re-projected depth (metres) still in front of
            the predicted camera.
        dtype (str): pixel arithmetic in ``"float32"`` (default; the relative pose
            is formed in float64 first, so the error this adds is ~1e-4 px) or
            ``"float64"``.

    Returns:
        a Python ``float`` for one ``[H, W]`` frame; a float64 NumPy array ``[F]``
        for ``[F, H, W]``. NaN for a missing prediction or a frame with no valid
        pixel.

    Speed: vectorised over pixels (NumPy, in place, on CPU; one batched torch pass
    for tensors on a GPU). Measured on a shared 2-core CPU, one 540×960 uint16
    frame takes about 7.5 ms in float32 and 13.5 ms in float64 (median of 15
    runs). With float32 arithmetic identical poses give about 1e-8, not exactly 0.
    """
    d = _depth_input(depth, "depth")
    single = d.ndim == 2
    if d.ndim not in (2, 3):
        raise ValueError(f"depth must have shape [H, W] or [F, H, W], got {tuple(d.shape)}")
    if single:
        d = d[None]
    f, h, w = d.shape
    on_cpu = isinstance(d, np.ndarray) or d.device.type == "cpu"
    if isinstance(d, Tensor) and on_cpu:
        d = d.numpy()
    dev = torch.device("cpu") if on_cpu else d.device
    Kt = _pose_tensor(K, "K", dev)
    Tg = _pose_tensor(T_gt, "T_gt", dev)
    Tp = _pose_tensor(T_pred, "T_pred", dev)
    if Kt.shape == (3, 3):
        Kt = Kt.expand(f, 3, 3)
    elif Kt.shape != (f, 3, 3):
        raise ValueError(f"K must have shape [3, 3] or [{f}, 3, 3] for depth "
                         f"{tuple(depth.shape)}, got {tuple(Kt.shape)}")
    want = (4, 4) if single else (f, 4, 4)
    for name, T in (("T_gt", Tg), ("T_pred", Tp)):
        if tuple(T.shape) != want:
            raise ValueError(f"{name} must have shape {list(want)} for depth "
                             f"{tuple(depth.shape)}, got {tuple(T.shape)}")
    if single:
        Tg, Tp = Tg.unsqueeze(0), Tp.unsqueeze(0)
    if not depth_scale > 0:
        raise ValueError(f"depth_scale must be positive (raw units per metre), got "
                         f"{depth_scale!r}")
    if not torch.isfinite(Tg).all():
        raise ValueError("T_gt holds non-finite values; drop those frames first")
    Kt = _scaled_intrinsics(Kt, K_size, (h, w))
    missing = ~torch.isfinite(Tp).flatten(1).all(dim=1)
    Tp = torch.where(missing.view(f, 1, 1), Tg, Tp)
    # X' = T_pred⁻¹ T_gt X with the rigid inverse [Rᵀ | −Rᵀt]; in pixels the
    # re-projection of (u, v) at depth z is z·Hm·[u, v, 1] + e up to scale, with
    # Hm = K R K⁻¹, e = K t for [R | t] = T_pred⁻¹ T_gt (third coordinate: depth).
    Rp = Tp[:, :3, :3].transpose(1, 2)
    R = Rp @ Tg[:, :3, :3]
    t = Rp @ (Tg[:, :3, 3:] - Tp[:, :3, 3:])
    Hm = Kt @ R @ torch.linalg.inv(Kt)
    e = (Kt @ t)[..., 0]
    if dtype not in ("float32", "float64"):
        raise ValueError(f"dtype must be 'float32' or 'float64', got {dtype!r}")
    if on_cpu:  # NumPy, in place: several times faster than torch on CPU
        Hn, en, nd = Hm.numpy(), e.numpy(), getattr(np, dtype)
        res = np.array([_dcre_frame_numpy(d[i], Hn[i], en[i], float(depth_scale),
                                          invalid_depth, min_depth, nd) for i in range(f)])
        out = np.where(missing.numpy(), np.nan, res)
    else:
        if d.dtype in (torch.uint16, torch.uint32, torch.uint64):
            d = d.to(torch.int64)  # few ops exist for wide unsigned tensors
        res = _dcre_frames_torch(d, Hm, e, float(depth_scale), invalid_depth, min_depth,
                                 getattr(torch, dtype))
        out = torch.where(missing, float("nan"), res).cpu().numpy()
    return float(out[0]) if single else out


def dcre_batch(depths, K, T_gt, T_pred, depth_scale: float = 1000.0, K_size=None,
               **kwargs) -> np.ndarray:
    r""":func:`dcre` of ``F`` frames: ``depths [F, H, W]``, ``K [3, 3]`` or
    ``[F, 3, 3]``, poses ``[F, 4, 4]``; returns ``[F]`` float64 (NaN = missing)."""
    d = _depth_input(depths, "depths")
    if d.ndim != 3:
        raise ValueError(f"depths must have shape [F, H, W], got {tuple(d.shape)}")
    return dcre(d, K, T_gt, T_pred, depth_scale, K_size, **kwargs)


def dcre_summary(values) -> Dict[str, float]:
    r"""RIO10's aggregates of per-frame DCRE values.

    Args:
        values: one DCRE per evaluated frame, ``[F]``; ``None`` or NaN marks a
            frame without a prediction, which counts as a failure: never below a
            threshold and always an outlier.

    Returns:
        dict with

        * ``"DCRE(0.05)"``, ``"DCRE(0.15)"``: fraction of all ``F`` frames with
          DCRE strictly below 0.05 / 0.15;
        * ``"Outlier(0.5)"``: fraction with DCRE ``>= 0.5`` or missing;
        * ``"Score"``: ``1 + DCRE(0.15) − Outlier(0.5)``, in ``[0, 2]``;
        * ``"count"`` (F), ``"missing"``, ``"median_dcre"`` and ``"mean_dcre"``
          (over the frames with a value; NaN when none).

        With no frames at all the fractions and the Score are NaN.
    """
    if isinstance(values, Tensor):
        values = values.detach().cpu().numpy()
    if isinstance(values, np.ndarray):
        v = values.astype(np.float64).reshape(-1)
    else:
        v = np.array([np.nan if x is None else float(x) for x in values], dtype=np.float64)
    n = v.size
    ok = np.isfinite(v)
    out: Dict[str, float] = {"count": n, "missing": int((~ok).sum())}
    if n == 0:
        nan = float("nan")
        out.update({f"DCRE({DCRE_THRESHOLDS[0]:g})": nan, f"DCRE({DCRE_THRESHOLDS[1]:g})": nan,
                    f"Outlier({OUTLIER_THRESHOLD:g})": nan, "Score": nan,
                    "median_dcre": nan, "mean_dcre": nan})
        return out
    vv = np.where(ok, v, np.inf)
    for th in DCRE_THRESHOLDS:
        out[f"DCRE({th:g})"] = float((vv < th).mean())
    outlier = float((vv >= OUTLIER_THRESHOLD).mean())
    out[f"Outlier({OUTLIER_THRESHOLD:g})"] = outlier
    out["Score"] = 1.0 + out[f"DCRE({DCRE_THRESHOLDS[1]:g})"] - outlier
    out["median_dcre"] = float(np.median(v[ok])) if ok.any() else float("nan")
    out["mean_dcre"] = float(np.mean(v[ok])) if ok.any() else float("nan")
    return out
