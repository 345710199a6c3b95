"""org_pyg: Object Relation Graph layers for PyTorch Geometric and the camera
relocalization models built on them.

Layers, lowest first (a module imports only its own layer or lower ones; see
``docs/architecture.md``):

0. private helpers (``org_pyg._*``) and :mod:`org_pyg.geometry`;
1. :mod:`org_pyg.nn` (the layers), :mod:`org_pyg.data`, :mod:`org_pyg.detect`;
2. :mod:`org_pyg.pose` (the pose networks and losses);
3. :mod:`org_pyg.eval` (metrics, prediction, plots);
4. :mod:`org_pyg.train` (configurations, checkpoints, the training loop);
5. :mod:`org_pyg.experiments` (evaluation from a config, ablation, demo, the
   commands) and :mod:`org_pyg.cli`.

Every subpackage loads on first use: ``import org_pyg`` imports neither torch nor
torch_geometric, unless ``ORG_PYG_PYG_BACKEND=1`` is set: then it applies
:func:`org_pyg.nn.use_as_pyg_backend` for the life of the process (the patch sets it
for its child processes, such as spawned DataLoader workers).
"""
import os as _os

from ._lazy import attach

__version__ = "0.1.0"

__getattr__, __dir__, _PUBLIC = attach(
    __name__, ("geometry", "nn", "data", "detect", "pose", "eval", "train", "experiments"))
__all__ = ["__version__", *_PUBLIC]

if _os.environ.get("ORG_PYG_PYG_BACKEND") == "1":
    from .nn.pyg_backend import _apply_for_process

    _apply_for_process()
