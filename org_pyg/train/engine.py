r"""The training loop: epochs of optimiser steps, logging, validation, checkpoints,
exact resumption, Ctrl-C and multi-process (``torchrun``) training.

Reproducibility. The model is initialised from ``seed``; each epoch's frame order
comes from a :class:`~torch.utils.data.DistributedSampler` seeded with ``seed``
and the epoch (one process is the case ``num_replicas=1``), and the DataLoader
gets its own generator seeded the same way. Dropout and the augmentations draw
from the global Python / NumPy / torch generators, whose states go into every
checkpoint (one set per process). Resuming therefore continues bit for bit where
the checkpoint was taken, on the CPU with ``num_workers=0``; with workers the
worker generators restart from the epoch's seed, so a run resumed mid-epoch
differs in its augmentation draws.

Checkpoints (``<output>/checkpoints/last.pt`` and the one before as ``prev.pt``,
see :mod:`org_pyg.train.checkpoint`) are written every ``checkpoint_every``
epochs, after the last, and when training is interrupted: the first Ctrl-C
(SIGINT) stops at the end of the current optimiser step and saves the position
within the epoch, so ``--resume`` repeats nothing; a second Ctrl-C aborts at once
(the previous checkpoint stays valid).

Mixed precision (``amp: bf16 | fp16``). The forward pass and the loss run under
:func:`torch.autocast` on the training device; backward and the optimiser step run
outside it. Parameters, optimiser state and BatchNorm statistics stay float32.
``fp16`` (CUDA only) scales the loss with a :class:`torch.amp.GradScaler` whose state
goes into every checkpoint, so resumption stays exact; ``bf16`` needs no scaler.
Validation runs under the same autocast.

Logging goes to ``<output>/metrics.jsonl``, one JSON object per line, with an
``event`` of ``start``, ``step`` (every ``log_every`` steps), ``epoch``, ``val``,
``checkpoint``, ``interrupted`` or ``end``; to TensorBoard under ``<output>/tb``
with ``log.tensorboard: true``; and to a tqdm bar per epoch.
Only rank 0 logs and writes checkpoints.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import random
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional

import numpy as np
import torch
from torch.utils.data import DataLoader, DistributedSampler

from .._io import atomic_write
from ..eval.prediction import evaluate_predictions, predict
from ..pose.models import model_kind
from . import ddp
from .averaging import WeightAverage, recompute_batchnorm
from .builders import (build_criterion, build_dataset, build_model_from_config,
                       build_optimizer, build_train_dataset, collate_fn)
from .checkpoint import (LAST, RESUME_KEYS, CheckpointError, check_training_state,
                         find_checkpoint, load_checkpoint, load_resume_state, load_weights,
                         save_checkpoint)
from .runs import (architecture, check_resume, prepare_new_run, record_resume_changes,
                   remove_stray_temporaries)
from .._amp import AMP_DTYPES, autocast, resolve_amp
from .config import ConfigError, TrainConfig, config_to_dict, dump_config
from .loop import EpochLoop, StopFlag, TrainingAborted, TrainingInterrupted

__all__ = ["Trainer", "train", "rng_state", "set_rng_state", "seed_everything",
           "TrainingInterrupted", "TrainingAborted", "AMP_DTYPES", "autocast"]

StepHook = Callable[[int, int], None]


# --------------------------------------------------------------------------- RNG
def seed_everything(seed: int) -> None:
    """Seeds Python's, NumPy's and torch's global generators (all devices)."""
    random.seed(seed)
    np.random.seed(seed % 2 ** 32)
    torch.manual_seed(seed)


def rng_state() -> Dict[str, Any]:
    """The global generator states of this process (Python, NumPy, torch CPU and CUDA),
    as tensors and plain containers (a checkpoint holds nothing else)."""
    kind, key, pos, has_gauss, gauss = np.random.get_state()
    state = {"python": random.getstate(),
             "numpy": (kind, torch.from_numpy(key.astype(np.int64)), int(pos),
                       int(has_gauss), float(gauss)),
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: Dict[str, Any]) -> None:
    """Restores what :func:`rng_state` returned."""
    random.setstate(state["python"])
    kind, key, pos, has_gauss, gauss = state["numpy"]
    key = key.numpy() if isinstance(key, torch.Tensor) else np.asarray(key)
    np.random.set_state((kind, key.astype(np.uint32), pos, has_gauss, gauss))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def restore_rng_state(state, path) -> None:
    """:func:`set_rng_state` of a checkpoint's entry (``state``: the states, or a
    function giving them), or a :class:`CheckpointError` naming ``path`` and the key
    ``rng`` when they are not the generator states of a run."""
    try:
        set_rng_state(state() if callable(state) else state)
    except (IndexError, KeyError, TypeError, ValueError, RuntimeError) as e:
        raise CheckpointError(f"{path}: key 'rng' does not hold the generator states "
                              f"of a run ({type(e).__name__}: {e})") from None


