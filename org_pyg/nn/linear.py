r"""The linear map :math:`\mathbf{x}\mathbf{W}^\top + \mathbf{b}` of the layers, with a
float32 CPU path through oneDNN.

torch's float32 matrix product on x86 CPUs is MKL's, and MKL runs its AVX-512 kernels
on Intel CPUs only: on an AMD EPYC with AVX-512 it takes its AVX2 kernels, about half
the speed of the oneDNN kernels that torch also ships (``torch.ops.mkldnn``, the ones
its bf16 products already use). Measured in ``benchmarks/step_variants.py org gemm``
(docs/benchmarks.md). :func:`linear` sends a float32 CPU product to oneDNN where that
is the faster library (:func:`gemm_backend`), forward and backward, and to
:func:`torch.nn.functional.linear` everywhere else (autocast, other dtypes, other
devices), so the values are float32 products either way and only their summation
order differs.
"""
from __future__ import annotations

import os
from typing import Optional

import torch
from torch import Tensor

#: ``ORG_PYG_CPU_GEMM``: ``auto`` (default), ``onednn`` or ``aten`` (torch's own).
GEMM_BACKENDS = ("auto", "onednn", "aten")
_ENV = "ORG_PYG_CPU_GEMM"


def _cpu_vendor() -> str:
    """The x86 vendor string of ``/proc/cpuinfo`` (``""`` where there is none)."""
    try:
        with open("/proc/cpuinfo", encoding="ascii", errors="replace") as f:
            for line in f:
                if line.startswith("vendor_id"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return ""


def _onednn_available() -> bool:
    if not torch.backends.mkldnn.is_available():
        return False
    try:
        torch.ops.mkldnn._linear_pointwise
    except (AttributeError, RuntimeError):
        return False
    return True


def gemm_backend(choice: Optional[str] = None) -> str:
    """The library of the float32 CPU products: ``"onednn"`` or ``"aten"``.

    ``choice`` (default: the ``ORG_PYG_CPU_GEMM`` environment variable, else
    ``"auto"``): ``"auto"`` picks oneDNN on x86 CPUs with AVX2 that are not Intel's
    (MKL's AVX-512 kernels are Intel-only) and torch's product elsewhere;
    ``"onednn"`` asks for oneDNN (torch's product where torch has no oneDNN).
    """
    choice = os.environ.get(_ENV, "auto") if choice is None else choice
    if choice not in GEMM_BACKENDS:
        raise ValueError(f"{_ENV} must be one of {GEMM_BACKENDS}, got {choice!r}")
    if choice == "aten" or not _onednn_available():
        return "aten"
    if choice == "onednn":
        return "onednn"
    capability = torch.backends.cpu.get_cpu_capability()
    vector = capability.startswith("AVX512") or capability.startswith("AVX2")
    return "onednn" if vector and _cpu_vendor() not in ("", "GenuineIntel") else "aten"


#: the library :func:`linear` uses now (set with :func:`set_gemm_backend`)
_ACTIVE = gemm_backend()


def set_gemm_backend(choice: str) -> str:
    """Use ``choice`` (see :func:`gemm_backend`) from now on; returns the library
    used before. Code compiled earlier recompiles on its next call."""
    global _ACTIVE
    previous, _ACTIVE = _ACTIVE, gemm_backend(choice)
    return previous


def linear(x: Tensor, weight: Tensor, bias: Optional[Tensor] = None) -> Tensor:
    r""":math:`\mathbf{x}\mathbf{W}^\top + \mathbf{b}`, as
    :func:`torch.nn.functional.linear`.

    Shapes: ``x`` :math:`(N, F_{in})`, ``weight`` :math:`(F_{out}, F_{in})`, ``bias``
    :math:`(F_{out})` or ``None`` → :math:`(N, F_{out})`. Other ranks, dtypes,
    devices, autocast and :mod:`torch.func` transforms (``vmap``, ``grad``, …) go
    to :func:`torch.nn.functional.linear`, and so do mismatched widths, which it
    refuses with its own error.
    """
    if (x.dim() == 2 and weight.dim() == 2 and x.size(1) == weight.size(1)
            and x.device.type == "cpu" and x.dtype == torch.float32
            and weight.dtype == torch.float32 and (bias is None or bias.dtype == torch.float32)
            and not torch.is_autocast_enabled("cpu") and _ACTIVE == "onednn"
            and not torch._C._are_functorch_transforms_active()):
        return _onednn_linear(x, weight, bias)
    return torch.nn.functional.linear(x, weight, bias)


def _product(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    if x.size(0) == 0 or x.size(1) == 0 or weight.size(0) == 0:
        out = x.new_zeros(x.size(0), weight.size(0))
        return out if bias is None else out + bias
    return torch.ops.mkldnn._linear_pointwise(x, weight, bias, "none", [], "")


# One torch.library operator, so that torch.compile calls it as it is (inductor's own
# lowering of the oneDNN linear wants constant weights) and the graph has no break.
@torch.library.custom_op("org_pyg::onednn_linear", mutates_args=())
def _onednn_linear(x: Tensor, weight: Tensor, bias: Optional[Tensor]) -> Tensor:
    return _product(x, weight, bias)


@_onednn_linear.register_fake
def _(x, weight, bias):
    return x.new_empty((x.size(0), weight.size(0)))


def _setup_context(ctx, inputs, output):
    x, weight, bias = inputs
    ctx.save_for_backward(x, weight)
    ctx.has_bias = bias is not None


def _backward(ctx, grad):
    x, weight = ctx.saved_tensors
    grad_x = grad_w = grad_b = None
    if ctx.needs_input_grad[0]:
        grad_x = _onednn_linear(grad, weight.t(), None)  # grad @ W
    if ctx.needs_input_grad[1]:
        grad_w = _onednn_linear(grad.t(), x.t(), None)  # grad^T @ x
    if ctx.has_bias and ctx.needs_input_grad[2]:
        grad_b = grad.sum(0)
    return grad_x, grad_w, grad_b


_onednn_linear.register_autograd(_backward, setup_context=_setup_context)

