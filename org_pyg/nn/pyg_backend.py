r"""Run PyG's own kNN and radius code on this package's kernels.

In PyG 2.8 every neighbour search goes through two ``pyg-lib`` kernels,
``torch.ops.pyg.knn`` and ``torch.ops.pyg.radius``, behind two flags,
``torch_geometric.typing.WITH_KNN`` and ``WITH_RADIUS``:

================================================  ==================================
PyG code                                          looks up
================================================  ==================================
``nn.knn``, ``nn.knn_graph``                      ``WITH_KNN``, ``torch.ops.pyg.knn``
``nn.radius``, ``nn.radius_graph``                ``WITH_RADIUS``, ``torch.ops.pyg.radius``
``DynamicEdgeConv``, ``GravNetConv``, ``XConv``   ``WITH_KNN`` (in ``__init__``),
                                                  ``torch.ops.pyg.knn`` (in ``forward``)
``nn.unpool.knn_interpolate``                     ``torch_geometric.nn.knn`` (imported)
``transforms.KNNGraph`` / ``RadiusGraph``         ``torch_geometric.nn.knn_graph`` /
                                                  ``radius_graph`` (module attribute)
================================================  ==================================

Without pyg-lib each raises ``ImportError: '...' requires 'pyg-lib>=0.6.0'`` (the
layers when constructed, the functions when called). PyG 2.8 ignores torch-cluster
even when it is installed, so torch-cluster alone does not help.

:func:`use_as_pyg_backend` patches exactly these four points: it sets the two flags
and gives the ``torch.ops.pyg`` namespace ``knn`` and ``radius`` attributes that call
:func:`org_pyg.nn.knn` and :func:`org_pyg.nn.radius` (which themselves use
torch-cluster, when installed, where it is faster). Because the patch sits below the
functions, the modules that imported ``knn`` by name are covered too, and nothing
in PyG's modules is replaced. A kernel that pyg-lib provides is left alone.

.. code-block:: python

    from org_pyg.nn import use_as_pyg_backend

    with use_as_pyg_backend():            # or: handle = use_as_pyg_backend() ...
        conv = torch_geometric.nn.DynamicEdgeConv(mlp, k=4)
        out = conv(x, batch)
    # ... handle.restore(), or org_pyg.nn.restore_pyg_backend()

Results follow this package's conventions: neighbours nearest first with ties by the
lower index, radius boundaries excluded and, past ``max_num_neighbors``, the nearest
points kept (pyg-lib keeps an arbitrary subset).

**Worker processes.** A forked ``DataLoader`` worker (Linux's default) inherits the
patch. A spawned one (``multiprocessing_context="spawn"``, the default on macOS and
Windows) starts a fresh interpreter without it, so a ``KNNGraph`` transform in its
dataset would raise pyg-lib's ``ImportError``. Two ways reach it:

* ``worker_init_fn=pyg_backend_worker_init`` patches each worker as it starts;
* while a patch is on, :data:`ENV_VAR` (``ORG_PYG_PYG_BACKEND=1``) is set in
  ``os.environ``, which child processes inherit, and ``import org_pyg`` in a process
  that has it applies the patch for that process's life. A spawned worker imports
  ``org_pyg`` when the main script (re-imported by spawn) or the dataset's module
  does; ``pyg_backend_worker_init`` does not depend on that.

**After the patch.** A layer built while the patch was on (``DynamicEdgeConv``,
``GravNetConv``, ``XConv``) calls ``torch.ops.pyg.knn`` in ``forward``. Once the
patch is removed, that call raises a ``RuntimeError`` saying so, instead of
``torch``'s bare ``AttributeError``.
"""
from __future__ import annotations

import logging
import os
import threading
from typing import Optional

import torch
from torch import Tensor

_log = logging.getLogger(__name__)
_lock = threading.RLock()

#: Patch points: name of the ``torch.ops.pyg`` kernel -> ``torch_geometric.typing`` flag.
_KERNELS = {"knn": "WITH_KNN", "radius": "WITH_RADIUS"}

# While patched: kernel name -> the flag's value before the patch.
_saved: dict[str, bool] = {}
# Number of live handles that asked for the patch, and a counter that module-level
# restore() bumps so that handles from before it can no longer undo a later patch.
_users = 0
_generation = 0

#: Set to ``"1"`` in ``os.environ`` while the patch is on, so that child processes
#: (spawned DataLoader workers) apply it when they import ``org_pyg``.
ENV_VAR = "ORG_PYG_PYG_BACKEND"
# While the patch has set the variable: (its value before, None when unset).
_env_saved: Optional[tuple] = None
# The handle of a patch applied for the life of the process (environment, worker init).
_process_handle: Optional["PyGBackend"] = None


def _ptr_to_batch(ptr: Optional[Tensor], num_nodes: int, device) -> tuple[Tensor, int]:
    if ptr is None:
        return torch.zeros(num_nodes, dtype=torch.long, device=device), 1
    ptr = ptr.to(device=device, dtype=torch.long)
    counts = ptr[1:] - ptr[:-1]
    batch = torch.repeat_interleave(torch.arange(counts.numel(), device=device), counts)
    return batch, counts.numel()


