"""The one check of a device a user names (``device:`` in a config, ``--device``):
what it resolves to on this machine, or one line saying why it cannot be used."""
from __future__ import annotations

import re
from typing import Union

import torch

from ._errors import InputError

__all__ = ["DeviceError", "resolve_device", "DEVICE_CHOICES"]

#: What a device setting may say.
DEVICE_CHOICES = "auto, cpu, cuda, cuda:N or mps"


class DeviceError(InputError, ValueError):
    """A device that is not one of :data:`DEVICE_CHOICES`, or not present here."""


def resolve_device(spec: Union[str, torch.device, None], local_rank: int = 0,
                   what: str = "device") -> torch.device:
    """The :class:`torch.device` of ``spec``.

    ``"auto"`` (or ``None``) → the local CUDA device when one is available, else the
    CPU; ``"cuda"`` → ``cuda:<local_rank>``; ``"cuda:N"`` and ``"mps"`` as named.

    Raises:
        DeviceError: naming ``what`` and the value, for anything else or for a device
            this machine does not have.
    """
    if isinstance(spec, torch.device):
        spec = str(spec)
    spec = "auto" if spec is None else str(spec).strip().lower()
    if spec == "auto":
        return torch.device("cuda", local_rank % torch.cuda.device_count()) \
            if torch.cuda.is_available() else torch.device("cpu")
    if spec == "cpu":
        return torch.device("cpu")
    cuda = re.fullmatch(r"cuda(?::(\d+))?", spec)
    if cuda:
        if not torch.cuda.is_available():
            raise DeviceError(f"{what}: {spec!r}, but this machine has no CUDA device that "
                              f"torch can use (torch {torch.__version__}); use cpu or auto")
        count = torch.cuda.device_count()
        index = local_rank % count if cuda.group(1) is None else int(cuda.group(1))
        if index >= count:
            raise DeviceError(f"{what}: {spec!r}, but this machine has {count} CUDA "
                              f"device(s) (cuda:0 .. cuda:{count - 1})")
        return torch.device("cuda", index)
    if spec == "mps":
        mps = getattr(torch.backends, "mps", None)
        if mps is None or not mps.is_available():
            raise DeviceError(f"{what}: 'mps', but Apple's Metal backend is not available on "
                              f"this machine; use cpu or auto")
        return torch.device("mps")
    raise DeviceError(f"{what}: expected {DEVICE_CHOICES}, got {spec!r}")
