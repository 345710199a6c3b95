"""How the C allocator keeps freed tensor memory in the processes that train.

glibc's ``malloc`` gives every block above its mmap threshold (128 KiB, raised as
blocks are freed, but never above 32 MiB) a mapping of its own and unmaps it on
``free``, and it hands the heap's free top back to the system above its trim
threshold. A CPU training step frees and allocates tensors of that size by the
hundred, so every step faults its working memory back in, page by page: in the
demo, millions of page faults and a tenth of the CPU time in the kernel.
:func:`keep_freed_memory` raises both thresholds, so freed blocks stay in the heap
and the next step reuses them (``docs/benchmarks.md``, *The allocator*). The
command line applies it to every process it trains in; a script calls it once.

It costs resident memory: what the heaviest step used stays mapped until the
process ends (a few per cent in the demo). ``ORG_PYG_MALLOC=system`` keeps glibc's
own settings. Another allocator preloaded (jemalloc, tcmalloc) or glibc tuned by
the user (``MALLOC_*_`` variables) is left as it is, and so is any C library that
is not glibc.
"""
from __future__ import annotations

import ctypes
import os
from typing import Optional

from .._errors import InputError

__all__ = ["keep_freed_memory", "MALLOC_SETTINGS", "MallocSettingError"]

#: ``ORG_PYG_MALLOC``: ``keep`` (default) or ``system`` (glibc's own settings).
MALLOC_SETTINGS = ("keep", "system")
_ENV = "ORG_PYG_MALLOC"

# mallopt(3) parameters and the values set: a block up to 1 GiB comes from the heap,
# and up to 1 GiB of free heap top stays mapped.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_THRESHOLD = 1 << 30

#: glibc's malloc variables: a user who sets one (or a ``glibc.malloc.`` tunable in
#: ``GLIBC_TUNABLES``) has chosen the settings.
_GLIBC_VARIABLES = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_", "MALLOC_TOP_PAD_",
                    "MALLOC_MMAP_MAX_", "MALLOC_ARENA_MAX")


class MallocSettingError(InputError, ValueError):
    """``ORG_PYG_MALLOC`` is not one of :data:`MALLOC_SETTINGS`."""


def _glibc() -> Optional[ctypes.CDLL]:
    try:
        if not os.confstr("CS_GNU_LIBC_VERSION").startswith("glibc"):
            return None
        return ctypes.CDLL("libc.so.6")
    except (AttributeError, ValueError, OSError):
        return None


def keep_freed_memory(setting: Optional[str] = None) -> bool:
    """Keeps freed memory in this process's heap for reuse (see the module).

    Args:
        setting: ``"keep"`` or ``"system"``; default: the ``ORG_PYG_MALLOC``
            environment variable, else ``"keep"``.

    Returns:
        Whether glibc's thresholds were raised: ``False`` for ``"system"``, for a
        C library other than glibc, with another allocator preloaded or with
        glibc's malloc variables set (``MALLOC_*_``, ``glibc.malloc.*`` tunables).

    Raises:
        MallocSettingError: for any other ``setting`` (or variable value).
    """
    setting = os.environ.get(_ENV, "keep") if setting is None else setting
    if setting not in MALLOC_SETTINGS:
        raise MallocSettingError(f"{_ENV} must be one of {MALLOC_SETTINGS}, got {setting!r}")
    if (setting == "system" or any(name in os.environ for name in _GLIBC_VARIABLES)
            or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", "")):
        return False
    preload = os.environ.get("LD_PRELOAD", "")
    if "jemalloc" in preload or "tcmalloc" in preload or "mimalloc" in preload:
        return False
    libc = _glibc()
    if libc is None:
        return False
    # the mmap threshold first: setting it also stops glibc's own adjustment of both
    return bool(libc.mallopt(_M_MMAP_THRESHOLD, _THRESHOLD)
                and libc.mallopt(_M_TRIM_THRESHOLD, _THRESHOLD))
