r"""Training an FCOS detector (``org-pyg train-detector``) with the run machinery of
the pose models: a protected run folder (:func:`~org_pyg.train.runs.prepare_new_run`),
atomic verified checkpoints (:func:`~org_pyg.train.checkpoint.save_checkpoint`,
read back by the weights-only loader), exact ``--resume`` (RNG states in every
checkpoint, the position within the epoch on Ctrl-C), ``amp: auto``, a progress
bar and ``metrics.jsonl``.

The run folder holds ``detector.pt`` (the weights with their class names and
architecture, :func:`org_pyg.detect.model.save_detector`; what ``org-pyg detect
--weights`` and ``FCOSDetector`` load), written with every checkpoint,
``checkpoints/last.pt`` (+ ``prev.pt``), ``config.yaml`` and ``metrics.jsonl``.
"""
from __future__ import annotations

import dataclasses
import math
import time
from pathlib import Path
from typing import Any, Dict, Optional

import torch
from torch.utils.data import DataLoader

from .._amp import autocast, resolve_amp
from .._device import resolve_device
from .._io import atomic_write
from ..data.image_transforms import PhotometricAugment
from ..detect.coco import evaluate_detector, read_coco
from ..detect.fcos import FCOSDetector
from ..detect.model import build_detector, save_detector
from ..detect.train import DetectionImages, collate, detection_loss
from .checkpoint import LAST, load_resume_state, load_weights, save_checkpoint
from .config import ConfigError, config_to_dict
from .detector_config import SHAPE_KEYS, DetectorConfig, architecture_of, dump_config
from .engine import MetricsLog, StepHook, restore_rng_state, rng_state, seed_everything
from .loop import EpochLoop, StopFlag
from .runs import (changed_settings, prepare_new_run, record_resume_changes,
                   remove_stray_temporaries)

__all__ = ["DetectorTrainer", "train_detector", "WEIGHTS_FILE"]

#: The weights file in the run folder.
WEIGHTS_FILE = "detector.pt"
#: What ``--resume`` reads from a detector checkpoint.
RESUME_KEYS = {"model": dict, "optimizer": dict, "schedule": dict, "epoch": int,
               "step_in_epoch": int, "global_step": int, "rng": dict, "class_names": list,
               "architecture": dict}
#: Threshold of the detections measured in validation (COCO AP counts low scores).
VAL_SCORE_THRESHOLD = 0.05