def _knn_kernel(x: Tensor, y: Tensor, ptr_x: Optional[Tensor], ptr_y: Optional[Tensor],
                k: int, cosine: bool = False, num_workers: int = 1) -> Tensor:
    """``torch.ops.pyg.knn``: ``[2, E]``, row 0 indexes ``y``, row 1 indexes ``x``."""
    from .knn import knn_table

    batch_x, bx = _ptr_to_batch(ptr_x, x.size(0), x.device)
    # PyG passes the same set twice for a kNN graph; then the node itself is found at
    # distance exactly 0 (knn_graph drops it afterwards when loop=False)
    same = x is y and (ptr_x is ptr_y or (ptr_x is not None and ptr_y is not None
                                          and torch.equal(ptr_x, ptr_y)))
    if same:
        table = knn_table(x, None, int(k), batch_x, loop=True, cosine=bool(cosine),
                          batch_size=bx, num_workers=int(num_workers))
    else:
        batch_y, by = _ptr_to_batch(ptr_y, y.size(0), x.device)
        table = knn_table(x, y, int(k), batch_x, batch_y, cosine=bool(cosine),
                          batch_size=max(bx, by), num_workers=int(num_workers))
    return table.to_edge_index(flow="target_to_source")


def _radius_kernel(x: Tensor, y: Tensor, ptr_x: Optional[Tensor], ptr_y: Optional[Tensor],
                   r: float, max_num_neighbors: Optional[int] = 32, num_workers: int = 1,
                   ignore_same_index: bool = False) -> Tensor:
    """``torch.ops.pyg.radius``: ``[2, E]``, row 0 indexes ``y``, row 1 indexes ``x``;
    ``ignore_same_index`` drops the pairs ``(i, i)`` (PyG's ``loop=False``)."""
    from .radius import _radius_pairs

    batch_x, bx = _ptr_to_batch(ptr_x, x.size(0), x.device)
    batch_y, by = _ptr_to_batch(ptr_y, y.size(0), x.device)
    same = x is y and bx == by and torch.equal(batch_x, batch_y)
    if same:
        query, neighbor = _radius_pairs(x, None, r, batch_x, None, max_num_neighbors,
                                        int(num_workers), bx, loop=not ignore_same_index,
                                        backend="auto")
    else:
        query, neighbor = _radius_pairs(x, y, r, batch_x, batch_y, max_num_neighbors,
                                        int(num_workers), max(bx, by), loop=True,
                                        backend="auto")
        if ignore_same_index:
            keep = query != neighbor
            query, neighbor = query[keep], neighbor[keep]
    return torch.stack([query, neighbor])


_IMPLEMENTATIONS = {"knn": _knn_kernel, "radius": _radius_kernel}


class PyGBackendRemovedError(RuntimeError):
    """A PyG layer called ``torch.ops.pyg.knn`` / ``radius`` after the patch that
    provided it was removed."""


def _removed_kernel(name: str):
    def kernel(*args, **kwargs):
        raise PyGBackendRemovedError(
            f"torch.ops.pyg.{name} is gone: org_pyg.nn.use_as_pyg_backend() provided it, "
            f"and the patch was removed when its `with` block ended (or restore() was "
            f"called). A PyG layer built while the patch was on (DynamicEdgeConv, "
            f"GravNetConv, XConv) calls this kernel in forward: call the layer inside the "
            f"block (or keep the handle until you are done with it), or use "
            f"org_pyg.nn.DynamicEdgeConv, which needs no patch.")

    kernel.__name__ = f"removed_{name}"
    return kernel


# What a patched kernel's attribute becomes when the patch is removed: it tells the
# layers that looked for the kernel while it was there what happened.
_REMOVED = {name: _removed_kernel(name) for name in _KERNELS}


def _namespace():
    return torch.ops.pyg


def _pyg_provides(name: str) -> bool:
    """Whether the kernel is there without us (pyg-lib, or someone else's)."""
    import torch_geometric.typing as pyg_typing

    if name in _saved:
        return False
    if getattr(pyg_typing, _KERNELS[name], False):
        return True
    if _namespace().__dict__.get(name) is _REMOVED[name]:
        return False
    try:
        getattr(_namespace(), name)
    except (AttributeError, RuntimeError):
        return False
    return True


def _apply() -> tuple[str, ...]:
    import torch_geometric.typing as pyg_typing

    patched = []
    for name, flag in _KERNELS.items():
        if name in _saved:
            patched.append(name)
            continue
        if _pyg_provides(name):
            continue
        _saved[name] = getattr(pyg_typing, flag, False)
        setattr(_namespace(), name, _IMPLEMENTATIONS[name])
        setattr(pyg_typing, flag, True)
        patched.append(name)
    if patched:
        _set_env(True)
    return tuple(patched)


