r"""Helpers of the hand-written autograd functions of :mod:`org_pyg.nn`: their
autocast declaration per device, and the dtype rules they share."""
from __future__ import annotations

import functools

import torch

_LOW_PRECISION = (torch.float16, torch.bfloat16)


def stats_dtype(dtype: torch.dtype) -> torch.dtype:
    """The dtype statistics are accumulated in: float32 for bf16 / fp16 inputs."""
    return torch.float32 if dtype in _LOW_PRECISION else dtype


@functools.lru_cache(maxsize=None)
def _on_device(function: type, device_type: str) -> type:
    """``function`` with its autocast behaviour declared for ``device_type``
    (:func:`torch.amp.custom_fwd` / :func:`torch.amp.custom_bwd`): inputs cast to
    ``function.cast_inputs`` (and autocast off inside) when autocast is on, else
    run as given; the backward pass sees the forward's autocast state."""
    fwd = torch.amp.custom_fwd(function.forward, device_type=device_type,
                               cast_inputs=function.cast_inputs)
    bwd = torch.amp.custom_bwd(function.backward, device_type=device_type)
    return type(f"{function.__name__}_{device_type}", (function,),
                {"forward": staticmethod(fwd), "backward": staticmethod(bwd)})


def apply(function: type, *args):
    """``function.apply(*args)`` with its autocast behaviour on ``args[0]``'s device."""
    return _on_device(function, args[0].device.type).apply(*args)


#: Zero low mantissa bits of a float32 holding a number of this dtype.
FREE_BITS = {torch.bfloat16: 16, torch.float16: 13}
