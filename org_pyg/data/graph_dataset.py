r"""The detection graphs of a relocalization dataset as a PyG ``InMemoryDataset``.

A graph model (ORG, or any PyG model on the kNN graph of the boxes) can then be
trained and compared on detection sets alone, without reading an image: the whole
split is one collated tensor file, loaded in milliseconds.

Folder layout (PyG's conventions)::

    <root>/raw/source.json                       what the graphs come from, and its
                                                 fingerprint
    <root>/processed/graphs-<fingerprint>.pt     the collated graphs
    <root>/processed/meta-<fingerprint>.json     pose statistics, source, counts

The fingerprint hashes the source's description (class, root, scene, split,
detection mode), its normalised targets and pose statistics, and the path, size
and modification time of every detection file; the processed file is named after
it, so a changed source (new detections, other poses or statistics) is processed
anew and an unchanged one is loaded as it is.
"""
from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor
from .. import _pyg  # noqa: F401  (quiets torch_geometric's import first)
from torch_geometric.data import Data, InMemoryDataset

from .._io import atomic_write
from ..geometry import qexp
from .datasets.common import RelocDataset
from .detections import AUTHORS_FRAME, load_npz
from .stats import PoseStats

PathLike = Union[str, os.PathLike]

#: Version of the processed format (part of the fingerprint).
GRAPH_FORMAT_VERSION = 2


def source_classes() -> Dict[str, type]:
    """Dataset classes a source may be named by: ``7scenes``, ``rio10``,
    ``robotcar``, ``synthetic``."""
    from .datasets import RIO10, RobotCar, SevenScenes, SyntheticScene

    return {"7scenes": SevenScenes, "rio10": RIO10, "robotcar": RobotCar,
            "synthetic": SyntheticScene}


def _describe(source: RelocDataset) -> Dict[str, Any]:
    return {"class": type(source).__name__, "root": str(Path(source.root).resolve()),
            "scene": source.scene, "split": source.split, "detections": source.detections,
            "frames": len(source)}


def source_fingerprint(source: RelocDataset) -> str:
    """Hex digest identifying the detection graphs and targets of ``source``."""
    h = hashlib.sha1()
    h.update(json.dumps({"format": GRAPH_FORMAT_VERSION, **_describe(source)},
                        sort_keys=True).encode())
    h.update(np.ascontiguousarray(source.targets, np.float32).tobytes())
    h.update(np.concatenate([source.pose_stats.mean, source.pose_stats.std]).tobytes())
    for image, det in zip(source.image_paths, source.detection_paths):
        try:
            st = os.stat(det)
            stamp = f"{st.st_size}:{st.st_mtime_ns}"
        except FileNotFoundError:
            stamp = "missing"
        h.update(f"{image}\0{det}\0{stamp}\n".encode())
    return h.hexdigest()[:16]


def _jsonable(value: Any) -> Any:
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, os.PathLike):
        return str(value)
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    raise TypeError(f"DetectionPoseDataset: source argument {value!r} cannot be recorded in "
                    f"source.json (use str, numbers, lists or dicts)")


