r"""The core that the neighbour searches share (:mod:`~org_pyg.nn.knn` and
:mod:`~org_pyg.nn.radius`): input checks with one wording, the number of graphs of a
batch, one backend policy, the padded per-graph layout, and the matmul-precision
probe that decides whether float32 distances can be trusted.

Backend policy (both searches): ``"auto"`` runs the tree (``"scipy"``) on the CPU,
outside ``torch.compile``, when the caller says it pays for these points (large
graphs of few features: each search measures its own crossover), else ``"torch"``.
It never picks an optional package (torch-cluster, pyg-lib): those run only when
asked for by name, and an absent one is an ``ImportError`` naming the package.
"""
from __future__ import annotations

import contextlib
from typing import Callable, Optional, Sequence, Tuple

import torch
from torch import Tensor

from .. import _optional

__all__ = ["check_flow", "check_points", "check_pair", "check_batch", "num_graphs",
           "check_workers", "resolve_backend", "exact_fp32_matmul", "no_autocast",
           "graph_ptr", "layout", "pad"]


# --------------------------------------------------------------------------- inputs
def check_flow(flow: str) -> None:
    if flow not in ("source_to_target", "target_to_source"):
        raise ValueError(
            f"flow must be 'source_to_target' or 'target_to_source', got {flow!r}")


def check_points(name: str, x, vectors: bool = False) -> Tensor:
    """``x`` as a ``[num_nodes, num_features]`` tensor of real numbers (floating
    point or integer); with ``vectors``, a 1-D tensor is read as ``[num_nodes, 1]``."""
    if not isinstance(x, Tensor):
        raise ValueError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    if vectors and x.dim() == 1:
        x = x.view(-1, 1)
    if x.dim() != 2:
        raise ValueError(f"{name} must have shape [num_nodes, num_features], "
                         f"got shape {tuple(x.shape)}")
    if x.dtype == torch.bool or x.is_complex():
        raise ValueError(f"{name} must hold real numbers (a floating-point or integer "
                         f"tensor), got {x.dtype}")
    return x


def check_pair(x: Tensor, y: Tensor) -> None:
    """Reference points ``x`` and query points ``y`` must be comparable."""
    if y.size(1) != x.size(1):
        raise ValueError(f"x and y must have the same number of features, got "
                         f"{x.size(1)} and {y.size(1)}")
    if y.device != x.device:
        raise ValueError(f"x and y are on different devices ({x.device}, {y.device})")


def check_batch(name: str, batch: Optional[Tensor], num_nodes: int,
                device: torch.device) -> Tensor:
    """``batch`` as a sorted long vector of graph indices on ``device`` (all zeros
    for ``None``)."""
    if batch is None:
        return torch.zeros(num_nodes, dtype=torch.long, device=device)
    if not isinstance(batch, Tensor) or batch.dim() != 1:
        raise ValueError(f"{name} must be a 1-D tensor of graph indices")
    if batch.dtype not in (torch.int32, torch.int64):
        raise ValueError(f"{name} must hold integers, got {batch.dtype}")
    if batch.numel() != num_nodes:
        raise ValueError(f"{name} has {batch.numel()} entries but there are "
                         f"{num_nodes} nodes")
    batch = batch.to(device=device, dtype=torch.long)
    if num_nodes > 0:
        if bool((batch < 0).any()):
            raise ValueError(f"{name} holds negative graph indices")
        if num_nodes > 1 and bool((batch[1:] < batch[:-1]).any()):
            raise ValueError(f"{name} must be sorted (nodes of one graph contiguous, "
                             "graphs in increasing order), as PyG's Batch produces")
    return batch


def num_graphs(batch_size: Optional[int], *batches: Tensor) -> int:
    """The number of graphs: ``batch_size`` when given (at least what the batch
    vectors index: trailing graphs may be empty), else what they index."""
    if batch_size is not None and (isinstance(batch_size, bool)
                                   or not isinstance(batch_size, int) or batch_size < 0):
        raise ValueError(f"batch_size must be an integer >= 0 or None, got {batch_size!r}")
    needed = max((int(b.max()) + 1 for b in batches if b.numel() > 0), default=0)
    if batch_size is None:
        return needed
    if batch_size < needed:
        raise ValueError(f"batch_size={batch_size} but the batch vectors index "
                         f"{needed} graphs")
    return int(batch_size)


def check_workers(num_workers) -> int:
    if isinstance(num_workers, bool) or not isinstance(num_workers, int) or num_workers < 1:
        raise ValueError(f"num_workers must be an integer >= 1, got {num_workers!r}")
    return num_workers


