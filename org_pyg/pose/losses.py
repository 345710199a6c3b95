r"""Pose regression losses with learned weighting (PoseNet, MapNet) and the
optimiser parameter groups of the paper.

Poses are 6-vectors ``[t, r]``: ``t`` the (normalised) camera-to-world translation
and ``r`` the MapNet log quaternion (see :mod:`org_pyg.geometry`).
"""
from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import torch
from torch import Tensor

from ..geometry import relative_pose6

__all__ = ["PoseNetCriterion", "MapNetCriterion", "param_groups"]

RELATIVE_MODES = ("difference", "geometric")
PAIR_MODES = ("consecutive", "all")


def _weight(module: torch.nn.Module, name: str, value: float, learn: bool) -> None:
    tensor = torch.tensor(float(value))
    if learn:
        module.register_parameter(name, torch.nn.Parameter(tensor))
    else:
        module.register_buffer(name, tensor)


def _check_pose(name: str, x: Tensor) -> None:
    if x.dim() < 1 or x.size(-1) != 6:
        raise ValueError(f"{name} must have shape [..., 6] (translation, log quaternion), "
                         f"got {tuple(x.shape)}")


def weighted_pose_loss(pred: Tensor, target: Tensor, beta: Tensor, gamma: Tensor,
                       rotation_weight: float = 1.0) -> Tuple[Tensor, Tensor, Tensor]:
    r"""The learned-weight pose distance of Kendall et al. (2017),

    .. math::
        e^{-\beta}\,\mathrm{L1}(\hat{\mathbf{t}}, \mathbf{t}) + \beta
        + e^{-\gamma}\,w\,\mathrm{L1}(\hat{\mathbf{r}}, \mathbf{r}) + \gamma,

    where L1 is the mean absolute difference over all elements.

    Args:
        pred, target: ``[..., 6]`` poses ``[t, r]``.
        beta, gamma: scalar weights (log-variances).
        rotation_weight (float): the fixed factor :math:`w`.

    Returns:
        ``(total, L1(t), L1(r))``.
    """
    l1_t = (pred[..., :3] - target[..., :3]).abs().mean()
    l1_r = (pred[..., 3:] - target[..., 3:]).abs().mean()
    total = torch.exp(-beta) * l1_t + beta + torch.exp(-gamma) * rotation_weight * l1_r + gamma
    return total, l1_t, l1_r


class PoseNetCriterion(torch.nn.Module):
    r"""PoseNet loss with learned translation / rotation weighting,

    .. math::
        \mathcal{L} = e^{-\beta}\,\mathrm{L1}(\hat{\mathbf{t}}, \mathbf{t}) + \beta
        + e^{-\gamma}\,w\,\mathrm{L1}(\hat{\mathbf{r}}, \mathbf{r}) + \gamma,

    with L1 the mean absolute error over the batch and the three coordinates.

    Args:
        beta (float): initial :math:`\beta`. (default: ``0.0``)
        gamma (float): initial :math:`\gamma`. (default: ``-3.0``)
        learn_beta (bool): make :math:`\beta` an ``nn.Parameter``; otherwise a
            fixed buffer. (default: ``True``)
        learn_gamma (bool): same for :math:`\gamma`. (default: ``True``)
        rotation_weight (float): fixed factor :math:`w` on the rotation term.
            (default: ``1.0``)

    Shapes:
        - **input:** ``pred``, ``target`` :math:`(*, 6)`: ``[t, qlog(q)]``
        - **output:** ``(loss, parts)``: the scalar loss and a dict of detached
          scalars ``t`` (L1 of translation), ``r`` (L1 of rotation), ``beta``,
          ``gamma``.
    """

    def __init__(self, beta: float = 0.0, gamma: float = -3.0, learn_beta: bool = True,
                 learn_gamma: bool = True, rotation_weight: float = 1.0):
        super().__init__()
        _weight(self, "beta", beta, learn_beta)
        _weight(self, "gamma", gamma, learn_gamma)
        self.rotation_weight = float(rotation_weight)

    def forward(self, pred: Tensor, target: Tensor) -> Tuple[Tensor, Dict[str, Tensor]]:
        _check_pose("pred", pred)
        _check_pose("target", target)
        if pred.shape != target.shape:
            raise ValueError(f"pred and target must have the same shape, got "
                             f"{tuple(pred.shape)} and {tuple(target.shape)}")
        loss, l1_t, l1_r = weighted_pose_loss(pred, target, self.beta, self.gamma,
                                              self.rotation_weight)
        parts = {"t": l1_t.detach(), "r": l1_r.detach(), "beta": self.beta.detach(),
                 "gamma": self.gamma.detach()}
        return loss, parts

    def extra_repr(self) -> str:
        return (f"beta={self.beta.detach().item():.3g}, gamma={self.gamma.detach().item():.3g}, "
                f"rotation_weight={self.rotation_weight}")


