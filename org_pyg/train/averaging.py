r"""A uniform average of a model's weights over the last epochs of training
(Polyak averaging; stochastic weight averaging, Izmailov et al. 2018, with the
schedule's own low learning rate).

With ``optim.average_from: E`` the trainer adds the model's state to the average at
the end of every epoch after the first ``E``, and from then on the averaged model is
the one it validates and saves as the checkpoint's ``model`` (what ``eval``,
``localize`` and a warm start read). The weights that keep training are stored
beside it as ``trained_model``, with the number of epochs averaged as
``average_count``, so that ``--resume`` continues both exactly.

BatchNorm statistics are averaged with the weights, as their running estimates are
(exponential moving averages over the same steps); integer buffers (the batch
counters) take the latest value.
"""
from __future__ import annotations

import copy
from typing import Dict, Mapping

import torch

__all__ = ["WeightAverage"]


class WeightAverage:
    r"""The running uniform mean of a module's state dict over the calls of
    :meth:`update`.

    Args:
        model (torch.nn.Module): the module being trained; a frozen copy of it holds
            the average (:attr:`module`), so it costs one more model's memory.

    Attributes:
        module (torch.nn.Module): the averaged model, in eval mode, no gradients.
        count (int): states averaged so far (0: the average is empty).
    """

    def __init__(self, model: torch.nn.Module):
        self.module = copy.deepcopy(model).eval().requires_grad_(False)
        self.count = 0

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Adds ``model``'s current state to the average."""
        self.count += 1
        mine = self.module.state_dict()
        for name, value in model.state_dict().items():
            avg = mine[name]
            if self.count == 1 or not avg.is_floating_point():
                avg.copy_(value)
            else:  # avg += (value - avg) / count, the running mean
                avg.lerp_(value.to(avg.dtype), 1.0 / self.count)

    def state_dict(self) -> Dict[str, torch.Tensor]:
        """The averaged model's state dict (the module's own tensors)."""
        return self.module.state_dict()

    def load(self, state: Mapping[str, torch.Tensor], count: int) -> None:
        """Restores an average of ``count`` states saved as ``state``."""
        self.module.load_state_dict(state)
        self.count = int(count)
