r"""A :class:`torch.nn.Conv2d` whose weight gradient is one matrix product where
the output is small, for the last stage of a ResNet on small images.

On the CPU, oneDNN computes a convolution's weight gradient by giving each thread
part of the batch and a private copy of the whole gradient, then summing the
copies. When the output has few positions (ResNet's ``layer4`` on a 64 px image:
2 × 3 per image) that sum is most of the work: on a 2-core AMD EPYC (AVX2) the
weight gradient of a 512 → 512 3 × 3 convolution on ``[16, 512, 2, 3]`` took
8–32 ms on two threads (the more, the busier the shared machine) and 10–13 ms on
one, against 4–8 ms for the same product written as ``grad_out @ unfold(x)``,
which a GEMM splits over its output instead. The forward pass and the input
gradient are the stock kernels'; only the weight gradient's summation order
differs (``benchmarks/small_conv.py`` measures it).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

__all__ = ["SmallOutputConv2d", "MAX_OUTPUT_POSITIONS", "use_small_output_convs",
           "gemm_weight_grad"]

#: Output positions per image (``H_out * W_out``) up to which the weight gradient
#: is one GEMM. oneDNN's own is as fast from about 4 × 6 on (same measurement).
MAX_OUTPUT_POSITIONS = 12


def gemm_weight_grad(x: Tensor, grad_out: Tensor, weight_shape, stride, padding,
                     dilation) -> Tensor:
    r"""The weight gradient of ``conv2d(x, weight, None, stride, padding, dilation)``
    (groups 1) given the output's gradient, as one GEMM:
    ``grad_out [C_out, N·L] @ unfold(x) [N·L, C_in·kh·kw]``.

    Shapes:
        - **x:** :math:`(N, C_{in}, H, W)`; **grad_out:** :math:`(N, C_{out}, H_{out}, W_{out})`
        - **output:** ``weight_shape`` :math:`(C_{out}, C_{in}, k_h, k_w)`
    """
    cols = F.unfold(x, tuple(weight_shape[2:]), dilation=dilation, padding=padding,
                    stride=stride)  # [N, C_in·kh·kw, L]
    cols = cols.transpose(0, 1).reshape(cols.size(1), -1)  # [C_in·kh·kw, N·L]
    grad = grad_out.transpose(0, 1).reshape(weight_shape[0], -1)  # [C_out, N·L]
    return (grad @ cols.t()).view(weight_shape)


class _GemmWeightGrad(torch.autograd.Function):
    """``conv2d(x, weight)`` (no bias, groups 1) with the weight gradient of
    :func:`gemm_weight_grad`."""

    @staticmethod
    def forward(ctx, x: Tensor, weight: Tensor, stride, padding, dilation) -> Tensor:
        ctx.save_for_backward(x, weight)
        ctx.conv = (stride, padding, dilation)
        return F.conv2d(x, weight, None, stride, padding, dilation)

    @staticmethod
    def backward(ctx, grad_out: Tensor):
        x, weight = ctx.saved_tensors
        stride, padding, dilation = ctx.conv
        grad_x = grad_w = None
        if ctx.needs_input_grad[0]:
            grad_x = torch.ops.aten.convolution_backward(
                grad_out, x, weight, None, list(stride), list(padding), list(dilation),
                False, [0, 0], 1, [True, False, False])[0]
        if ctx.needs_input_grad[1]:
            grad_w = gemm_weight_grad(x, grad_out, weight.shape, stride, padding, dilation)
        return grad_x, grad_w, None, None, None


class SmallOutputConv2d(torch.nn.Conv2d):
    r""":class:`torch.nn.Conv2d` (same parameters, same state dict) that computes
    its weight gradient as one GEMM when the output has at most
    :data:`MAX_OUTPUT_POSITIONS` positions per image, in float32 on the CPU with
    autocast off; everywhere else it is the stock convolution. The forward values
    are the stock kernel's in every case.

    Shapes:
        - **input:** :math:`(N, C_{in}, H, W)`
        - **output:** :math:`(N, C_{out}, H_{out}, W_{out})`
    """

    def _gemm_weight_grad(self, x: Tensor) -> bool:
        if not (self.weight.requires_grad and torch.is_grad_enabled()):
            return False
        if self.bias is not None or self.groups != 1 or self.padding_mode != "zeros":
            return False
        if x.device.type != "cpu" or x.dtype != torch.float32 or x.dim() != 4 \
                or torch.is_autocast_enabled("cpu") or isinstance(self.padding, str):
            return False
        (sh, sw), (ph, pw), (dh, dw) = self.stride, self.padding, self.dilation
        kh, kw = self.kernel_size
        h_out = (x.size(2) + 2 * ph - dh * (kh - 1) - 1) // sh + 1
        w_out = (x.size(3) + 2 * pw - dw * (kw - 1) - 1) // sw + 1
        return h_out * w_out <= MAX_OUTPUT_POSITIONS

    def forward(self, x: Tensor) -> Tensor:
        if self._gemm_weight_grad(x):
            return _GemmWeightGrad.apply(x, self.weight, self.stride, self.padding,
                                         self.dilation)
        return super().forward(x)


def use_small_output_convs(module: torch.nn.Module, enabled: bool = True) -> torch.nn.Module:
    """Makes every plain :class:`torch.nn.Conv2d` in ``module`` a
    :class:`SmallOutputConv2d` (``enabled=False``: every :class:`SmallOutputConv2d`
    a plain :class:`torch.nn.Conv2d` again, the stock kernels throughout), in place
    (parameters and state dict unchanged); returns ``module``."""
    old, new = (torch.nn.Conv2d, SmallOutputConv2d) if enabled else \
        (SmallOutputConv2d, torch.nn.Conv2d)
    for m in module.modules():
        if type(m) is old:
            m.__class__ = new
    return module
