r"""MapNet tuples: short runs of frames from one sequence, centred on each frame.

The tuple of frame :math:`i` at position :math:`p` of its sequence (length
:math:`L`) holds the frames at positions

.. math::
    \mathrm{clip}(p + o_s - o_{\lfloor S/2 \rfloor},\ 0,\ L - 1), \quad
    o_0 = 0,\ o_s = \textstyle\sum_{r < s} k_r, \quad s = 0..S-1

for ``S = steps`` frames separated by gaps :math:`k_r`: all equal to ``skip``
(MapNet's default, ``steps=3, skip=10`` gives positions ``p-10, p, p+10``), or drawn
uniformly from an inclusive range for a variable skip. Positions are clipped at the
ends of **the frame's own sequence**, so a tuple never holds frames of two
sequences. A sequence is the set of frames sharing a sequence id, in dataset order
(its frames need not be contiguous).
"""
from __future__ import annotations

from typing import Hashable, Optional, Sequence, Tuple, Union

import numpy as np
import torch
from torch.utils.data import Dataset
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Batch

from .records import Frame, FrameBatch

SkipSpec = Union[int, Tuple[int, int]]


def _skip_range(skip: SkipSpec, variable_skip: bool) -> Tuple[int, int]:
    if isinstance(skip, (tuple, list)):
        if len(skip) != 2:
            raise ValueError(f"skip must be an int or an inclusive range (low, high); got {skip!r}")
        lo, hi = int(skip[0]), int(skip[1])
    else:
        lo, hi = (1, int(skip)) if variable_skip else (int(skip), int(skip))
    if lo < 0 or hi < lo:
        raise ValueError(f"skip range must satisfy 0 <= low <= high; got ({lo}, {hi})")
    return lo, hi


