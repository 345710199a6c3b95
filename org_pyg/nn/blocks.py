r"""Small building blocks shared by the layers: norm / activation by name and a
Linear → norm → activation block."""
from __future__ import annotations

from typing import Any, Callable, Optional, Union

import torch
from torch import Tensor
from torch_geometric.nn.norm import BatchNorm
from torch_geometric.nn.resolver import activation_resolver

NormSpec = Union[str, None, Callable[[int], torch.nn.Module]]
ActSpec = Union[str, None, Callable[..., torch.nn.Module]]

#: Default keyword arguments per activation name; LeakyReLU(0.2) as in the paper's code.
DEFAULT_ACT_KWARGS = {"leaky_relu": {"negative_slope": 0.2}}


def make_norm(norm: NormSpec, channels: int, **kwargs: Any) -> Optional[torch.nn.Module]:
    """A row-wise normalisation layer for ``[num_rows, channels]`` inputs.

    ``"batch_norm"`` is PyG's :class:`~torch_geometric.nn.norm.BatchNorm` with
    ``allow_single_element=True``: a training batch with a single row falls back
    to the running statistics instead of raising. ``"layer_norm"`` normalises each
    row on its own. ``None`` or ``"none"`` disables normalisation; a callable is
    called with ``channels``.
    """
    if norm is None or norm == "none":
        return None
    if callable(norm) and not isinstance(norm, str):
        return norm(channels, **kwargs)
    if norm == "batch_norm":
        kwargs.setdefault("allow_single_element", True)
        return BatchNorm(channels, **kwargs)
    if norm == "layer_norm":
        return torch.nn.LayerNorm(channels, **kwargs)
    raise ValueError(f"norm must be 'batch_norm', 'layer_norm', None or a callable, "
                     f"got {norm!r}")


def make_act(act: ActSpec, act_kwargs: Optional[dict] = None) -> torch.nn.Module:
    """An activation module by name (any :mod:`torch.nn` activation PyG resolves)."""
    if act is None or act == "none":
        return torch.nn.Identity()
    if isinstance(act, torch.nn.Module):
        return act
    if isinstance(act, str):
        kwargs = dict(DEFAULT_ACT_KWARGS.get(act, {}))
        kwargs.update(act_kwargs or {})
        return activation_resolver(act, **kwargs)
    return act(**(act_kwargs or {}))


def init_linear(lin: torch.nn.Linear) -> None:
    """Kaiming-normal weights and zero bias, the initialisation of the paper's code."""
    torch.nn.init.kaiming_normal_(lin.weight)
    if lin.bias is not None:
        torch.nn.init.zeros_(lin.bias)


class LinearBlock(torch.nn.Module):
    r"""Linear → norm → activation: :math:`\mathbf{y} = \sigma(\mathrm{N}(\mathbf{W}\mathbf{x}
    + \mathbf{b}))`, the bias dropped when a norm follows.

    Args:
        in_channels (int): input width.
        out_channels (int): output width.
        norm (str or callable, optional): see :func:`make_norm`. (default: ``"batch_norm"``)
        act (str, optional): activation name. (default: ``"leaky_relu"``, slope 0.2)
        act_kwargs (dict, optional): activation arguments.

    Shapes:
        - **input:** :math:`(N, F_{in})`
        - **output:** :math:`(N, F_{out})`
    """

    def __init__(self, in_channels: int, out_channels: int, norm: NormSpec = "batch_norm",
                 act: ActSpec = "leaky_relu", act_kwargs: Optional[dict] = None):
        super().__init__()
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.norm = make_norm(norm, out_channels)
        self.lin = torch.nn.Linear(in_channels, out_channels, bias=self.norm is None)
        self.act = make_act(act, act_kwargs)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        init_linear(self.lin)
        if self.norm is not None and hasattr(self.norm, "reset_parameters"):
            self.norm.reset_parameters()

    def forward(self, x: Tensor) -> Tensor:
        x = self.lin(x)
        if self.norm is not None:
            x = self.norm(x)
        return self.act(x)

    def __repr__(self) -> str:
        norm = None if self.norm is None else self.norm.__class__.__name__
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"norm={norm}, act={self.act})")
