r"""The loop of epochs that every trainer of the package runs (the pose models'
:class:`~org_pyg.train.engine.Trainer` and the detector's
:class:`~org_pyg.train.detector.DetectorTrainer`): train an epoch, log it, validate
every ``val_every`` epochs, checkpoint every ``checkpoint_every`` epochs and after
the last, print a progress line; Ctrl-C saves a checkpoint with the position within
the epoch, a second Ctrl-C aborts at once (the previous checkpoint stays valid).

A trainer derives from :class:`EpochLoop` and provides ``cfg`` (``epochs``,
``val_every``, ``checkpoint_every``, ``progress``), ``log`` (a
:class:`~org_pyg.train.engine.MetricsLog`), the counters ``epoch``, ``step_in_epoch``
and ``global_step``, ``last_val``, and the methods :meth:`EpochLoop._train_epoch`,
:meth:`EpochLoop.validate`, :meth:`EpochLoop.save` and
:meth:`EpochLoop._progress_line`.
"""
from __future__ import annotations

import signal
import sys
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

__all__ = ["EpochLoop", "StopFlag", "TrainingInterrupted", "TrainingAborted"]


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped on Ctrl-C after saving a checkpoint (see :attr:`checkpoint`)."""

    def __init__(self, checkpoint: Optional[Path]):
        super().__init__(f"training interrupted; checkpoint: {checkpoint}")
        self.checkpoint = checkpoint


class TrainingAborted(KeyboardInterrupt):
    """Training aborted by a second Ctrl-C: nothing is saved, so the last checkpoint
    written (see :attr:`checkpoint`, ``None`` before the first) is what remains."""

    def __init__(self, checkpoint: Optional[Path]):
        super().__init__(f"training aborted; last checkpoint: {checkpoint}")
        self.checkpoint = checkpoint


# --------------------------------------------------------------------------- SIGINT
class StopFlag:
    """First SIGINT sets a flag checked after each step; the second one raises
    :class:`KeyboardInterrupt` wherever the step is and marks the run aborted, so
    nothing half-updated is saved."""

    def __init__(self):
        self.requested = False
        self.aborted = False
        self._old = None

    def __enter__(self):
        try:
            self._old = signal.signal(signal.SIGINT, self._handle)
        except ValueError:  # not the main thread
            self._old = None
        return self

    def _handle(self, signum, frame):
        if self.requested:
            self.aborted = True
            raise KeyboardInterrupt
        self.requested = True
        print("\ninterrupt: stopping after this step and saving a checkpoint "
              "(Ctrl-C again to abort)", file=sys.stderr)

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


# --------------------------------------------------------------------------- loop
class EpochLoop:
    """The shared loop (see the module docstring)."""

    #: Whether this process logs, prints and writes (rank 0 of several processes).
    is_main = True

    def _train_epoch(self, stop: StopFlag) -> Dict[str, float]:  # pragma: no cover
        """One epoch from ``step_in_epoch`` on; raises :class:`KeyboardInterrupt`
        after the step during which ``stop.requested`` became true."""
        raise NotImplementedError

    def validate(self) -> Dict[str, Any]:  # pragma: no cover
        raise NotImplementedError

    def save(self, reason: str) -> Optional[Path]:  # pragma: no cover
        """Writes the checkpoint (and logs it); returns its path on the main process."""
        raise NotImplementedError

    def _progress_line(self, last: Dict[str, float], with_val: bool) -> str:  # pragma: no cover
        raise NotImplementedError

    def _end_epoch(self) -> None:
        """Called after each completed epoch, before it is validated and saved."""

    def _epoch_extras(self) -> Dict[str, Any]:
        """More fields of the ``epoch`` record (e.g. the learning rates)."""
        return {}

    def _last_checkpoint(self) -> Optional[Path]:
        path = self.ckpt_dir / "last.pt"
        return path if path.exists() else None

    def _run_epochs(self) -> Tuple[Dict[str, float], Optional[Path]]:
        """Trains until ``cfg.epochs`` epochs are complete; returns the last epoch's
        means and the last checkpoint written.

        Raises:
            TrainingInterrupted: on Ctrl-C, after the checkpoint is saved.
            TrainingAborted: on a second Ctrl-C, saving nothing.
        """
        cfg = self.cfg
        last: Dict[str, float] = {}
        ckpt = None
        with StopFlag() as stop:
            while self.epoch < cfg.epochs:
                try:
                    last = self._train_epoch(stop)
                except KeyboardInterrupt:
                    if stop.aborted:  # mid-step: the state may be half-updated
                        self.log.write("aborted", self.global_step, epoch=self.epoch)
                        raise TrainingAborted(self._last_checkpoint()) from None
                    ckpt = self.save("interrupted")
                    self.log.write("interrupted", self.global_step, epoch=self.epoch,
                                   step_in_epoch=self.step_in_epoch)
                    raise TrainingInterrupted(ckpt) from None
                self.epoch += 1
                self.step_in_epoch = 0
                self._end_epoch()
                self.log.write("epoch", self.global_step, epoch=self.epoch, **last,
                               **self._epoch_extras())
                final = self.epoch == cfg.epochs
                validated = bool(cfg.val_every) and (self.epoch % cfg.val_every == 0 or final)
                if validated:
                    self.last_val = self.validate()
                    if self.last_val:
                        self.log.write("val", self.global_step, epoch=self.epoch,
                                       **self.last_val)
                if self.epoch % cfg.checkpoint_every == 0 or final:
                    ckpt = self.save("epoch")
                if self.is_main and cfg.progress:
                    print(self._progress_line(last, validated and bool(self.last_val)),
                          file=sys.stderr)
        return last, ckpt