class MapNetCriterion(torch.nn.Module):
    r"""MapNet loss on tuples of :math:`S` frames,

    .. math::
        \mathcal{L} = d_{\beta,\gamma}(\hat{\mathbf{p}}, \mathbf{p})
        + d_{\beta_r,\gamma_r}(\hat{\mathbf{v}}, \mathbf{v}),

    where :math:`d` is the weighted L1 distance of :class:`PoseNetCriterion`, the
    absolute term runs over all :math:`B \cdot S` frames and the relative term over
    the pairs :math:`(i, j)` of each tuple (consecutive frames :math:`j = i + 1` by
    default, as in MapNet's code; ``pairs="all"`` takes every :math:`i \ne j`, as the
    paper's equation writes), each with its own learnable weights.

    The relative pose :math:`\mathbf{v}_{ij}` of a pair is

    * ``"difference"`` (default): the difference of the 6-vectors,
      :math:`\mathbf{p}_j - \mathbf{p}_i`. This is the loss the paper writes and
      the authors' code trains with, so the default reproduces the reported
      numbers. It ignores that the translation difference is expressed in the world
      frame and that log quaternions do not subtract like rotations.
    * ``"geometric"``: the true relative pose of frame :math:`j` in frame
      :math:`i`'s camera frame, :math:`\mathbf{t}_{ij} =
      \mathbf{R}_i^\top(\mathbf{t}_j - \mathbf{t}_i)` and :math:`\mathbf{r}_{ij} =
      \log(\bar{\mathbf{q}}_i \otimes \mathbf{q}_j)` (see
      :func:`~org_pyg.geometry.relative_pose6`), for predictions and targets
      alike. When the translations are standardised per axis with unequal
      standard deviations the rotated differences are in those scaled units.

    Args:
        beta, gamma (float): initial weights of the absolute term. (default: ``0``, ``-3``)
        rel_beta, rel_gamma (float): initial weights of the relative term.
            (default: ``0``, ``-3``)
        learn_beta, learn_gamma, learn_rel_beta, learn_rel_gamma (bool): which of the
            four weights are ``nn.Parameter`` s. (default: all ``True``)
        rotation_weight (float): fixed factor on both rotation terms. (default: ``1``)
        relative (str): ``"difference"`` or ``"geometric"``. (default: ``"difference"``)
        pairs (str): ``"consecutive"`` or ``"all"``. (default: ``"consecutive"``)

    Shapes:
        - **input:** ``pred``, ``target`` :math:`(B, S, 6)` with :math:`S \ge 2`
        - **output:** ``(loss, parts)``: the scalar loss and a dict of detached
          scalars ``abs``, ``rel`` (the two terms), ``t``, ``r`` (absolute L1s),
          ``rel_t``, ``rel_r`` (relative L1s) and the four weights.
    """

    def __init__(self, beta: float = 0.0, gamma: float = -3.0, rel_beta: float = 0.0,
                 rel_gamma: float = -3.0, learn_beta: bool = True, learn_gamma: bool = True,
                 learn_rel_beta: bool = True, learn_rel_gamma: bool = True,
                 rotation_weight: float = 1.0, relative: str = "difference",
                 pairs: str = "consecutive"):
        super().__init__()
        if relative not in RELATIVE_MODES:
            raise ValueError(f"relative must be one of {RELATIVE_MODES}, got {relative!r}")
        if pairs not in PAIR_MODES:
            raise ValueError(f"pairs must be one of {PAIR_MODES}, got {pairs!r}")
        _weight(self, "beta", beta, learn_beta)
        _weight(self, "gamma", gamma, learn_gamma)
        _weight(self, "rel_beta", rel_beta, learn_rel_beta)
        _weight(self, "rel_gamma", rel_gamma, learn_rel_gamma)
        self.rotation_weight = float(rotation_weight)
        self.relative = relative
        self.pairs = pairs

    def pair_indices(self, num_frames: int, device=None) -> Tuple[Tensor, Tensor]:
        """Frame indices ``(i, j)`` of the pairs in a tuple of ``num_frames`` frames."""
        if self.pairs == "consecutive":
            i = torch.arange(num_frames - 1, device=device)
            return i, i + 1
        grid = torch.arange(num_frames, device=device)
        i, j = torch.meshgrid(grid, grid, indexing="ij")
        keep = i != j
        return i[keep], j[keep]

    def relative_poses(self, poses: Tensor) -> Tensor:
        """Relative 6-vectors ``[B, P, 6]`` of the pairs of each tuple ``[B, S, 6]``."""
        i, j = self.pair_indices(poses.size(1), poses.device)
        a, b = poses[:, i], poses[:, j]
        if self.relative == "difference":
            return b - a
        return relative_pose6(a, b)

    def forward(self, pred: Tensor, target: Tensor) -> Tuple[Tensor, Dict[str, Tensor]]:
        for name, x in (("pred", pred), ("target", target)):
            if x.dim() != 3 or x.size(-1) != 6:
                raise ValueError(f"{name} must have shape [B, S, 6], got {tuple(x.shape)}")
        if pred.shape != target.shape:
            raise ValueError(f"pred and target must have the same shape, got "
                             f"{tuple(pred.shape)} and {tuple(target.shape)}")
        if pred.size(1) < 2:
            raise ValueError(f"MapNetCriterion needs tuples of at least 2 frames, got "
                             f"S = {pred.size(1)}; use PoseNetCriterion for single frames")
        abs_loss, t, r = weighted_pose_loss(pred, target, self.beta, self.gamma,
                                            self.rotation_weight)
        rel_loss, rel_t, rel_r = weighted_pose_loss(
            self.relative_poses(pred), self.relative_poses(target), self.rel_beta,
            self.rel_gamma, self.rotation_weight)
        parts = {"abs": abs_loss, "rel": rel_loss, "t": t, "r": r, "rel_t": rel_t,
                 "rel_r": rel_r, "beta": self.beta, "gamma": self.gamma,
                 "rel_beta": self.rel_beta, "rel_gamma": self.rel_gamma}
        return abs_loss + rel_loss, {k: v.detach() for k, v in parts.items()}

    def extra_repr(self) -> str:
        return (f"relative={self.relative!r}, pairs={self.pairs!r}, "
                f"rotation_weight={self.rotation_weight}")