def _offsets(gaps: np.ndarray, steps: int) -> np.ndarray:
    """[..., steps - 1] gaps → [..., steps] offsets centred on frame ``steps // 2``."""
    zeros = np.zeros(gaps.shape[:-1] + (1,), np.int64)
    off = np.concatenate([zeros, np.cumsum(gaps, axis=-1)], axis=-1)
    return off - off[..., steps // 2: steps // 2 + 1]


def sequence_positions(sequence_ids: Sequence[Hashable]) -> Tuple[np.ndarray, np.ndarray, list]:
    """For each frame: the index of its sequence and its position in it.

    Returns:
        ``(seq [N], pos [N], members)`` where ``members[seq[i]]`` is the int64 array
        of the global indices of the frames of that sequence, in dataset order, and
        ``members[seq[i]][pos[i]] == i``.
    """
    seq_of = {}
    seq = np.empty(len(sequence_ids), np.int64)
    for i, s in enumerate(sequence_ids):
        seq[i] = seq_of.setdefault(s, len(seq_of))
    members = [np.flatnonzero(seq == j) for j in range(len(seq_of))]
    pos = np.empty(len(sequence_ids), np.int64)
    for m in members:
        pos[m] = np.arange(len(m))
    return seq, pos, members


def tuple_indices(sequence_ids: Sequence[Hashable], steps: int = 3, skip: SkipSpec = 10,
                  variable_skip: bool = False, seed: Optional[int] = None,
                  rng: Optional[np.random.Generator] = None) -> np.ndarray:
    r"""Global frame indices of the tuple centred on every frame.

    Args:
        sequence_ids: the sequence (name or id) of each of the ``N`` frames.
        steps (int): frames per tuple :math:`S`. (default: ``3``)
        skip (int or (int, int)): gap between consecutive frames of a tuple, or an
            inclusive range ``(low, high)`` to draw each gap from. (default: ``10``)
        variable_skip (bool): with an int ``skip``, draw gaps from ``[1, skip]``
            as MapNet's ``variable_skip`` does. (default: ``False``)
        seed (int, optional): seed for drawn gaps (ignored for a fixed skip).
        rng (np.random.Generator, optional): generator to draw from instead of
            ``seed``.

    Returns:
        int64 ``[N, steps]``; row ``i`` holds frame ``i`` at column ``steps // 2``
        (unless clipped away at a sequence end) and only frames of ``i``'s sequence.
    """
    if int(steps) < 1:
        raise ValueError(f"steps must be >= 1; got {steps}")
    steps = int(steps)
    lo, hi = _skip_range(skip, variable_skip)
    n = len(sequence_ids)
    seq, pos, members = sequence_positions(sequence_ids)
    if lo == hi:
        gaps = np.full((n, steps - 1), lo, np.int64)
    else:
        rng = rng if rng is not None else np.random.default_rng(seed)
        gaps = rng.integers(lo, hi + 1, size=(n, steps - 1), dtype=np.int64)
    local = pos[:, None] + _offsets(gaps, steps)
    lengths = np.array([len(m) for m in members], np.int64)
    local = np.clip(local, 0, (lengths[seq] - 1)[:, None])
    out = np.empty((n, steps), np.int64)
    for j, m in enumerate(members):
        rows = seq == j
        out[rows] = m[local[rows]]
    return out


class TupleDataset(Dataset):
    r"""Wraps a frame dataset into MapNet tuples.

    Item ``i`` is the tuple centred on frame ``i`` of ``dataset``: a
    :class:`~org_pyg.data.records.Frame` ``(images [S, 3, H, W], list of S graphs,
    poses [S, 6])``, stacked from the base items ``(image [3, H, W], graph, pose
    [6])``. Batch with :func:`collate_tuples`.

    Args:
        dataset: frame dataset with :class:`~org_pyg.data.records.Frame` items and a
            ``sequences`` attribute (sequence name of each frame), unless
            ``sequences`` is given.
        steps, skip, variable_skip: as in :func:`tuple_indices`.
        seed (int, optional): makes drawn gaps reproducible: item ``i`` in epoch
            ``e`` (see :meth:`set_epoch`) draws from a generator seeded with
            ``(seed, e, i)``, so results do not depend on the order of access or on
            ``DataLoader`` workers. Without a seed gaps are drawn afresh each time.
        sequences (sequence, optional): sequence id of each frame, overriding
            ``dataset.sequences``.

    Attributes:
        tuples (np.ndarray): int64 ``[N, steps]``, the tuples of a fixed skip (for a
            variable skip, those of the epoch-0 draw with ``seed``).
    """

    def __init__(self, dataset, steps: int = 3, skip: SkipSpec = 10,
                 variable_skip: bool = False, seed: Optional[int] = None,
                 sequences: Optional[Sequence[Hashable]] = None):
        if sequences is None:
            sequences = getattr(dataset, "sequences", None)
            if sequences is None:
                raise ValueError(f"{type(dataset).__name__} has no 'sequences' attribute "
                                 f"(sequence name of each frame); pass sequences=")
        sequences = list(sequences)
        if len(sequences) != len(dataset):
            raise ValueError(f"sequences has {len(sequences)} entries for a dataset of "
                             f"{len(dataset)} frames")
        self.dataset = dataset
        self.sequences = sequences
        self.steps = int(steps)
        self.skip_range = _skip_range(skip, variable_skip)
        self.seed = seed
        self.epoch = 0
        self.variable = self.skip_range[0] != self.skip_range[1]
        self._seq, self._pos, self._members = sequence_positions(sequences)
        self.tuples = tuple_indices(sequences, steps, self.skip_range,
                                    rng=self._rng(None) if self.variable else None)

    def set_epoch(self, epoch: int) -> None:
        """Selects the draw of variable gaps (with a seed) for an epoch."""
        self.epoch = int(epoch)

    def _rng(self, index: Optional[int]) -> np.random.Generator:
        if self.seed is None:
            return np.random.default_rng()
        key = [int(self.seed), self.epoch] + ([] if index is None else [int(index)])
        return np.random.default_rng(key)

    def __len__(self) -> int:
        return len(self.dataset)

    def indices(self, index: int) -> np.ndarray:
        """Global frame indices ``[steps]`` of item ``index``."""
        if not self.variable:
            return self.tuples[index]
        lo, hi = self.skip_range
        gaps = self._rng(index).integers(lo, hi + 1, size=self.steps - 1, dtype=np.int64)
        m = self._members[self._seq[index]]
        local = np.clip(self._pos[index] + _offsets(gaps, self.steps), 0, len(m) - 1)
        return m[local]

    def __getitem__(self, index: int):
        if index < 0:
            index += len(self)
        if not 0 <= index < len(self):
            raise IndexError(f"tuple index {index} out of range for {len(self)} frames")
        items = [self.dataset[int(j)] for j in self.indices(index)]
        return Frame(torch.stack([it.image for it in items]), [it.graph for it in items],
                     torch.stack([torch.as_tensor(it.pose) for it in items]))

    def __repr__(self) -> str:
        skip = self.skip_range[0] if not self.variable else self.skip_range
        return (f"{self.__class__.__name__}({len(self)} tuples, steps={self.steps}, "
                f"skip={skip}, sequences={len(self._members)})")


def collate_tuples(batch: Sequence[Frame]) -> FrameBatch:
    r"""Batches :class:`TupleDataset` items.

    Returns:
        a :class:`~org_pyg.data.records.FrameBatch` ``(images [B, S, 3, H, W],
        graphs, poses [B, S, 6])`` where ``graphs`` is a
        :class:`~torch_geometric.data.Batch` of the ``B·S`` graphs in row-major
        ``(b, s)`` order: graph ``b·S + s`` belongs to frame ``s`` of tuple ``b``.
    """
    if len(batch) == 0:
        raise ValueError("collate_tuples got an empty batch")
    shapes = {tuple(b[0].shape) for b in batch}
    if len(shapes) != 1:
        raise ValueError(f"collate_tuples: tuples have different image shapes {sorted(shapes)}; "
                         f"resize the images to one size")
    return FrameBatch(torch.stack([b.image for b in batch]),
                      Batch.from_data_list([g for b in batch for g in b.graph]),
                      torch.stack([b.pose for b in batch]))
