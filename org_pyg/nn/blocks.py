r"""Small building blocks shared by the layers: norm / activation by name and a
Linear → norm → activation block."""
from __future__ import annotations

from typing import Any, Callable, Optional, Union

import torch
from torch import Tensor
from torch_geometric.nn.norm import BatchNorm
from torch_geometric.nn.resolver import activation_resolver

from ._autograd import stats_dtype
from .linear import linear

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


def plain_batch_norm(norm: Optional[torch.nn.Module]) -> Optional[torch.nn.BatchNorm1d]:
    """The :class:`torch.nn.BatchNorm1d` behind ``norm`` (PyG's wrapper or the module
    itself) when it is a per-channel affine batch norm with running statistics, else
    ``None``."""
    module = getattr(norm, "module", norm)
    if (isinstance(module, torch.nn.BatchNorm1d) and module.affine
            and module.track_running_stats):
        return module
    return None


def masked_batch_norm(bn: torch.nn.BatchNorm1d, x: Tensor,
                      mask: Optional[Tensor] = None) -> Tensor:
    r"""``bn`` over the rows of ``x`` where ``mask`` is set (all rows with ``None``),
    with the values, gradients and running-statistics update of
    ``BatchNorm(allow_single_element=True)`` on ``x[mask]``: a training batch with
    fewer than two rows uses the running statistics and updates nothing. Rows
    outside ``mask`` get some finite value. Every step is a tensor operation (no
    boolean indexing, no sync), so it traces as one graph for any mask; bf16 / fp16
    ``x`` is normalised in float32 and returned in its own dtype.

    Shapes:
        - **input:** ``x`` :math:`(R, C)`, ``mask`` :math:`(R)` bool
        - **output:** :math:`(R, C)`
    """
    dtype = x.dtype
    x = x.to(stats_dtype(dtype))
    mean = var = count = None
    if bn.training:
        if mask is None:
            count = x.new_full((), x.size(0))
            mean = x.mean(0)
            var = (x - mean).square().mean(0)
        else:
            w = mask.to(x.dtype)[:, None]
            count = w.sum()
            mean = (x * w).sum(0) / count.clamp(min=1)
            var = ((x - mean).square() * w).sum(0) / count.clamp(min=1)
    return normalize_with(bn, x, mean, var, count).to(dtype)