def _unwrap(model: torch.nn.Module) -> torch.nn.Module:
    wrappers = (torch.nn.DataParallel, torch.nn.parallel.DistributedDataParallel)
    while isinstance(model, wrappers):
        model = model.module
    return model


def param_groups(model: torch.nn.Module, criterion: Optional[torch.nn.Module] = None,
                 backbone_lr: float = 1e-4, lr: float = 1e-3,
                 weight_decay: float = 5e-4) -> List[dict]:
    r"""Optimiser parameter groups as in the paper: the image backbone at
    ``backbone_lr``, every other model parameter at ``lr``, both with
    ``weight_decay``; the criterion's learned loss weights (:math:`\beta, \gamma`) at
    ``lr`` with **no** weight decay, which would otherwise pull them towards 0.

    The backbone is what ``model.backbone_parameters()`` yields (the models of
    :mod:`org_pyg.pose.models` define it); a model without that method has no
    backbone group. Parameters with ``requires_grad=False`` and empty groups are
    left out. Each group carries a ``"name"`` key: ``"backbone"``, ``"head"``,
    ``"loss"``.

    Args:
        model (Module): the pose network (a DDP wrapper is unwrapped).
        criterion (Module, optional): the loss module.
        backbone_lr (float): learning rate of the backbone. (default: ``1e-4``)
        lr (float): learning rate of the rest. (default: ``1e-3``)
        weight_decay (float): weight decay of the model groups. (default: ``5e-4``)

    Returns:
        a list of dicts for :class:`torch.optim.Adam`.

    Example:
        >>> opt = torch.optim.Adam(param_groups(model, criterion))
    """
    for name, value in (("backbone_lr", backbone_lr), ("lr", lr), ("weight_decay", weight_decay)):
        if value < 0:
            raise ValueError(f"{name} must be non-negative, got {value}")
    inner = _unwrap(model)
    backbone_fn = getattr(inner, "backbone_parameters", None)
    backbone = list(backbone_fn()) if callable(backbone_fn) else []
    backbone_ids = {id(p) for p in backbone}
    head = [p for p in model.parameters() if id(p) not in backbone_ids]
    loss = list(criterion.parameters()) if criterion is not None else []
    model_ids = backbone_ids | {id(p) for p in head}
    if any(id(p) in model_ids for p in loss):
        raise ValueError("criterion shares parameters with model; pass them once")
    groups = [
        {"name": "backbone", "params": [p for p in backbone if p.requires_grad],
         "lr": backbone_lr, "weight_decay": weight_decay},
        {"name": "head", "params": [p for p in head if p.requires_grad], "lr": lr,
         "weight_decay": weight_decay},
        {"name": "loss", "params": [p for p in loss if p.requires_grad], "lr": lr,
         "weight_decay": 0.0},
    ]
    return [g for g in groups if g["params"]]
