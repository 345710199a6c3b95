"""Optional accelerators, detected once at import time.

The library never requires these packages; when one is importable, the code that can
use it offers it as a backend. Everything else reads the flags below instead of
trying its own imports.
"""
from __future__ import annotations

import importlib
from types import ModuleType


def _try_import(name: str) -> ModuleType | None:
    try:
        return importlib.import_module(name)
    except Exception:  # ImportError, or a binary built against another torch (OSError)
        return None


torch_cluster = _try_import("torch_cluster")
torch_scatter = _try_import("torch_scatter")
pyg_lib = _try_import("pyg_lib")

WITH_TORCH_CLUSTER = torch_cluster is not None
WITH_TORCH_SCATTER = torch_scatter is not None


def _has_pyg_lib_knn() -> bool:
    # PyG 2.8's own knn calls pyg-lib's `torch.ops.pyg.knn` kernel (pyg-lib >= 0.6).
    if pyg_lib is None:
        return False
    import torch

    try:
        torch.ops.pyg.knn
    except (AttributeError, RuntimeError):
        return False
    return True


WITH_PYG_LIB_KNN = _has_pyg_lib_knn()


def scipy_spatial() -> ModuleType | None:
    """``scipy.spatial`` (the kNN and radius searches' tree), or ``None`` when scipy
    does not import; probed on first use."""
    global _scipy_spatial
    if _scipy_spatial is _UNPROBED:
        _scipy_spatial = _try_import("scipy.spatial")
    return _scipy_spatial


def available() -> dict[str, bool]:
    """Which optional accelerators this installation can use."""
    return {
        "torch_cluster": WITH_TORCH_CLUSTER,
        "torch_scatter": WITH_TORCH_SCATTER,
        "pyg_lib": WITH_PYG_LIB_KNN,
    }


def pycolmap() -> ModuleType | None:
    """The ``pycolmap`` module (the ``colmap`` extra: reading COLMAP models), or
    ``None`` when it is not installed. Not an accelerator: probed on first use, not
    at import time, as it is needed by one dataset only."""
    global _pycolmap
    if _pycolmap is _UNPROBED:
        _pycolmap = _try_import("pycolmap")
    return _pycolmap


_UNPROBED = object()
_pycolmap = _UNPROBED
_scipy_spatial = _UNPROBED
#: The message of a missing ``pycolmap``.
PYCOLMAP_MISSING = ("pycolmap is not installed (install the colmap extra: "
                    "pip install org_pyg[colmap])")
