r"""A uniform average of a model's weights over the last epochs of training
(Polyak averaging; stochastic weight averaging, Izmailov et al. 2018, with the
schedule's own low learning rate).

With ``optim.average_from: E`` the trainer adds the model's state to the average at
the end of every epoch after the first ``E``, and from then on the averaged model is
the one it validates and saves as the checkpoint's ``model`` (what ``eval``,
``localize`` and a warm start read). The weights that keep training are stored
beside it as ``trained_model``, with the number of epochs averaged as
``average_count``, so that ``--resume`` continues both exactly.

Floating buffers are averaged with the weights and integer ones (the batch
counters) take the latest value; but an average of BatchNorm running statistics is
not the statistics of the averaged weights' activations, so before the average is
validated or saved the trainer recomputes them (:func:`recompute_batchnorm`, as
``torch.optim.swa_utils.update_bn`` does): one forward pass over the training
frames, with the generator states put back afterwards so that training goes on
exactly as without it.
"""
from __future__ import annotations

import copy
from typing import Any, Callable, Dict, Iterable, Mapping

import torch

__all__ = ["WeightAverage", "recompute_batchnorm"]


class WeightAverage:
    r"""The running uniform mean of a module's state dict over the calls of
    :meth:`update`.

    Args:
        model (torch.nn.Module): the module being trained; a frozen copy of it holds
            the average (:attr:`module`), so it costs one more model's memory.

    Attributes:
        module (torch.nn.Module): the averaged model, in eval mode, no gradients.
        count (int): states averaged so far (0: the average is empty).
        stale (bool): the BatchNorm statistics are not yet recomputed for the
            latest average (set by :meth:`update`; the trainer clears it).
    """

    def __init__(self, model: torch.nn.Module):
        self.module = copy.deepcopy(model).eval().requires_grad_(False)
        self.count = 0
        self.stale = False

    @torch.no_grad()
    def update(self, model: torch.nn.Module) -> None:
        """Adds ``model``'s current state to the average."""
        self.count += 1
        self.stale = True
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
        self.stale = False


@torch.no_grad()
def recompute_batchnorm(model: torch.nn.Module, batches: Iterable[Any],
                        forward: Callable[[torch.nn.Module, Any], Any]) -> int:
    """Sets the running statistics of ``model``'s BatchNorm layers to their
    cumulative mean over ``batches`` (``forward(model, batch)`` runs one), in train
    mode, without gradients. Layers that stay in eval mode in train mode (a frozen
    trunk's) keep theirs. Returns the number of layers recomputed; with none,
    ``batches`` is not read."""
    was_training = model.training
    model.train()
    norms = [m for m in model.modules()
             if isinstance(m, torch.nn.modules.batchnorm._BatchNorm) and m.training
             and m.track_running_stats]
    try:
        if norms:
            momenta = [m.momentum for m in norms]
            for m in norms:
                m.reset_running_stats()
                m.momentum = None  # a cumulative mean over the batches
            try:
                for batch in batches:
                    forward(model, batch)
            finally:
                for m, momentum in zip(norms, momenta):
                    m.momentum = momentum
    finally:
        model.train(was_training)
    return len(norms)
