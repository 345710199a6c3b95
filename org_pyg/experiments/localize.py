r"""Camera poses of new images, without ground truth (``org-pyg predict``).

A :class:`Localizer` is a trained checkpoint with everything needed to apply it to
images that no dataset describes: the network (built from the checkpoint's own
configuration and architecture), and the normalisation it was trained with (pose
and pixel statistics, image size), all read from the checkpoint, never from a
dataset's files. Images are prepared as the training images were: the short side
resized to the training ``image_size``, scaled to ``[0, 1]`` and normalised with
the training pixel statistics. Graph models also take each image's detections.

The output of :func:`write_poses`, one line per image::

    # camera-to-world poses predicted by <checkpoint> (...)
    # name tx ty tz qw qx qy qz
    seq-01/frame-000000.color.png 0.1234 -0.5 1.25 0.98 0.01 -0.2 0.03

``t`` is the camera centre in the world frame of the training poses, in their units
(metres for 7-Scenes, RIO10, RobotCar and the synthetic scene); ``q`` the unit
quaternion ``[w, x, y, z]`` (``w >= 0``) of the camera-to-world rotation.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Dict, Iterator, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch

from .._amp import autocast, resolve_amp
from .._device import resolve_device
from .._io import atomic_write
from ..data.datasets import collate
from ..data.datasets.common import read_rgb, resize_short_side
from ..data.detections import Detections, load_npz
from ..data.records import Frame
from ..data.stats import PixelStats, PoseStats
from ..geometry import qexp
from ..pose.models import frame_network, model_kind
from ..train.builders import build_model_from_config, graph_transform
from ..train.checkpoint import (CheckpointError, check_training_state, find_checkpoint,
                                load_checkpoint, load_weights)
from ..train.config import TrainConfig, config_from_dict
from ..train.runs import config_for_checkpoint
from .evaluate import stored_normalisation

__all__ = ["Localizer", "localize_folder", "write_poses", "pose_units", "POSE_COLUMNS"]

PathLike = Union[str, os.PathLike]
ImageLike = Union[PathLike, np.ndarray]
#: The columns of a poses file after the image name.
POSE_COLUMNS = "tx ty tz qw qx qy qz"


@dataclass
class Localizer:
    """A trained pose network and the normalisation it was trained with.

    Attributes:
        model: the per-frame network, in eval mode on :attr:`device`.
        config: the :class:`~org_pyg.train.config.TrainConfig` it was trained with.
        pose_stats: maps the network's translation back to the training poses' units.
        pixel_stats: the training images' normalisation (``None``: none).
        image_size: the training images' short side (``None``: as stored).
        device, amp: where and in which precision the network runs (``amp`` as trained).
        source: the checkpoint file, for messages.
    """

    model: torch.nn.Module
    config: TrainConfig
    pose_stats: PoseStats
    pixel_stats: Optional[PixelStats]
    image_size: Optional[int]
    device: torch.device
    amp: str = "off"
    source: str = ""

    @classmethod
    def from_checkpoint(cls, checkpoint: PathLike, device: Optional[str] = None,
                        amp: Optional[str] = None) -> "Localizer":
        """The network of ``checkpoint`` (a file, or a run folder: its
        ``checkpoints/last.pt``) with the normalisation stored in it.

        Args:
            device: ``auto``, ``cpu``, ``cuda`` ... (default: the training config's).
            amp: the forward pass's precision (default: as trained).

        Raises:
            CheckpointError: naming the file, for a file that is unreadable, runs
                code, or lacks what inference needs (its configuration, or its pixel
                statistics in a file written before they were stored).
        """
        path = find_checkpoint(checkpoint, Path(checkpoint))
        state = check_training_state(load_checkpoint(path), path)
        if not isinstance(state.get("config"), dict):
            raise CheckpointError(f"{path}: key 'config' is missing; a checkpoint written by "
                                  f"org-pyg train holds the configuration it was trained with")
        data = dict(state["config"])
        # the weights come from the checkpoint, not the training machine's backbone file
        model = dict(data.get("model") or {})
        model["kwargs"] = {k: v for k, v in (model.get("kwargs") or {}).items()
                           if k != "backbone_weights"}
        model["graph_weights"] = model["image_weights"] = None
        data["model"] = model
        cfg = config_for_checkpoint(config_from_dict(data, f"{path} (config)"), state, path)
        dev = resolve_device(device or cfg.device)
        net = build_model_from_config(cfg)
        load_weights(net, state["model"], path, "model", f"model {cfg.model.name!r}")
        stored = stored_normalisation(state, path)
        if model_kind(cfg.model.name).takes_images and "pixel_stats" not in stored:
            raise CheckpointError(f"{path}: key 'pixel_stats' is missing (the file was written "
                                  f"before checkpoints stored their pixel statistics); "
                                  f"evaluate it with org-pyg eval and its dataset instead")
        return cls(model=frame_network(net).to(dev).eval(), config=cfg,
                   pose_stats=stored.get("pose_stats", PoseStats.identity()),
                   pixel_stats=stored.get("pixel_stats"),
                   image_size=stored.get("image_size", cfg.dataset.image_size), device=dev,
                   amp=resolve_amp(amp or cfg.amp, dev), source=str(path))

    # ---------------------------------------------------------------- what it takes
    @property
    def takes_graphs(self) -> bool:
        """Whether the network reads detections."""
        return model_kind(self.config.model.name).takes_graphs

    @property
    def takes_images(self) -> bool:
        """Whether the network reads images."""
        return model_kind(self.config.model.name).takes_images

    def prepare_image(self, image: ImageLike) -> Tuple[torch.Tensor, Tuple[int, int]]:
        """An image as the network takes it: float32 ``[3, h, w]`` (short side
        :attr:`image_size`, normalised), and the input's ``(width, height)``.
        ``image`` is a file or an RGB ``uint8 [H, W, 3]`` array."""
        rgb = read_rgb(image, "image") if isinstance(image, (str, os.PathLike)) \
            else np.asarray(image)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"images must be RGB uint8 [H, W, 3]; got {rgb.dtype} "
                             f"{tuple(rgb.shape)}")
        size = (int(rgb.shape[1]), int(rgb.shape[0]))
        if not self.takes_images:
            return torch.zeros(3, 0, 0), size
        img = torch.from_numpy(np.ascontiguousarray(resize_short_side(rgb, self.image_size)))
        img = img.permute(2, 0, 1).float().div_(255.0)
        if self.pixel_stats is not None:
            img = (img - torch.as_tensor(self.pixel_stats.mean, dtype=img.dtype).view(3, 1, 1)) \
                / torch.as_tensor(self.pixel_stats.std, dtype=img.dtype).view(3, 1, 1)
        return img, size

    # ---------------------------------------------------------------- poses
    @torch.no_grad()
    def __call__(self, images: Sequence[ImageLike],
                 detections: Optional[Sequence[Detections]] = None
                 ) -> Tuple[np.ndarray, np.ndarray]:
        """Camera-to-world poses of ``images``, in one forward pass per run of
        same-sized images.

        Args:
            images: ``N`` image files or RGB ``uint8 [H, W, 3]`` arrays.
            detections: ``N`` :class:`~org_pyg.data.Detections`, one per image
                (required by graph models; ignored otherwise).

        Returns:
            ``(t, q)``: camera centres ``[N, 3]`` float64 in the training poses' units
            and quaternions ``[N, 4]`` ``[w, x, y, z]``, ``w >= 0``.
        """
        if self.takes_graphs and (detections is None or len(detections) != len(images)):
            raise ValueError(f"{self.config.model.name} takes one Detections per image: got "
                             f"{0 if detections is None else len(detections)} for "
                             f"{len(images)} images")
        transform = graph_transform(self.config, train=False)
        frames = []
        for i, image in enumerate(images):
            img, size = self.prepare_image(image)
            det = detections[i] if self.takes_graphs else Detections.empty(size)
            graph = det.to_data()
            frames.append(Frame(img, graph if transform is None else transform(graph),
                                torch.zeros(6)))
        outs = [self._forward(run) for run in _same_shape_runs(frames)]
        pred = torch.cat(outs).double().numpy() if outs else np.zeros((0, 6))
        t = np.asarray(self.pose_stats.denormalize(pred[:, :3]), dtype=np.float64)
        q = np.asarray(qexp(pred[:, 3:]), dtype=np.float64) if len(pred) else np.zeros((0, 4))
        return t, q

    def _forward(self, frames: List[Frame]) -> torch.Tensor:
        images, graphs, _ = collate(frames).to(self.device)
        with autocast(self.device, self.amp):
            return self.model(images, graphs).float().cpu()

    def __repr__(self) -> str:
        return (f"Localizer({self.config.model.name}, checkpoint={self.source!r}, "
                f"image_size={self.image_size}, device={self.device}, amp={self.amp!r})")


def _same_shape_runs(frames: List[Frame]) -> Iterator[List[Frame]]:
    """Consecutive frames of one image shape (a batch is one tensor)."""
    run: List[Frame] = []
    for f in frames:
        if run and f.image.shape != run[0].image.shape:
            yield run
            run = []
        run.append(f)
    if run:
        yield run


def localize_folder(localizer: Localizer, images: PathLike,
                    detections: Optional[PathLike] = None,
                    detector: Optional[Callable[[Sequence[torch.Tensor]], List[Detections]]] = None,
                    allow_missing_detections: bool = False, batch_size: int = 16,
                    pattern: Optional[str] = None, progress: bool = True
                    ) -> Tuple[List[str], np.ndarray, np.ndarray]:
    """Poses of every image under the folder ``images`` (recursively, sorted).

    Args:
        localizer: the trained network.
        images: a folder of PNG / JPEG images (subfolders allowed; no pose files).
        detections: for graph models, the root of the ``.npz`` files written by
            ``org-pyg detect --out`` (``seq/frame.png`` → ``seq.npz/frame.npz`` under
            it; default: ``images`` itself, where ``detect`` writes by default).
        detector: instead, a detector run on each image (e.g. an
            :class:`~org_pyg.detect.FCOSDetector`).
        allow_missing_detections: an image without a detection file gets an empty
            graph instead of an error.
        batch_size: images per forward pass.
        pattern: glob of the image files (default: every common image suffix).

    Returns:
        ``(names, t, q)``: each image's path relative to ``images`` (POSIX form) and
        its pose (see :meth:`Localizer.__call__`).

    Raises:
        FileNotFoundError: naming the image and the file looked for, when a graph
            model's detection file is missing (unless ``allow_missing_detections``).
    """
    from ..detect.fcos import find_images, output_path, read_image

    root = Path(images)
    paths = find_images(root, pattern)
    if not paths:
        raise FileNotFoundError(f"{root}: no images found"
                                + (f" matching {pattern!r}" if pattern else ""))
    det_root = Path(detections) if detections is not None else root
    names = [p.relative_to(root).as_posix() for p in paths]
    ts, qs = [], []
    from tqdm.auto import tqdm

    with tqdm(total=len(paths), desc="predict", unit="img", disable=not progress) as bar:
        for start in range(0, len(paths), max(1, int(batch_size))):
            chunk = paths[start:start + batch_size]
            dets = None
            if localizer.takes_graphs:
                if detector is not None:
                    dets = detector([read_image(p) for p in chunk])
                else:
                    dets = [_detections_of(p, output_path(p, root, det_root),
                                           allow_missing_detections) for p in chunk]
            t, q = localizer(chunk, dets)
            ts.append(t)
            qs.append(q)
            bar.update(len(chunk))
    return names, np.concatenate(ts), np.concatenate(qs)


def _detections_of(image: Path, path: Path, allow_missing: bool) -> Detections:
    if path.is_file():
        from ..data.datasets.common import read_image_size

        return load_npz(path, image_size=read_image_size(image, "image"))
    if allow_missing:
        return Detections.empty()
    raise FileNotFoundError(f"{image}: no detection file {path} (give --detections DIR or "
                            f"--detector WEIGHTS, pass --allow-missing-detections for an "
                            f"empty graph, or write the files with org-pyg detect)")


def write_poses(path: PathLike, names: Sequence[str], t: np.ndarray, q: np.ndarray,
                source: str = "", units: str = "the training poses' units") -> Path:
    """Writes one line ``name tx ty tz qw qx qy qz`` per image (see the module doc),
    atomically, after a header comment naming the convention."""
    lines = [f"# camera-to-world poses predicted by {source or 'a trained model'}: t = camera "
             f"centre in the world frame ({units}), q = unit quaternion [w, x, y, z] (w >= 0) "
             f"of the camera-to-world rotation",
             f"# name {POSE_COLUMNS}"]
    for name, ti, qi in zip(names, np.asarray(t), np.asarray(q)):
        if any(ch.isspace() for ch in name):
            raise ValueError(f"{name!r}: an image name with whitespace cannot be written "
                             f"as the first column of a poses file")
        lines.append(name + " " + " ".join(f"{v:.9g}" for v in (*ti, *qi)))
    path = Path(path)
    atomic_write(path, "\n".join(lines) + "\n")
    return path


#: Units of the training poses per dataset, for the header.
UNITS: Dict[str, str] = {"7scenes": "metres", "rio10": "metres", "robotcar": "metres",
                         "synthetic": "metres"}


def pose_units(dataset_cfg) -> str:
    """Units of the training poses of a configuration's dataset (``cfg.dataset``):
    :data:`UNITS`; a COLMAP scene's are ``"metres"`` with a scale
    (``dataset.kwargs.scale`` or its ``scale.txt``), else ``"model units"``."""
    if dataset_cfg.name == "colmap":
        from ..data.datasets.colmap import units_of

        return units_of(dataset_cfg.root, dataset_cfg.scene, dataset_cfg.kwargs.get("scale"))
    return UNITS.get(dataset_cfg.name, "the training poses' units")
