"""Class ids outside the vocabulary are reported with their file and frame when a
dataset is built: `num_classes: auto` counted from ids, an explicit
`num_classes`, and the scalar encoding with the class names of a synthetic build."""
import re

import numpy as np
import pytest

from org_pyg.data.detections import Detections, detection_path, load_npz, save_npz
from org_pyg.train import builders
from org_pyg.train.builders import (AUTO_MAX_CLASSES, build_dataset, build_model_from_config,
                                    check_class_ids, class_vocabulary, count_classes,
                                    org_config)
from org_pyg.train.config import ConfigError
from tests.train.helpers import make_scene, tiny_config

EMBEDDING = ["model.org.class_encoding=embedding"]


def _bad_file(root, split="test", frame=1, class_id=9999):
    """Rewrites the detection file of ``frame`` of ``split`` with one ``class_id``
    box; returns its path."""
    cfg = tiny_config(root, root / "run")
    ds = build_dataset(cfg, split)
    path = detection_path(ds.image_paths[frame])
    assert str(path) == ds.detection_paths[frame]
    det = load_npz(path)
    ids = det.class_ids.copy()
    ids[0] = class_id
    save_npz(path, Detections(det.boxes, ids, det.scores, ["odd"] + det.class_names[1:],
                              det.image_size))
    builders._ID_SCAN_CACHE.clear()
    builders._CLASS_COUNT_CACHE.clear()
    return path


@pytest.fixture
def scene(tmp_path):
    make_scene(tmp_path, frames=3, size=(48, 32))
    return tmp_path


def _message(cfg, split="test"):
    with pytest.raises(ConfigError) as e:
        build_dataset(cfg, split)
    return str(e.value)


def test_a_clean_scene_builds_with_every_encoding(scene):
    for extra in ([], EMBEDDING + ["model.org.num_classes=auto"],
                  ["model.org.class_encoding=onehot", "model.org.num_classes=5"],
                  ["model.org.num_classes=5"]):
        cfg = tiny_config(scene, scene / "run", overrides=extra)
        for split in ("train", "test"):
            check_class_ids(cfg, split)
            assert len(build_dataset(cfg, split)) == (6 if split == "train" else 3)


def test_auto_refuses_a_far_id_naming_file_and_frame(scene):
    path = _bad_file(scene)
    cfg = tiny_config(scene, scene / "run", overrides=EMBEDDING + ["model.org.num_classes=auto"])
    msg = _message(cfg, "train")  # the count covers every split, so any split reports it
    assert msg.startswith("model.org.num_classes: 'auto' would size the class table from "
                          "class id 9999 in ")
    assert f"{path} (frame 1 of 7scenes chess test, image " in msg
    assert f"ids below {AUTO_MAX_CLASSES} only" in msg
    with pytest.raises(ConfigError, match=re.escape(str(path))):
        org_config(cfg)  # the model is not built with a 10000-row table either
    with pytest.raises(ConfigError, match="class id 9999"):
        build_model_from_config(cfg)


def test_auto_counts_an_id_below_the_cap(scene):
    _bad_file(scene, class_id=40)
    cfg = tiny_config(scene, scene / "run", overrides=EMBEDDING + ["model.org.num_classes=auto"])
    assert count_classes(cfg)[0] == 41
    assert class_vocabulary(cfg)[0] == 41
    assert len(build_dataset(cfg, "test")) == 3


def test_an_explicit_num_classes_refuses_a_larger_id(scene):
    path = _bad_file(scene, split="train", frame=4, class_id=9999)
    for encoding in ("embedding", "onehot", "scalar"):
        cfg = tiny_config(scene, scene / "run", overrides=[
            f"model.org.class_encoding={encoding}", "model.org.num_classes=20"])
        msg = _message(cfg, "train")
        assert msg.startswith("model.org.num_classes: class id 9999 in ")
        assert f"{path} (frame 4 of 7scenes chess train, image " in msg
        assert "outside [0, 20)" in msg and "(model.org.num_classes: 20)" in msg
        assert len(build_dataset(cfg, "test")) == 3  # the test split's files are fine
    # an id just at the bound is out, one below it in
    _bad_file(scene, split="test", frame=0, class_id=20)
    cfg = tiny_config(scene, scene / "run", overrides=EMBEDDING + ["model.org.num_classes=20"])
    assert "class id 20 in " in _message(cfg, "test")
    cfg = tiny_config(scene, scene / "run", overrides=EMBEDDING + ["model.org.num_classes=21"])
    assert len(build_dataset(cfg, "test")) == 3


def test_a_dropped_class_is_not_reported(scene):
    _bad_file(scene, class_id=9999)  # its class is named "odd"
    base = EMBEDDING + ["model.org.num_classes=20"]
    cfg = tiny_config(scene, scene / "run", overrides=base)
    assert "class id 9999" in _message(cfg)
    cfg = tiny_config(scene, scene / "run", overrides=base + ["dataset.drop_classes=[odd]"])
    assert len(build_dataset(cfg, "test")) == 3


def test_scalar_without_a_vocabulary_is_not_bounded(scene):
    _bad_file(scene, class_id=9999)
    cfg = tiny_config(scene, scene / "run")
    assert class_vocabulary(cfg) is None
    graph = build_dataset(cfg, "test")[1].graph
    assert float(graph.x[:, 4].max()) == 9999.0


def test_scalar_with_the_class_names_of_a_synthetic_build(tmp_path):
    from org_pyg.data.datasets.synthetic import read_metadata

    cfg = tiny_config(tmp_path, tmp_path / "run", "orgonly",
                      overrides=["dataset.name=synthetic", "dataset.scene=tiny",
                                 f"dataset.root={tmp_path / 'syn'}"])
    n, source = class_vocabulary(cfg)
    root, _ = builders._root_scene(cfg.dataset)
    assert n == len(read_metadata(root)["class_names"]) and "synthetic.json" in source
    ds = build_dataset(cfg, "test")
    frame = len(ds) - 1
    path = detection_path(ds.image_paths[frame])
    det = load_npz(path)
    assert len(det)
    ids = det.class_ids.copy()
    ids[-1] = n
    save_npz(path, Detections(det.boxes, ids, det.scores, det.class_names, det.image_size))
    builders._ID_SCAN_CACHE.clear()
    with pytest.raises(ConfigError) as e:
        build_dataset(cfg, "test")
    msg = str(e.value)
    assert msg.startswith(f"dataset: class id {n} in {path} (frame {frame} of synthetic ")
    assert f"outside [0, {n})" in msg and "synthetic.json" in msg