class DetectorTrainer(EpochLoop):
    r"""Trains an FCOS detector from a :class:`~org_pyg.train.detector_config.DetectorConfig`.

    Args:
        cfg: the configuration (``data.images`` and ``data.annotations`` set).
        resume: ``True`` for ``<output>/checkpoints/last.pt``, or a file / run folder.
        overwrite: start over in an output folder that holds a run (else refused).
        on_step: called as ``on_step(epoch, step_in_epoch)`` after every optimiser
            step (``step_in_epoch`` counts from 1), as for
            :class:`~org_pyg.train.engine.Trainer`; raising
            :class:`KeyboardInterrupt` in it behaves like Ctrl-C.

    Attributes:
        model, optimizer, schedule, epoch (completed), global_step,
        steps_per_epoch, class_names, architecture, last_val, last_step (the latest
        step's loss and its parts, floats).
    """

    def __init__(self, cfg: DetectorConfig, resume=None, overwrite: bool = False,
                 on_step: Optional[StepHook] = None):
        self.on_step = on_step
        self.last_step: Dict[str, float] = {}
        if not cfg.data.images or not cfg.data.annotations:
            raise ConfigError("data.images and data.annotations: the training boxes are "
                              "needed (--images DIR --annotations FILE.json)")
        self.device = resolve_device(cfg.device, what="device")
        cfg = dataclasses.replace(cfg, amp=resolve_amp(cfg.amp, self.device))
        if cfg.amp == "fp16" and self.device.type != "cuda":
            raise ConfigError(f"amp: fp16 runs on CUDA only, but the device is {self.device}")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.cfg = cfg
        self.run_dir = Path(cfg.output)
        self.ckpt_dir = self.run_dir / "checkpoints"
        self.resumed = bool(resume)
        if not resume:
            prepare_new_run(self.run_dir, overwrite=overwrite)
            (self.run_dir / WEIGHTS_FILE).unlink(missing_ok=True)
        remove_stray_temporaries(self.run_dir)
        self.coco = read_coco(cfg.data.annotations, cfg.data.images)
        if not any(len(im.labels) for im in self.coco.images):
            raise ConfigError(f"{self.coco.path}: annotations: no boxes to train on")
        self.val = None
        if cfg.data.val_annotations and cfg.val_every:
            self.val = read_coco(cfg.data.val_annotations, cfg.data.val_images or cfg.data.images)
        self.class_names = list(self.coco.class_names)
        self.architecture = architecture_of(cfg, len(self.class_names))
        self.log = MetricsLog(self.run_dir, True)

        seed_everything(cfg.seed)
        self.model = build_detector(self.architecture, cfg.model.backbone_weights
                                    if not resume else None).to(self.device)
        o = cfg.optim
        decay = [p for n, p in self.model.named_parameters() if p.ndim > 1]
        rest = [p for n, p in self.model.named_parameters() if p.ndim <= 1]
        self.optimizer = torch.optim.AdamW([{"params": decay, "weight_decay": o.weight_decay},
                                            {"params": rest, "weight_decay": 0.0}], lr=o.lr)
        a = cfg.augment
        augment = PhotometricAugment(a.color_jitter, a.hue, a.blur, a.noise, a.color_cast)
        self.train_set = DetectionImages(self.coco, None if augment.is_identity else augment,
                                         a.flip)
        self.steps_per_epoch = math.ceil(len(self.train_set) / cfg.batch_size)
        total = max(1, cfg.epochs * self.steps_per_epoch)
        warm = o.warmup_steps

        def factor(step: int) -> float:  # linear warm-up, then cosine to zero
            if step < warm:
                return (step + 1) / warm
            return 0.5 * (1 + math.cos(math.pi * min(1.0, (step - warm) / max(1, total - warm))))

        self.schedule = torch.optim.lr_scheduler.LambdaLR(self.optimizer, factor)
        seed_everything(cfg.seed + 1)  # augmentation draws
        self.epoch = self.step_in_epoch = self.global_step = 0
        self.last_val: Dict[str, Any] = {}
        if resume:
            self._resume(None if resume is True else resume)

    # ---------------------------------------------------------------- state
    def state_dict(self) -> Dict[str, Any]:
        return {"model": self.model.state_dict(), "optimizer": self.optimizer.state_dict(),
                "schedule": self.schedule.state_dict(), "epoch": self.epoch,
                "step_in_epoch": self.step_in_epoch, "global_step": self.global_step,
                "rng": rng_state(), "config": config_to_dict(self.cfg),
                "class_names": self.class_names, "architecture": self.architecture,
                "val": self.last_val}

    def save(self, reason: str) -> Path:
        """Writes ``checkpoints/last.pt`` and ``detector.pt``."""
        path = save_checkpoint(self.state_dict(), self.ckpt_dir / LAST)
        save_detector(self.run_dir / WEIGHTS_FILE, self.model, self.class_names,
                      self.architecture)
        self.log.write("checkpoint", self.global_step, epoch=self.epoch,
                       step_in_epoch=self.step_in_epoch, reason=reason, path=str(path))
        self.log.sync()
        return path

    def _resume(self, spec) -> None:
        path, state = load_resume_state(spec, self.run_dir, RESUME_KEYS)
        saved = state["architecture"]
        for key in SHAPE_KEYS + ("num_classes",):
            if saved.get(key) != self.architecture[key]:
                raise ConfigError(f"cannot resume {path}: checkpoint trained with "
                                  f"{'model.' if key != 'num_classes' else ''}{key} = "
                                  f"{saved.get(key)!r}; now {self.architecture[key]!r} (the "
                                  f"architecture of a run cannot change)")
        if state["class_names"] != self.class_names:
            raise ConfigError(f"cannot resume {path}: checkpoint trained on the classes "
                              f"{state['class_names']}, {self.coco.path} has "
                              f"{self.class_names}")
        load_weights(self.model, state["model"], path, "model", "the detector")
        load_weights(self.optimizer, state["optimizer"], path, "optimizer")
        load_weights(self.schedule, state["schedule"], path, "schedule")
        self.epoch, self.step_in_epoch = state["epoch"], state["step_in_epoch"]
        self.global_step = state["global_step"]
        self.last_val = dict(state.get("val") or {})
        restore_rng_state(state["rng"], path)
        if self.step_in_epoch >= self.steps_per_epoch:
            self.epoch, self.step_in_epoch = self.epoch + 1, 0
        self.changes = changed_settings(state.get("config"), config_to_dict(self.cfg))
        self.log.write("resume", self.global_step, epoch=self.epoch,
                       step_in_epoch=self.step_in_epoch, path=str(path),
                       changed={k: list(v) for k, v in self.changes.items()})
        record_resume_changes(self.run_dir, self.changes, self.global_step, dump_config(self.cfg))

    # ---------------------------------------------------------------- loop
    def _batches(self) -> DataLoader:
        gen = torch.Generator()
        gen.manual_seed(self.cfg.seed * 100_003 + self.epoch)
        order = torch.randperm(len(self.train_set), generator=gen).tolist()
        bs = self.cfg.batch_size
        batches = [order[i:i + bs] for i in range(0, len(order), bs)][self.step_in_epoch:]
        return DataLoader(self.train_set, batch_sampler=batches, collate_fn=collate,
                          num_workers=self.cfg.num_workers)

    def _train_epoch(self, stop: StopFlag) -> Dict[str, float]:
        cfg = self.cfg
        self.model.train()
        bar = None
        if cfg.progress:
            from tqdm import tqdm

            bar = tqdm(total=self.steps_per_epoch, initial=self.step_in_epoch, leave=False,
                       desc=f"epoch {self.epoch + 1}/{cfg.epochs}", unit="step",
                       dynamic_ncols=True)
        sums: Dict[str, float] = {}
        count = 0
        t0 = time.perf_counter()
        try:
            for images, targets in self._batches():
                with autocast(self.device, cfg.amp):
                    loss, parts = detection_loss(self.model, images, targets, self.device)
                self.optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if cfg.optim.grad_clip is not None:
                    torch.nn.utils.clip_grad_norm_(self.model.parameters(), cfg.optim.grad_clip)
                self.optimizer.step()
                self.schedule.step()
                self.step_in_epoch += 1
                self.global_step += 1
                values = {"loss": float(loss.detach()), **parts}
                self.last_step = values
                for k, v in values.items():
                    sums[k] = sums.get(k, 0.0) + v
                count += 1
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{values['loss']:.3f}")
                if self.global_step % cfg.log_every == 0:
                    self.log.write("step", self.global_step, epoch=self.epoch + 1,
                                   lr=self.optimizer.param_groups[0]["lr"], **values)
                if self.on_step is not None:
                    self.on_step(self.epoch, self.step_in_epoch)
                if stop.requested:
                    raise KeyboardInterrupt
        finally:
            if bar is not None:
                bar.close()
        out = {k: v / max(1, count) for k, v in sums.items()}
        out["seconds"] = time.perf_counter() - t0
        return out

    def validate(self) -> Dict[str, Any]:
        """COCO AP and AP50 on ``data.val_annotations``."""
        if self.val is None:
            return {}
        detector = FCOSDetector(model=self.model, class_names=self.class_names,
                                score_threshold=VAL_SCORE_THRESHOLD, device=self.device,
                                batch_size=self.cfg.batch_size)
        saved = self.model.score_thresh
        self.model.score_thresh = VAL_SCORE_THRESHOLD
        try:
            with autocast(self.device, self.cfg.amp):
                report = evaluate_detector(detector, self.val)
        finally:
            self.model.score_thresh = saved
        return {"AP": report["AP"], "AP50": report["AP50"]}

    def _progress_line(self, last: Dict[str, float], with_val: bool) -> str:
        msg = (f"epoch {self.epoch}/{self.cfg.epochs}: loss {last.get('loss', 0):.4f}"
               f" ({last['seconds']:.0f} s)")
        if with_val:
            msg += f", val AP {self.last_val['AP']:.3f} AP50 {self.last_val['AP50']:.3f}"
        return msg

    def fit(self) -> Dict[str, Any]:
        """Trains until ``cfg.epochs`` epochs are complete.

        Returns:
            ``{"epochs", "steps", "train", "val", "weights", "checkpoint", "seconds"}``
            (``"finished_before": True`` when a resumed run had nothing left).

        Raises:
            TrainingInterrupted: on Ctrl-C, after saving a checkpoint.
            TrainingAborted: on a second Ctrl-C, saving nothing.
        """
        cfg = self.cfg
        weights = self.run_dir / WEIGHTS_FILE
        if self.resumed and self.epoch >= cfg.epochs:
            self.log.close()
            return {"epochs": self.epoch, "steps": self.global_step, "train": {},
                    "val": self.last_val, "weights": weights, "finished_before": True,
                    "checkpoint": self.ckpt_dir / LAST, "seconds": 0.0}
        self.run_dir.mkdir(parents=True, exist_ok=True)
        if not (self.resumed and (self.run_dir / "config.yaml").exists()):
            atomic_write(self.run_dir / "config.yaml", dump_config(cfg))
        self.log.write("start", self.global_step, epoch=self.epoch, device=str(self.device),
                       amp=cfg.amp, steps_per_epoch=self.steps_per_epoch,
                       train_images=len(self.train_set), classes=self.class_names)
        t0 = time.perf_counter()
        try:
            last, ckpt = self._run_epochs()
            seconds = time.perf_counter() - t0
            self.log.write("end", self.global_step, epoch=self.epoch, seconds=seconds)
            return {"epochs": self.epoch, "steps": self.global_step, "train": last,
                    "val": self.last_val, "weights": weights, "checkpoint": ckpt,
                    "seconds": seconds}
        finally:
            self.log.close()


def train_detector(cfg: DetectorConfig, resume=None, overwrite: bool = False,
                   on_step: Optional[StepHook] = None) -> Dict[str, Any]:
    """Builds a :class:`DetectorTrainer` and runs :meth:`DetectorTrainer.fit`."""
    return DetectorTrainer(cfg, resume=resume, overwrite=overwrite, on_step=on_step).fit()
