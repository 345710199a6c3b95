"""The records along the data path: a dataset item (:class:`Frame`) and a batch of
them (:class:`FrameBatch`), with their fields in the same order, image, graph,
pose, everywhere (frame datasets, MapNet tuples, ``collate``, training and
evaluation); and the layout of a detection graph's node features ``x [n, 5]``:
the box in :data:`BOX_COLUMNS`, the class id in :data:`CLASS_COLUMN` (read it
with :func:`class_ids`)."""
from __future__ import annotations

from typing import List, NamedTuple, Union

import torch
from torch import Tensor

from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Batch, Data

__all__ = ["Frame", "FrameBatch", "BOX_COLUMNS", "CLASS_COLUMN", "class_ids"]

#: Columns of ``x`` holding the box ``cx, cy, w, h``.
BOX_COLUMNS = slice(0, 4)
#: Column of ``x`` holding the class id (a float column, as the layers read it).
CLASS_COLUMN = 4


def class_ids(x: Tensor) -> Tensor:
    """The integer class ids ``[n]`` of node features ``x [n, 5]``."""
    return x[:, CLASS_COLUMN].round().long()


class Frame(NamedTuple):
    """One dataset item: a frame, or a MapNet tuple of ``S`` frames.

    Attributes:
        image: float32 ``[3, H, W]`` (a tuple: ``[S, 3, H, W]``); ``[3, 0, 0]``
            when the dataset does not decode images (``load_images=False``).
        graph: the detection graph (a tuple: the list of its ``S`` graphs).
        pose: float32 ``[6]`` normalised target ``[t, r]`` (a tuple: ``[S, 6]``).
    """

    image: Tensor
    graph: Union[Data, List[Data]]
    pose: Tensor


class FrameBatch(NamedTuple):
    """A batch of :class:`Frame` items, as ``collate`` / ``collate_tuples`` make it.

    Attributes:
        images: ``[B, 3, H, W]`` (tuples: ``[B, S, 3, H, W]``).
        graphs: a :class:`~torch_geometric.data.Batch` of the ``B`` (``B·S``, in
            row-major ``(b, s)`` order) graphs.
        poses: ``[B, 6]`` (tuples: ``[B, S, 6]``).
    """

    images: Tensor
    graphs: Batch
    poses: Tensor

    def to(self, device: Union[str, torch.device], non_blocking: bool = False) -> "FrameBatch":
        """The whole batch on ``device``."""
        return FrameBatch(self.images.to(device, non_blocking=non_blocking),
                          self.graphs.to(device, non_blocking=non_blocking),
                          self.poses.to(device, non_blocking=non_blocking))