def _set_env(on: bool) -> None:
    global _env_saved
    if on and _env_saved is None:
        _env_saved = (os.environ.get(ENV_VAR),)
        os.environ[ENV_VAR] = "1"
    elif not on and _env_saved is not None:
        (before,) = _env_saved
        if before is None:
            os.environ.pop(ENV_VAR, None)
        else:
            os.environ[ENV_VAR] = before
        _env_saved = None


def _undo() -> None:
    import torch_geometric.typing as pyg_typing

    ns = _namespace()
    for name, before in list(_saved.items()):
        if ns.__dict__.get(name) is _IMPLEMENTATIONS[name]:
            setattr(ns, name, _REMOVED[name])
        setattr(pyg_typing, _KERNELS[name], before)
        del _saved[name]
    _set_env(False)


class PyGBackend:
    r"""Handle returned by :func:`use_as_pyg_backend`.

    Attributes:
        patched (tuple of str): the kernels routed to this package (``"knn"``,
            ``"radius"``); empty when pyg-lib provides both.
        skipped (tuple of str): the kernels left to pyg-lib.

    :meth:`restore` (or leaving the ``with`` block) releases this handle; PyG's
    original state comes back when the last live handle is released. Calling it
    twice is harmless.
    """

    def __init__(self, patched: tuple[str, ...], skipped: tuple[str, ...]):
        self.patched = patched
        self.skipped = skipped
        self._live = bool(patched)
        self._generation = _generation

    @property
    def active(self) -> bool:
        """Whether this handle still holds the patch."""
        return self._live and self._generation == _generation

    def restore(self) -> None:
        """Release this handle (undoing the patch if it is the last one)."""
        global _users
        with _lock:
            if not self._live:
                return
            self._live = False
            if self._generation != _generation:  # restore() already undid it
                return
            _users = max(0, _users - 1)
            if _users == 0:
                _undo()

    def __enter__(self) -> "PyGBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.restore()

    def __repr__(self) -> str:
        return (f"{self.__class__.__name__}(patched={self.patched}, "
                f"skipped={self.skipped}, active={self.active})")


def use_as_pyg_backend() -> PyGBackend:
    r"""Make PyG's own kNN and radius code run on this package's kernels.

    Covers :func:`torch_geometric.nn.knn`, ``knn_graph``, ``radius``,
    ``radius_graph``, :class:`~torch_geometric.nn.conv.DynamicEdgeConv`,
    :class:`~torch_geometric.nn.conv.GravNetConv`,
    :class:`~torch_geometric.nn.conv.XConv`,
    :func:`~torch_geometric.nn.unpool.knn_interpolate` and the
    :class:`~torch_geometric.transforms.KNNGraph` /
    :class:`~torch_geometric.transforms.RadiusGraph` transforms (see the module
    docstring for how). Layers must be constructed after the call: their
    constructors check for the kernel.

    Idempotent: a second call patches nothing new and returns another handle; the
    patch stays until every handle is released (:meth:`PyGBackend.restore`, the end
    of a ``with`` block) or :func:`restore` is called. Where pyg-lib provides a
    kernel it is left in place; the handle's ``skipped`` lists it and an INFO record
    is logged on ``org_pyg.nn.pyg_backend``.

    While the patch is on, :data:`ENV_VAR` is set in ``os.environ`` so that spawned
    child processes apply it when they import ``org_pyg``; for DataLoader workers
    :func:`pyg_backend_worker_init` does it without relying on that import.

    Returns:
        :class:`PyGBackend`, also a context manager.
    """
    global _users
    with _lock:
        patched = _apply()
        skipped = tuple(n for n in _KERNELS if n not in patched)
        if skipped:
            _log.info("pyg-lib provides %s; PyG keeps using it", ", ".join(skipped))
        if patched:
            _users += 1
        return PyGBackend(patched, skipped)


def restore() -> None:
    """Undo :func:`use_as_pyg_backend` at once, whatever handles are live."""
    global _users, _generation
    with _lock:
        _users = 0
        _generation += 1
        _undo()


def pyg_backend_worker_init(worker_id: int) -> None:
    r"""A ``DataLoader`` ``worker_init_fn`` that applies :func:`use_as_pyg_backend`
    in the worker for its whole life, for PyG transforms (``KNNGraph``,
    ``RadiusGraph``) in the dataset of spawned workers
    (``multiprocessing_context="spawn"``).

    .. code-block:: python

        loader = DataLoader(dataset, num_workers=2, multiprocessing_context="spawn",
                            worker_init_fn=pyg_backend_worker_init)

    To combine it with your own initialisation, call it from your function.

    Args:
        worker_id: the worker's index (unused; the signature DataLoader calls).
    """
    _apply_for_process()


def _apply_for_process() -> None:
    """Applies the patch until the process ends (idempotent)."""
    global _process_handle
    with _lock:
        if _process_handle is None or not _process_handle.active:
            _process_handle = use_as_pyg_backend()


def patched_kernels() -> tuple[str, ...]:
    """The kernels currently routed to this package (empty when none)."""
    with _lock:
        return tuple(_saved)
