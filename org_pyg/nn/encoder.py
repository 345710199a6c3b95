r"""Per-detection input encoding: box and class → node feature."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .blocks import ActSpec, NormSpec, LinearBlock, float_input

from .._org_config import CLASS_ENCODINGS


class DetectionEncoder(torch.nn.Module):
    r"""Maps detections to node features,
    :math:`\mathbf{x}_i = \sigma(\mathrm{N}(\mathbf{W}[\mathbf{b}_i \,\|\, e(c_i)]))`.

    Each input row is ``[f_1, ..., f_{F-1}, c]``: box features (by default
    ``cx, cy, w, h`` normalised by the image width / height) followed by the class
    id :math:`c`. The class is encoded as

    * ``"scalar"``: the id as a plain number, :math:`e(c) = c` (the paper's code);
    * ``"embedding"``: a learned vector, :math:`e(c) = \mathbf{E}_c \in
      \mathbb{R}^{d}`;
    * ``"onehot"``: the one-hot vector of length ``num_classes``.

    Args:
        in_channels (int): input width :math:`F` including the class column. (default: ``5``)
        out_channels (int): node feature width. (default: ``64``)
        class_encoding (str): ``"scalar"``, ``"embedding"`` or ``"onehot"``.
        num_classes (int, optional): required for ``"embedding"`` and ``"onehot"``.
        embedding_dim (int): :math:`d` for ``"embedding"``. (default: ``16``)
        norm (str, optional): norm after the linear map. (default: ``None``, as in the paper)
        act (str): activation. (default: ``"leaky_relu"``, slope 0.2)

    Shapes:
        - **input:** :math:`(N, F)`; for ``"embedding"`` / ``"onehot"`` the last
          column holds integral class ids in ``[0, num_classes)``
        - **output:** :math:`(N, F_{out})`

    Integer ``x`` is converted to the parameters' dtype; a float64 ``x`` with float32
    parameters is a :class:`ValueError` (see :func:`~org_pyg.nn.blocks.float_input`).
    A class id outside ``[0, num_classes)`` (embedding / one-hot) is a
    :class:`ValueError`, not an index error.
    """

    def __init__(self, in_channels: int = 5, out_channels: int = 64,
                 class_encoding: str = "scalar", num_classes: Optional[int] = None,
                 embedding_dim: int = 16, norm: NormSpec = None,
                 act: ActSpec = "leaky_relu", act_kwargs: Optional[dict] = None):
        super().__init__()
        if class_encoding not in CLASS_ENCODINGS:
            raise ValueError(f"class_encoding must be one of {CLASS_ENCODINGS}, "
                             f"got {class_encoding!r}")
        if class_encoding != "scalar" and (num_classes is None or num_classes < 1):
            raise ValueError(f"class_encoding={class_encoding!r} needs num_classes >= 1")
        if in_channels < 1 or (class_encoding != "scalar" and in_channels < 2):
            raise ValueError(f"in_channels={in_channels} leaves no class column")
        self.in_channels = in_channels
        self.out_channels = out_channels
        self.class_encoding = class_encoding
        self.num_classes = num_classes
        self.embedding_dim = embedding_dim
        self.embedding = None
        lin_in = in_channels
        if class_encoding == "embedding":
            self.embedding = torch.nn.Embedding(num_classes, embedding_dim)
            lin_in = in_channels - 1 + embedding_dim
        elif class_encoding == "onehot":
            lin_in = in_channels - 1 + num_classes
        self.block = LinearBlock(lin_in, out_channels, norm=norm, act=act,
                                 act_kwargs=act_kwargs)
        self.reset_parameters()

    def reset_parameters(self) -> None:
        self.block.reset_parameters()
        if self.embedding is not None:
            torch.nn.init.normal_(self.embedding.weight)

    def _class_ids(self, column: Tensor) -> Tensor:
        ids = column.round().long()
        if column.numel() and (bool((ids.to(column.dtype) != column).any())
                               or int(ids.min()) < 0 or int(ids.max()) >= self.num_classes):
            raise ValueError(f"class ids (last column of x) must be integers in "
                             f"[0, {self.num_classes}); got values in "
                             f"[{column.min().item()}, {column.max().item()}]")
        return ids

    def forward(self, x: Tensor) -> Tensor:
        x = float_input(x, self.block.lin.weight.dtype, type(self).__name__)
        if x.dim() != 2 or x.size(1) != self.in_channels:
            raise ValueError(f"x must have shape [num_nodes, {self.in_channels}], "
                             f"got {tuple(x.shape)}")
        if self.class_encoding == "scalar":
            return self.block(x)
        ids = self._class_ids(x[:, -1])
        if self.embedding is not None:
            cls = self.embedding(ids)
        else:
            cls = torch.nn.functional.one_hot(ids, self.num_classes).to(x.dtype)
        return self.block(torch.cat([x[:, :-1], cls], dim=-1))

    def __repr__(self) -> str:
        extra = "" if self.class_encoding == "scalar" else f", num_classes={self.num_classes}"
        return (f"{self.__class__.__name__}({self.in_channels}, {self.out_channels}, "
                f"class_encoding={self.class_encoding!r}{extra})")