# --------------------------------------------------------------------------- logging
class MetricsLog:
    """JSON-lines metrics, rank 0 only; also TensorBoard scalars under ``run_dir/tb``
    with ``tensorboard=True`` (the config's ``log.tensorboard``).

    Raises:
        ConfigError: ``tensorboard=True`` and ``torch.utils.tensorboard`` does not
            import (the tensorboard package is not installed), on every rank.
    """

    def __init__(self, run_dir: Path, enabled: bool, tensorboard: bool = False):
        self.enabled = enabled
        self.path = run_dir / "metrics.jsonl"
        self.tb = None
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except Exception as e:  # ImportError, or a tensorboard that fails to load
                raise ConfigError(f"log.tensorboard: true needs the tensorboard package, "
                                  f"which does not import here ({e}); `pip install "
                                  f"tensorboard`, or set log.tensorboard: false") from e
        if enabled:
            run_dir.mkdir(parents=True, exist_ok=True)
            if tensorboard:
                self.tb = SummaryWriter(str(run_dir / "tb"))

    def write(self, event: str, step: Optional[int] = None, **values) -> None:
        if not self.enabled:
            return
        rec = {"event": event, "time": round(time.time(), 3)}
        if step is not None:
            rec["step"] = step
        rec.update(values)
        with open(self.path, "a") as f:
            f.write(json.dumps(rec, default=_json_default) + "\n")
        if self.tb is not None and step is not None:
            for k, v in values.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool) and k != "epoch":
                    self.tb.add_scalar(f"{event}/{k}", v, step)

    def sync(self) -> None:
        """Makes every line written so far durable (``fsync``), so that a power cut
        after a checkpoint cannot cut the log short of it."""
        if self.enabled and self.path.exists():
            with open(self.path, "ab") as f:
                os.fsync(f.fileno())  # syncs the file's data, whichever handle wrote it
        if self.tb is not None:
            self.tb.flush()

    def close(self) -> None:
        if self.tb is not None:
            self.tb.close()


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, torch.Tensor):
        return x.item() if x.numel() == 1 else x.tolist()
    return str(x)