def norm_rows(norm: torch.nn.Module, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
    """``norm`` (a module of :func:`make_norm`) on the rows of ``x``; with ``mask``
    ``[R]`` a norm over rows sees the masked rows only (others get some finite
    value). A plain batch norm takes :func:`masked_batch_norm` with a mask and while
    ``torch.compile`` traces (no sync, no guard on the row count), else runs as
    itself; a row-wise LayerNorm needs no mask; another norm runs on ``x[mask]``."""
    bn = plain_batch_norm(norm)
    if bn is not None and (mask is not None or torch.compiler.is_compiling()):
        return masked_batch_norm(bn, x, mask)
    if mask is None or isinstance(norm, torch.nn.LayerNorm):
        return norm(x)
    rows = norm(x[mask])
    return x.to(rows.dtype).masked_scatter(mask[:, None], rows)


def normalize_with(bn: torch.nn.BatchNorm1d, x: Tensor, mean: Optional[Tensor],
                   var: Optional[Tensor], count: Optional[Tensor]) -> Tensor:
    r"""``bn``'s affine normalisation of ``x`` by the batch moments ``mean``, ``var``
    (biased, ``[C]``) of ``count`` rows when ``bn`` is training and ``count > 1``,
    updating its running statistics as :class:`torch.nn.BatchNorm1d` does; else by
    the running statistics (``mean`` ``None`` in eval mode). Tensor operations only
    (``count`` a 0-d tensor): it traces as one graph.

    Shapes:
        - **input:** ``x`` :math:`(R, C)`; ``mean``, ``var`` :math:`(C)`
        - **output:** :math:`(R, C)`, ``x``'s dtype
    """
    weight, bias = bn.weight.to(x.dtype), bn.bias.to(x.dtype)
    running_mean, running_var = bn.running_mean.to(x.dtype), bn.running_var.to(x.dtype)
    by_running = (x - running_mean) * (torch.rsqrt(running_var + bn.eps) * weight) + bias
    if mean is None:
        return by_running
    by_batch = (x - mean) * (torch.rsqrt(var + bn.eps) * weight) + bias
    use = count > 1
    with torch.no_grad():
        bn.num_batches_tracked.add_(use.long())
        factor = bn.momentum
        if factor is None:  # cumulative moving average
            factor = 1.0 / bn.num_batches_tracked.clamp(min=1).to(x.dtype)
        factor = torch.where(use, factor, 0.0).to(bn.running_mean.dtype)
        unbiased = var * count / (count - 1).clamp(min=1)
        bn.running_mean.lerp_(mean.detach().to(bn.running_mean.dtype), factor)
        bn.running_var.lerp_(unbiased.detach().to(bn.running_var.dtype), factor)
    return torch.where(use, by_batch, by_running)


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


_LOW = (torch.float16, torch.bfloat16)


def param_dtype(module: torch.nn.Module) -> Optional[torch.dtype]:
    """The dtype of the module's first floating-point parameter (``None``: none)."""
    return next((p.dtype for p in module.parameters() if p.is_floating_point()), None)


def float_input(x: Tensor, dtype: Optional[torch.dtype], owner: str,
                name: str = "x") -> Tensor:
    r"""Node features ``x`` in the parameters' ``dtype`` (``None``: the default dtype),
    the rule of every layer of :mod:`org_pyg.nn`:

    * integer or bool ``x`` is converted to ``dtype``;
    * a floating ``x`` of the same dtype, or a float16 / bfloat16 one inside an
      autocast region (a previous layer's output), is used as it is;
    * a narrower floating ``x`` is widened to ``dtype`` (lossless, e.g. float16 into
      float32 parameters outside autocast);
    * a wider one (float64 into float32 parameters) is a :class:`ValueError` that
      names both dtypes: convert the input with ``.float()``, or the module with
      ``.double()``, rather than lose precision silently.
    """
    if not isinstance(x, Tensor):
        raise ValueError(f"{owner}: {name} must be a torch.Tensor, got {type(x).__name__}")
    if dtype is None:
        dtype = torch.get_default_dtype()
    if x.dtype == dtype:
        return x
    if x.is_complex():
        raise ValueError(f"{owner}: {name} must be real, got {x.dtype}")
    if not x.is_floating_point():
        return x.to(dtype)
    if x.dtype in _LOW and torch.is_autocast_enabled(x.device.type):
        return x
    wider = torch.finfo(x.dtype).bits > torch.finfo(dtype).bits
    if wider or (x.dtype in _LOW and dtype in _LOW):  # or float16 against bfloat16
        cast = {torch.float32: ".float()", torch.float64: ".double()",
                torch.float16: ".half()", torch.bfloat16: ".bfloat16()"}
        raise ValueError(f"{owner}: {name} is {str(x.dtype)[6:]} but the parameters are "
                         f"{str(dtype)[6:]}; pass {name}{cast.get(dtype, f'.to({dtype})')}, "
                         f"or convert the module with {cast.get(x.dtype, f'.to({x.dtype})')}")
    return x.to(dtype)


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
        return self.post(self.linear(x))

    def linear(self, x: Tensor) -> Tensor:
        """The block's linear map alone (:func:`org_pyg.nn.linear.linear`)."""
        return linear(x, self.lin.weight, self.lin.bias)

    def post(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        """The norm and activation of the block, on rows of the linear map's output;
        with a ``mask`` ``[R]`` the batch statistics see its rows only (others get
        some finite value), without indexing: the form ``torch.compile`` traces."""
        if self.norm is not None:
            x = norm_rows(self.norm, x, mask)
        return self.act(x)

    def __repr__(self) -> str:
        norm = None if self.norm is None else self.norm.__class__.__name__
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"norm={norm}, act={self.act})")
