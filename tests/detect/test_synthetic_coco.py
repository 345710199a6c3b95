"""The synthetic scene's boxes in COCO format: every split has its file, and its
boxes are the renderer's exact visible boxes of the static objects."""
import json

import numpy as np
import pytest

from org_pyg.data.datasets.synthetic import (STATIC_CLASSES, SyntheticWorld, build_synthetic,
                                             coco_path, preset_config, write_coco)
from org_pyg.detect.coco import read_coco


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return build_synthetic("tiny", 0, root=tmp_path_factory.mktemp("synth") / "tiny")


def test_every_split_has_a_coco_file_of_its_frames(tiny):
    world = SyntheticWorld(preset_config("tiny"), 0)
    for split in ("train", "in_distribution", "shifted", "test"):
        coco = read_coco(coco_path(tiny, split), tiny / "synthetic")  # every image exists
        assert coco.class_names == list(STATIC_CLASSES)
        assert len(coco) == len(world.split_sequences(split)) * world.config.frames
    assert json.loads(coco_path(tiny, "test").read_text()) == \
        json.loads(coco_path(tiny, "shifted").read_text())


def test_boxes_equal_the_renderers_visible_boxes(tiny):
    world = SyntheticWorld(preset_config("tiny"), 0)
    coco = read_coco(coco_path(tiny, "train"), tiny / "synthetic")
    W, H = world.config.width, world.config.height
    checked = 0
    for im in coco.images:
        seq, frame = im.path.parent.name, int(im.path.name.split("-")[1].split(".")[0])
        det = world.detections(seq, frame, noise=False)  # every visible object, exact
        static = det.class_ids < len(STATIC_CLASSES)
        want = det.boxes[static] * np.array([W, H, W, H], np.float32)
        got = im.boxes
        got_cxcywh = np.stack([(got[:, 0] + got[:, 2]) / 2, (got[:, 1] + got[:, 3]) / 2,
                               got[:, 2] - got[:, 0], got[:, 3] - got[:, 1]], axis=1)
        np.testing.assert_allclose(got_cxcywh, want, atol=1e-3)
        assert im.labels.tolist() == det.class_ids[static].tolist()
        # pixel edges are integers
        np.testing.assert_array_equal(got, np.round(got))
        checked += len(got)
    assert checked > 20


def test_rewriting_from_the_build_gives_the_same_files(tiny, tmp_path):
    before = {s: p.read_text() for s, p in write_coco(tiny).items()}
    for p in write_coco(tiny, overwrite=True).values():  # rasterised again from the metadata
        assert p.read_text() == before[p.name.split(".")[0]]
