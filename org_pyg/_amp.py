"""The ``amp`` setting: names, the autocast context, and ``auto``'s choice.

bf16 pays only where the hardware computes it: with AMX or AVX-512 BF16 a bf16
matmul runs about twice the float32 rate, while a CPU without them (AVX2 only)
emulates it, and a training step under bf16 autocast is then tens of times slower
than in float32. ``auto`` therefore picks bf16 on such CPUs and float32 elsewhere.
"""
from __future__ import annotations

import torch

#: ``amp`` value → autocast dtype (``None``: float32, no autocast); ``"auto"``, also
#: accepted, is resolved to one of these first (:func:`resolve_amp`).
AMP_DTYPES = {"off": None, "bf16": torch.bfloat16, "fp16": torch.float16}


def native_bf16(device: torch.device | str) -> bool:
    """Whether ``device`` computes bf16 matmuls natively: a CPU with AMX tiles or
    AVX-512 BF16, or a CUDA device that supports bf16."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type != "cpu":
        return False
    checks = ("_is_amx_tile_supported", "_is_avx512_bf16_supported")
    return any(bool(getattr(torch.cpu, name, lambda: False)()) for name in checks)


def resolve_amp(amp: str, device: torch.device | str) -> str:
    """``amp`` with ``"auto"`` replaced by what ``device`` runs fastest: ``"bf16"``
    where bf16 is native (:func:`native_bf16`), else ``"fp16"`` on CUDA and
    ``"off"`` (float32) elsewhere. Other values are returned unchanged."""
    if amp == "auto":
        if native_bf16(device):
            return "bf16"
        return "fp16" if torch.device(device).type == "cuda" else "off"
    if amp not in AMP_DTYPES:
        raise ValueError(f"amp: expected one of {['auto', *AMP_DTYPES]}, got {amp!r}")
    return amp


def autocast(device: torch.device | str, amp: str):
    """The :func:`torch.autocast` context of ``amp`` on ``device``; a disabled one
    for ``"off"`` (and for ``"auto"`` where it resolves to float32)."""
    dtype = AMP_DTYPES[resolve_amp(amp, device)]
    return torch.autocast(torch.device(device).type, dtype=dtype or torch.bfloat16,
                          enabled=dtype is not None)