class DetectionPoseDataset(InMemoryDataset):
    r"""Detection graphs with their pose targets, one graph per frame of a
    relocalization dataset (:class:`~org_pyg.data.SevenScenes`,
    :class:`~org_pyg.data.RIO10`, :class:`~org_pyg.data.RobotCar`,
    :class:`~org_pyg.data.SyntheticScene`, or any
    :class:`~org_pyg.data.datasets.common.RelocDataset`).

    Each item is a :class:`~torch_geometric.data.Data` with

    * ``x``: float32 ``[n, 5]`` = ``cx, cy, w, h, class_id`` (boxes normalised by
      the image size; see :meth:`~org_pyg.data.Detections.to_data`);
    * ``score``: float32 ``[n]``; ``class_names``: ``n`` str;
    * ``image_size``: ``(width, height)`` tuple of the image the boxes describe
      (as every detection graph of the package; a batch holds one per graph);
    * ``y``: float32 ``[1, 6]`` = the source's target ``((t - mean) / std, qlog q)``
      (camera-to-world, metres before normalisation; MapNet log quaternion of
      ``[w, x, y, z]``), the same as the source's item pose;
    * ``sequence`` (str), ``frame`` (int, index of the frame in the source) and
      ``frame_id`` (its number in the sequence where the source has one, else
      ``frame``).

    Graphs are stored without the source's ``transform``; pass transforms here.

    Args:
        root (str or Path): folder of ``raw/`` and ``processed/``.
        source: a dataset instance; or a name (``"7scenes"``, ``"rio10"``,
            ``"robotcar"``, ``"synthetic"``) with ``source_kwargs``, recorded so
            that the source can be reopened; or ``None`` to load what ``root``
            holds (as last processed; no check against the source).
        source_kwargs (dict): arguments of the named dataset class, e.g.
            ``{"root": ..., "scene": "chess", "split": "test"}``.
        transform, pre_transform, pre_filter, force_reload, log: as in
            :class:`~torch_geometric.data.InMemoryDataset`.

    Attributes:
        fingerprint (str): see the module docstring.
        pose_stats (PoseStats): the source's translation statistics, to map
            predictions back to metres.
        meta (dict): the ``meta-*.json`` contents.
    """

    def __init__(self, root: PathLike, source: Union[RelocDataset, str, None] = None,
                 source_kwargs: Optional[Dict[str, Any]] = None, *,
                 transform: Optional[Callable[[Data], Data]] = None,
                 pre_transform: Optional[Callable[[Data], Data]] = None,
                 pre_filter: Optional[Callable[[Data], bool]] = None,
                 force_reload: bool = False, log: bool = False):
        root = Path(root)
        self._source: Optional[RelocDataset] = None
        record: Dict[str, Any]
        if source is None:
            path = root / "raw" / "source.json"
            if not path.is_file():
                raise FileNotFoundError(f"{path}: no source recorded (expected a folder made "
                                        f"by DetectionPoseDataset(root, source=...); pass "
                                        f"source= to build it)")
            record = json.loads(path.read_text())
            if "fingerprint" not in record:
                raise ValueError(f"{path}: field 'fingerprint' missing")
        else:
            if isinstance(source, str):
                classes = source_classes()
                if source not in classes:
                    raise ValueError(f"DetectionPoseDataset: unknown source {source!r}; "
                                     f"expected a dataset or one of {sorted(classes)}")
                kwargs = dict(source_kwargs or {})
                named = {"name": source, "kwargs": _jsonable(kwargs)}
                source = classes[source](**kwargs)
            elif isinstance(source, RelocDataset):
                if source_kwargs:
                    raise ValueError("DetectionPoseDataset: source_kwargs go with a source "
                                     "name, not a dataset instance")
                named = {}
            else:
                raise TypeError(f"DetectionPoseDataset: source must be a RelocDataset, a "
                                f"dataset name or None; got {type(source).__name__}")
            self._source = source
            record = {"source": _describe(source), **named,
                      "fingerprint": source_fingerprint(source)}
            path = root / "raw" / "source.json"
            text = json.dumps(record, indent=1, sort_keys=True)
            if not path.is_file() or path.read_text() != text:
                atomic_write(path, text)  # creates raw/
        self.fingerprint: str = record["fingerprint"]
        self.record = record
        super().__init__(str(root), transform, pre_transform, pre_filter, log=log,
                         force_reload=force_reload)
        meta_path = Path(self.processed_paths[1])
        if not Path(self.processed_paths[0]).is_file() or not meta_path.is_file():
            raise FileNotFoundError(f"{self.processed_paths[0]}: processed graphs missing "
                                    f"(rebuild with the source: DetectionPoseDataset(root, "
                                    f"source=...))")
        self.load(self.processed_paths[0])
        self.meta: Dict[str, Any] = json.loads(meta_path.read_text())
        ps = self.meta["pose_stats"]
        self.pose_stats = PoseStats(ps["mean"], ps["std"])

    # ------------------------------------------------------------ PyG conventions
    @property
    def raw_file_names(self):
        return ["source.json"]

    @property
    def processed_file_names(self):
        return [f"graphs-{self.fingerprint}.pt", f"meta-{self.fingerprint}.json"]

    def download(self):
        raise FileNotFoundError(f"{self.raw_dir}/source.json missing: build the dataset with "
                                f"DetectionPoseDataset(root, source=...)")

    def _graph(self, source: RelocDataset, index: int) -> Data:
        path = Path(source.detection_paths[index])
        if source.detections != "none" and path.is_file():
            det = load_npz(path)
        else:  # honours detections="required" (raises) / "optional" / "none"
            det = source.detections_of(index, AUTHORS_FRAME)
        data = det.to_data()  # image_size: the (width, height) tuple of every graph
        data.y = torch.from_numpy(np.asarray(source.targets[index], np.float32).copy())[None]
        data.sequence = source.sequences[index]
        data.frame = index
        frame_ids = getattr(source, "frame_ids", None)
        data.frame_id = int(frame_ids[index]) if frame_ids is not None else index
        return data

    def process(self):
        source = self._source
        if source is None:
            raise FileNotFoundError(f"{self.processed_paths[0]}: processed graphs missing and "
                                    f"no source given (pass source=...)")
        graphs = []
        for i in range(len(source)):
            data = self._graph(source, i)
            if self.pre_filter is not None and not self.pre_filter(data):
                continue
            if self.pre_transform is not None:
                data = self.pre_transform(data)
            graphs.append(data)
        if not graphs:
            raise ValueError(f"DetectionPoseDataset: no graphs from {source!r} (empty source, "
                             f"or pre_filter removed all)")
        for old in Path(self.processed_dir).glob("graphs-*.pt"):
            old.unlink()
        for old in Path(self.processed_dir).glob("meta-*.json"):
            old.unlink()
        meta = {"format_version": GRAPH_FORMAT_VERSION, "fingerprint": self.fingerprint,
                "source": _describe(source), "graphs": len(graphs),
                "pose_stats": {"mean": source.pose_stats.mean.tolist(),
                               "std": source.pose_stats.std.tolist()},
                "class_names": getattr(source, "class_names", None)}
        self.save(graphs, self.processed_paths[0])
        atomic_write(self.processed_paths[1], json.dumps(meta, indent=1))

    # ------------------------------------------------------------ poses
    def to_poses(self, y: Tensor) -> Tuple[Tensor, Tensor]:
        """Normalised ``[B, 6]`` targets or predictions → camera centres ``[B, 3]``
        in metres (de-normalised by :attr:`pose_stats`) and unit quaternions
        ``[B, 4]`` ``[w, x, y, z]`` (camera-to-world)."""
        y = torch.as_tensor(y, dtype=torch.float64)
        return self.pose_stats.denormalize(y[..., :3]), qexp(y[..., 3:])

    def __repr__(self) -> str:
        src = self.record.get("source", {})
        return (f"{type(self).__name__}({len(self)}, source={src.get('class')}"
                f"({src.get('scene')!r}, {src.get('split')!r}), fingerprint="
                f"{self.fingerprint!r})")


__all__ = ["DetectionPoseDataset", "source_fingerprint", "source_classes",
           "GRAPH_FORMAT_VERSION"]