# --------------------------------------------------------------------------- trainer
class Trainer(EpochLoop):
    r"""Trains a model from a :class:`~org_pyg.train.config.TrainConfig`.

    Args:
        cfg: the configuration.
        resume (str or Path or bool, optional): continue from a checkpoint: ``True``
            for ``<output>/checkpoints/last.pt``, or a file / run folder.
        on_step (callable, optional): called as ``on_step(epoch, step_in_epoch)``
            after every optimiser step (``step_in_epoch`` counts from 1); raising
            :class:`KeyboardInterrupt` in it behaves like Ctrl-C.
        overwrite (bool): without ``resume``, an output folder that already holds a
            run (checkpoints, ``metrics.jsonl``) is an error
            (:class:`~org_pyg.train.runs.RunExistsError`) unless ``overwrite``, which
            deletes that run's checkpoints and log first.

    On resume, a changed architecture is an error; other changed settings are
    printed, logged with the ``resume`` event and written to
    ``config.resume-<step>.yaml`` (``config.yaml`` keeps the run's first settings).

    Attributes:
        model, criterion, optimizer, schedule, dist (:class:`~org_pyg.train.ddp.DistInfo`),
        epoch (epochs completed), global_step (optimiser steps taken),
        steps_per_epoch, last_step (the latest step's loss and its parts, floats).
    """

    def __init__(self, cfg: TrainConfig, resume=None, on_step: Optional[StepHook] = None,
                 overwrite: bool = False):
        self.on_step = on_step
        self.dist = ddp.init_distributed(cfg.device)
        self.device = self.dist.device
        # the run records the precision it trains in, never "auto"
        cfg = dataclasses.replace(cfg, amp=resolve_amp(cfg.amp, self.device))
        self.cfg = cfg
        self.run_dir = Path(cfg.output)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.resumed = bool(resume)
        self.changes: Dict[str, tuple] = {}  # settings a resume changes: key -> (old, new)
        if not resume:  # every process checks; rank 0 clears with overwrite
            prepare_new_run(self.run_dir, overwrite=overwrite and self.dist.is_main)
            ddp.barrier()
        if self.dist.is_main:  # what a kill inside a write of this run left behind
            remove_stray_temporaries(self.run_dir)
        self.log = MetricsLog(self.run_dir, self.dist.is_main, cfg.log.tensorboard)
        self.tuples = model_kind(cfg.model.name).takes_tuples
        if cfg.batch_size % self.dist.world_size:
            raise ConfigError(f"batch_size: {cfg.batch_size} is not divisible by the "
                              f"{self.dist.world_size} processes (it is the global batch)")
        self.batch_size = cfg.batch_size // self.dist.world_size

        seed_everything(cfg.seed)  # same initialisation on every process
        self.architecture = architecture(cfg, resolve=True)
        self.model = build_model_from_config(cfg).to(self.device)
        for setting, spec in (("model.graph_weights", cfg.model.graph_weights),
                              ("model.image_weights", cfg.model.image_weights)):
            if spec and not resume:
                self._start_from(setting, spec)
        if cfg.model.freeze_trunk:  # before the optimiser, which leaves frozen weights out
            from org_pyg.pose.models import freeze_trunk

            try:
                freeze = cfg.model.freeze_trunk
                freeze_trunk(self.model, "layer4" if freeze is True else freeze)
            except ValueError as e:
                raise ConfigError(f"model.freeze_trunk: {e}") from e
        self.criterion = build_criterion(cfg).to(self.device)
        if self.dist.distributed and cfg.sync_batchnorm:
            if self.device.type == "cpu":
                raise ConfigError("sync_batchnorm: torch's SyncBatchNorm runs on accelerators "
                                  "only; set sync_batchnorm: false for CPU processes")
            self.model = torch.nn.SyncBatchNorm.convert_sync_batchnorm(self.model)
        self.optimizer, self.schedule = build_optimizer(cfg, self.model, self.criterion)
        self.average = WeightAverage(self.model) if cfg.optim.average_from is not None \
            else None
        if cfg.amp == "fp16" and self.device.type != "cuda":
            raise ConfigError(f"amp: fp16 (with its GradScaler) runs on CUDA only, but the "
                              f"device is {self.device}; use amp: bf16 or amp: off")
        self.scaler = torch.amp.GradScaler(self.device.type, enabled=cfg.amp == "fp16")
        self.train_model = self.model
        if self.dist.distributed:
            from torch.nn.parallel import DistributedDataParallel as DDP

            ids = [self.device.index] if self.device.type == "cuda" else None
            unused = cfg.find_unused_parameters
            if unused is None:
                unused = model_kind(self.model).takes_graphs
            self.train_model = DDP(self.model, device_ids=ids, find_unused_parameters=unused)
            # The loss weights live outside the DDP module: their gradients are
            # averaged by hand after each backward (see _sync_criterion_grads).
        seed_everything(cfg.seed + 1000 * self.dist.rank)  # per-process augmentation

        self.train_set = build_train_dataset(cfg)
        self.val_set = build_dataset(cfg, cfg.dataset.val_split, train=False) \
            if cfg.val_every > 0 else None
        self.sampler = DistributedSampler(self.train_set, num_replicas=self.dist.world_size,
                                          rank=self.dist.rank, shuffle=True, seed=cfg.seed,
                                          drop_last=False)
        self.steps_per_epoch = self._steps_per_epoch()
        if self.steps_per_epoch == 0:
            raise ConfigError(
                f"batch_size: {cfg.batch_size} leaves no full batch in an epoch of "
                f"{len(self.train_set)} training {'tuples' if self.tuples else 'frames'} on "
                f"{self.dist.world_size} process(es); lower batch_size or set drop_last: false")
        self.epoch = 0
        self.step_in_epoch = 0
        self.global_step = 0
        self.last_val: Dict[str, float] = {}
        self.last_step: Dict[str, float] = {}  # loss and its parts at the latest step
        if resume:
            self._resume(None if resume is True else resume)

    def _start_from(self, setting: str, spec: str) -> None:
        """Starts the model from the trained run or checkpoint ``spec`` of the config
        key ``setting``: ``model.graph_weights`` its graph branch (and head, see
        :func:`~org_pyg.pose.models.start_from_graph_model`), ``model.image_weights``
        its ResNet trunk (:func:`~org_pyg.pose.models.start_from_image_model`)."""
        from org_pyg.pose.models import start_from_graph_model, start_from_image_model

        start = {"model.graph_weights": start_from_graph_model,
                 "model.image_weights": start_from_image_model}[setting]
        path = find_checkpoint(spec, Path(spec))
        try:
            state = check_training_state(load_checkpoint(path), path)
            start(self.model, state["model"], str(path))
        except (CheckpointError, ValueError) as e:
            raise ConfigError(f"{setting}: {e}") from e

    # ---------------------------------------------------------------- data
    def _steps_per_epoch(self) -> int:
        n = len(self.sampler)
        return n // self.batch_size if self.cfg.drop_last else math.ceil(n / self.batch_size)

    def _epoch_batches(self, epoch: int, skip: int) -> DataLoader:
        self.sampler.set_epoch(epoch)
        if hasattr(self.train_set, "set_epoch"):
            self.train_set.set_epoch(epoch)
        order = list(self.sampler)
        bs = self.batch_size
        batches = [order[i:i + bs] for i in range(0, len(order), bs)]
        if self.cfg.drop_last and batches and len(batches[-1]) < bs:
            batches.pop()
        gen = torch.Generator()
        gen.manual_seed(self.cfg.seed * 100_003 + epoch)
        return DataLoader(self.train_set, batch_sampler=batches[skip:],
                          num_workers=self.cfg.num_workers, collate_fn=collate_fn(self.cfg),
                          generator=gen, pin_memory=self.device.type == "cuda",
                          persistent_workers=False)

    # ---------------------------------------------------------------- state
    def state_dict(self, rng_states: List[Dict[str, Any]]) -> Dict[str, Any]:
        frames = self.train_set
        while hasattr(frames, "dataset"):  # tuples and subsets wrap the frame dataset
            frames = frames.dataset
        ps = getattr(frames, "pose_stats", None)
        px = getattr(frames, "pixel_stats", None)
        averaged = self.average is not None and self.average.count > 0
        return {
            # what evaluation and a warm start read: the average once it has begun
            "model": self.inference_model.state_dict(),
            **({"trained_model": self.model.state_dict(),
                "average_count": self.average.count} if averaged else {}),
            "criterion": self.criterion.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "schedule": self.schedule.state_dict(),
            "scaler": self.scaler.state_dict(),  # empty unless amp: fp16
            "epoch": self.epoch,
            "step_in_epoch": self.step_in_epoch,
            "global_step": self.global_step,
            "world_size": self.dist.world_size,
            "rng": rng_states,
            "config": config_to_dict(self.cfg),
            "model_name": self.cfg.model.name,
            "architecture": self.architecture,  # num_classes: auto as counted
            # the normalisation the model was trained with, which eval and predict use
            "pose_stats": None if ps is None else {"mean": ps.mean.tolist(),
                                                   "std": ps.std.tolist()},
            "pixel_stats": None if px is None else {"mean": px.mean.tolist(),
                                                    "std": px.std.tolist()},
            "image_size": self.cfg.dataset.image_size,
            "val": self.last_val,
        }

    def save(self, reason: str) -> Optional[Path]:
        """Writes ``last.pt`` (rank 0; every process contributes its RNG state)."""
        states = ddp.gather_objects(rng_state())
        path = None
        if self.dist.is_main:
            path = save_checkpoint(self.state_dict(states), self.ckpt_dir / LAST)
            self.log.write("checkpoint", self.global_step, epoch=self.epoch,
                           step_in_epoch=self.step_in_epoch, reason=reason, path=str(path))
            self.log.sync()
        ddp.barrier()
        return path

    def _resume(self, spec) -> None:
        path, state = load_resume_state(spec, self.run_dir, RESUME_KEYS)
        self.changes = check_resume(self.cfg, state, path)
        trained = "trained_model" if "trained_model" in state else "model"
        load_weights(self.model, state[trained], path, trained, self.cfg.model.name)
        if self.average is not None and trained == "trained_model":
            count = state.get("average_count")
            if isinstance(count, bool) or not isinstance(count, int) or count < 1:
                raise CheckpointError(f"{path}: key 'average_count' is {count!r}, expected "
                                      f"the number of epochs averaged (an int >= 1)")
            load_weights(self.average.module, state["model"], path, "model",
                         self.cfg.model.name)
            self.average.count = count
            self.average.stale = False  # saved with its statistics recomputed
        load_weights(self.criterion, state["criterion"], path, "criterion")
        load_weights(self.optimizer, state["optimizer"], path, "optimizer")
        load_weights(self.schedule, state["schedule"], path, "schedule")
        if state.get("scaler"):  # written by an amp: fp16 run
            if self.scaler.is_enabled():
                load_weights(self.scaler, state["scaler"], path, "scaler")
        self.epoch = state["epoch"]
        self.step_in_epoch = state["step_in_epoch"]
        self.global_step = state["global_step"]
        self.last_val = dict(state.get("val") or {})
        rngs = state["rng"]
        same = state.get("world_size") == self.dist.world_size and len(rngs) > self.dist.rank
        restore_rng_state(lambda: rngs[self.dist.rank] if same else rngs[0], path)
        if self.step_in_epoch >= self.steps_per_epoch:
            self.epoch, self.step_in_epoch = self.epoch + 1, 0
        self.log.write("resume", self.global_step, epoch=self.epoch,
                       step_in_epoch=self.step_in_epoch, path=str(path),
                       changed={k: list(v) for k, v in self.changes.items()})
        if self.dist.is_main:
            record_resume_changes(self.run_dir, self.changes, self.global_step,
                                  dump_config(self.cfg))

    # ---------------------------------------------------------------- steps
    def _loss(self, batch):
        images, graphs, poses = batch.to(self.device, non_blocking=True)
        with autocast(self.device, self.cfg.amp):
            pred = self.train_model(images, graphs)
            return self.criterion(pred, poses)

    def _sync_criterion_grads(self) -> None:
        if not self.dist.distributed:
            return
        import torch.distributed as dist

        for p in self.criterion.parameters():
            if p.grad is None:
                p.grad = torch.zeros_like(p)
            dist.all_reduce(p.grad, op=dist.ReduceOp.SUM)
            p.grad /= self.dist.world_size

    def _train_epoch(self, stop: StopFlag) -> Dict[str, float]:
        cfg, epoch = self.cfg, self.epoch
        self.schedule.set_epoch(epoch)
        self.train_model.train()
        self.criterion.train()
        loader = self._epoch_batches(epoch, self.step_in_epoch)
        bar = None
        if cfg.progress and self.dist.is_main:
            from tqdm import tqdm

            bar = tqdm(total=self.steps_per_epoch, initial=self.step_in_epoch,
                       desc=f"epoch {epoch + 1}/{cfg.epochs}", unit="step", dynamic_ncols=True,
                       leave=False)
        sums: Dict[str, float] = {}
        count = 0
        t0 = time.perf_counter()
        try:
            for batch in loader:
                loss, parts = self._loss(batch)  # under autocast when amp is on
                self.optimizer.zero_grad(set_to_none=True)
                self.scaler.scale(loss).backward()  # the identity unless amp: fp16
                self._sync_criterion_grads()
                if cfg.optim.grad_clip is not None:
                    self.scaler.unscale_(self.optimizer)
                    torch.nn.utils.clip_grad_norm_(
                        list(self.model.parameters()) + list(self.criterion.parameters()),
                        cfg.optim.grad_clip)
                self.scaler.step(self.optimizer)  # skipped on inf / nan gradients (fp16)
                self.scaler.update()
                self.step_in_epoch += 1
                self.global_step += 1
                values = {"loss": float(loss.detach())}
                values.update({k: float(v) for k, v in parts.items()})
                self.last_step = values
                for k, v in values.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{values['loss']:.4f}")
                if self.global_step % cfg.log_every == 0:
                    self.log.write("step", self.global_step, epoch=epoch + 1, **values)
                if self.on_step is not None:
                    self.on_step(epoch, self.step_in_epoch)
                if stop.requested:
                    raise KeyboardInterrupt
        finally:
            if bar is not None:
                bar.close()
        keys = sorted(sums)
        means = ddp.all_reduce_mean([sums[k] / max(count, 1) for k in keys], self.device)
        out = dict(zip(keys, means))
        out["seconds"] = time.perf_counter() - t0
        return out

    @property
    def inference_model(self) -> torch.nn.Module:
        """The model that is validated and saved for evaluation: the weight average
        (``optim.average_from``) once it has begun, its BatchNorm statistics
        recomputed for its weights, else the trained model."""
        if self.average is None or self.average.count == 0:
            return self.model
        if self.average.stale:
            self._recompute_average_batchnorm()
        return self.average.module

    def _recompute_average_batchnorm(self) -> None:
        """One pass over the last completed epoch's training batches (its order and
        augmentation), the generator states restored after it."""
        states = rng_state()
        try:
            loader = self._epoch_batches(max(self.epoch - 1, 0), 0)
            recompute_batchnorm(self.average.module, loader, self._forward_only)
        finally:
            set_rng_state(states)
        self.average.stale = False

    def _forward_only(self, model: torch.nn.Module, batch) -> None:
        images, graphs, _ = batch.to(self.device, non_blocking=True)
        with autocast(self.device, self.cfg.amp):
            model(images, graphs)

    def _end_epoch(self) -> None:
        start = self.cfg.optim.average_from
        if self.average is not None and self.epoch > start:
            self.average.update(self.model)

    def validate(self) -> Dict[str, float]:
        """Median / mean errors (metres, degrees) of :attr:`inference_model` on the
        validation split (rank 0 computes; the others wait)."""
        result: Dict[str, float] = {}
        if self.val_set is not None and self.dist.is_main:
            pred = predict(self.inference_model, self.val_set, self.device,
                           batch_size=self.cfg.eval.batch_size,
                           num_workers=self.cfg.num_workers, amp=self.cfg.amp)
            s = evaluate_predictions(pred).overall
            result = {k: getattr(s, k) for k in s.ERRORS}
        ddp.barrier()
        return result

    # ---------------------------------------------------------------- loop
    @property
    def is_main(self) -> bool:
        return self.dist.is_main

    def _epoch_extras(self) -> Dict[str, Any]:
        return {f"lr_{g.get('name', i)}": g["lr"]
                for i, g in enumerate(self.optimizer.param_groups)}

    def _progress_line(self, last: Dict[str, float], with_val: bool) -> str:
        msg = f"epoch {self.epoch}/{self.cfg.epochs}: loss {last.get('loss', 0):.4f}"
        if with_val:
            msg += (f", val median {self.last_val['median_translation']:.3f} m "
                    f"{self.last_val['median_rotation']:.2f}°")
        return msg

    def fit(self) -> Dict[str, Any]:
        """Trains until ``cfg.epochs`` epochs are complete.

        Returns:
            ``{"epochs", "steps", "train": last epoch's means, "val": last
            validation, "checkpoint": path}``, plus ``"finished_before": True`` when
            a resumed run had already trained all its epochs (nothing is done).

        Raises:
            TrainingInterrupted: on Ctrl-C, after the checkpoint is saved.
            TrainingAborted: on a second Ctrl-C, saving nothing.
        """
        cfg = self.cfg
        if self.resumed and self.epoch >= cfg.epochs:  # nothing left to do
            self.log.close()
            return {"epochs": self.epoch, "steps": self.global_step, "train": {},
                    "val": self.last_val, "checkpoint": self._last_checkpoint(),
                    "finished_before": True}
        if self.dist.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
            if not (self.resumed and (self.run_dir / "config.yaml").exists()):
                atomic_write(self.run_dir / "config.yaml", dump_config(cfg))
            self.log.write("start", self.global_step, epoch=self.epoch,
                           world_size=self.dist.world_size, device=str(self.device),
                           steps_per_epoch=self.steps_per_epoch,
                           train_items=len(self.train_set), batch_per_process=self.batch_size)
        try:
            last, ckpt = self._run_epochs()
            if ckpt is None and self.dist.is_main:
                ckpt = self._last_checkpoint()
            self.log.write("end", self.global_step, epoch=self.epoch)
            return {"epochs": self.epoch, "steps": self.global_step, "train": last,
                    "val": self.last_val, "checkpoint": ckpt}
        finally:
            self.log.close()


def train(cfg: TrainConfig, resume=None, on_step: Optional[StepHook] = None,
          overwrite: bool = False) -> Dict[str, Any]:
    """Builds a :class:`Trainer` and runs :meth:`Trainer.fit`."""
    return Trainer(cfg, resume=resume, on_step=on_step, overwrite=overwrite).fit()