# --------------------------------------------------------------------------- backends
def resolve_backend(backend: str, choices: Sequence[str], device: torch.device,
                    tree_pays: Callable[[], bool], *, cosine: bool = False,
                    cpu_only: Tuple[str, ...] = ("scipy",)) -> str:
    """The backend that runs (see the module docstring for ``"auto"``).

    Args:
        backend: what the caller asked for; one of ``choices``.
        device: where the points are.
        tree_pays: whether the tree beats the dense search for these points (called
            only where the tree could run).
        cosine: the search ranks by cosine distance (torch-cluster cannot on CPU).
        cpu_only: backends that need the points on the CPU.

    Raises:
        ValueError: an unknown backend, or one that cannot run here.
        ImportError: naming the optional package a backend needs.
    """
    if backend not in choices:
        raise ValueError(f"backend must be one of {tuple(choices)}, got {backend!r}")
    on_cpu = device.type == "cpu"
    if backend == "auto":
        if (on_cpu and not torch.compiler.is_compiling()  # the tree is not traceable
                and _optional.scipy_spatial() is not None and tree_pays()):
            return "scipy"
        return "torch"
    if backend in cpu_only and not on_cpu:
        raise ValueError(f"backend={backend!r} runs on CPU only; got tensors on {device} "
                         "(use backend='torch')")
    if backend == "scipy" and _optional.scipy_spatial() is None:
        raise ImportError("backend='scipy' needs the optional package scipy "
                          "(pip install 'org-pyg[accel]')")
    if backend == "torch_cluster" and cosine and on_cpu:
        raise ValueError("backend='torch_cluster' does not support cosine=True on CPU; "
                         "use backend='torch'")
    if backend == "torch_cluster" and not _optional.WITH_TORCH_CLUSTER:
        raise ImportError("backend='torch_cluster' needs the optional package "
                          "torch-cluster (pip install 'org-pyg[accel]')")
    if backend == "pyg_lib" and not _optional.WITH_PYG_LIB_KNN:
        raise ImportError("backend='pyg_lib' needs pyg-lib>=0.6 with its knn kernel")
    return backend


# --------------------------------------------------------------------------- arithmetic
def exact_fp32_matmul(device: torch.device) -> bool:
    """Whether float32 matmuls on ``device`` run in full float32 (no TF32 / bf16
    inputs, as ``torch.set_float32_matmul_precision("high" | "medium")`` allows)."""
    try:
        if device.type == "cuda":
            precision = torch.backends.cuda.matmul.fp32_precision
        elif device.type == "cpu":
            precision = torch.backends.mkldnn.matmul.fp32_precision
        else:
            precision = "none"
        if precision in ("tf32", "bf16"):
            return False
        if precision == "ieee":
            return True
        return torch.get_float32_matmul_precision() == "highest"
    except (AttributeError, RuntimeError):  # mixed legacy / new settings: assume reduced
        return False


def no_autocast(device: torch.device):
    """A region where autocast is off on ``device`` (distances are never computed in
    a reduced precision)."""
    try:
        return torch.autocast(device_type=device.type, enabled=False)
    except Exception:  # a device type autocast does not know
        return contextlib.nullcontext()


# --------------------------------------------------------------------------- layout
def graph_ptr(batch: Tensor, num_graphs: int) -> Tuple[Tensor, Tensor]:
    """Node counts per graph ``[B]`` and ``ptr`` ``[B + 1]`` (first node of each
    graph, then ``N``) of a sorted ``batch`` vector."""
    counts = torch.bincount(batch, minlength=num_graphs)
    ptr = torch.zeros(num_graphs + 1, dtype=torch.long, device=batch.device)
    torch.cumsum(counts, dim=0, out=ptr[1:])
    return counts, ptr


def layout(x: Tensor, batch: Tensor, num_graphs: int):
    """Node counts per graph, ``ptr`` (first node of each graph, then ``N``), the
    largest graph's size and each node's index within its graph."""
    counts, ptr = graph_ptr(batch, num_graphs)
    n_max = int(counts.max()) if num_graphs > 0 else 0
    local = torch.arange(x.size(0), device=x.device) - ptr[batch]
    return counts, ptr, n_max, local


def pad(x: Tensor, batch: Tensor, num_graphs: int):
    """Scatter ``x [N, F]`` into ``[B, n_max, F]``; also return counts, ptr and local
    index."""
    counts, ptr, n_max, local = layout(x, batch, num_graphs)
    dense = x.new_zeros(num_graphs, n_max, x.size(1))
    dense[batch, local] = x
    return dense, counts, ptr, local
