"""``detections_root``: a dataset reads its detection files from another tree that
mirrors its root (what ``org-pyg detect --out`` writes), for the synthetic scene
through ``dataset.kwargs.detections_root`` too."""
from pathlib import Path

import numpy as np
import pytest

from org_pyg.data import Detections, SevenScenes, load_npz, save_npz
from org_pyg.data.datasets.synthetic import SCENE, build_synthetic
from org_pyg.detect.fcos import output_path

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")


def test_detection_files_are_read_from_the_mirrored_tree(tmp_path):
    root = build_synthetic("tiny", 0, root=tmp_path / "scene")
    other = tmp_path / "detected"
    beside = SevenScenes(root, SCENE, "train", image_size=None)
    ds = SevenScenes(root, SCENE, "train", image_size=None, detections_root=other)
    first = Path(ds.image_paths[0])
    assert Path(ds.detection_paths[0]) == output_path(first, root, other)
    assert Path(ds.detection_paths[0]).is_relative_to(other)
    det = Detections(np.array([[0.5, 0.5, 0.2, 0.4]]), np.array([3]), np.array([0.9]),
                     ["table"], (80, 60))
    save_npz(ds.detection_paths[0], det)
    graph = ds[0].graph
    assert graph.num_nodes == 1 and int(graph.x[0, 4]) == 3
    assert beside[0].graph.num_nodes == len(load_npz(beside.detection_paths[0])) != 1
    assert ds[1].graph.num_nodes == 0  # no file there: an empty graph ("optional")
    with pytest.raises(FileNotFoundError, match="detected"):
        SevenScenes(root, SCENE, "train", detections="required", detections_root=other)[1]


def test_synthetic_config_passes_detections_root_to_the_dataset(tmp_path):
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    base = ["dataset.name=synthetic", f"dataset.root={tmp_path / 'scene'}",
            "dataset.scene=tiny", "dataset.image_size=32", "model.name=orgonly"]
    plain = build_dataset(load_config(None, base), "train")
    cfg = load_config(None, base + [f"dataset.kwargs.detections_root={tmp_path / 'det'}"])
    ds = build_dataset(cfg, "train")
    assert ds.root == plain.root  # the same build: the option is not a scene setting
    assert ds.detection_paths[0] == str(output_path(ds.image_paths[0], ds.root, tmp_path / "det"))
    assert plain.detection_paths[0] != ds.detection_paths[0]
