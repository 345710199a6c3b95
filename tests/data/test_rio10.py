import warnings

import numpy as np
import pytest

from org_pyg.data import RIO10, Detections, collate, save_npz
from org_pyg.data.datasets.rio10 import (PoseWarning, boxes_from_instances,
                                         read_instance_labels, read_intrinsics, scene_name)
from org_pyg.data.stats import compute_pose_stats
from org_pyg.geometry import matrix_to_pose6

from .fixtures import make_rio10


@pytest.fixture
def rio(tmp_path):
    info = make_rio10(tmp_path, scene=1, frames=5, inf_frames={1: (2,), 2: (0, 4)})
    return tmp_path, info


def _ds(root, split="train", **kw):
    kw.setdefault("pixel_stats", None)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", PoseWarning)
        return RIO10(root, "seq01", split, **kw)


def test_frames_poses_and_inf_skipping(rio):
    root, info = rio
    with pytest.warns(PoseWarning, match=r"seq01_01: skipped 1 frame\(s\) whose pose holds "
                                         r"INF/NaN: frame-000002"):
        ds = RIO10(root, "seq01", "train", pixel_stats=None)
    rows = info["frames"]["train"]
    assert len(ds) == 4
    assert ds.frame_ids == [0, 1, 3, 4]
    assert ds.image_paths == [r[2] for r in rows]
    assert ds.sequences == ["seq01_01"] * 4
    assert ds.skipped_frames == [("seq01_01", 2)]
    np.testing.assert_allclose(ds.poses, np.stack([r[3] for r in rows]), atol=1e-8)
    assert np.all(np.isfinite(ds.targets))
    assert ds.depth_paths[0].endswith("seq01_01/frame-000000.rendered.depth.png")
    with pytest.warns(PoseWarning, match=r"seq01_02: skipped 2 frame\(s\).*frame-000000, "
                                         r"frame-000004"):
        val = RIO10(root, 1, "val", pixel_stats=None)
    assert val.frame_ids == [1, 2, 3]
    assert val.sequences == ["seq01_02"] * 3


def test_train_val_separation_and_scene_names(rio):
    root, _ = rio
    train, val = _ds(root, "train"), _ds(root, "val")
    assert not set(train.image_paths) & set(val.image_paths)
    assert all("/seq01_01/" in p for p in train.image_paths)
    assert all("/seq01_02/" in p for p in val.image_paths)
    assert [scene_name(s) for s in (1, "1", "01", "seq01", "SEQ10")] == \
        ["seq01"] * 4 + ["seq10"]
    with pytest.raises(ValueError, match="unknown split 'test'"):
        RIO10(root, 1, "test")


def test_pose_targets_use_training_stats(rio):
    root, info = rio
    train_poses = np.stack([r[3] for r in info["frames"]["train"]])
    expected = compute_pose_stats(train_poses)
    np.testing.assert_allclose(train_poses[:, :3, 3].mean(0), expected.mean)
    val = _ds(root, "val")  # no pose_stats.txt: computed from seq01_01, not from val itself
    np.testing.assert_allclose(val.pose_stats.mean, expected.mean)
    np.testing.assert_allclose(val.pose_stats.std, train_poses[:, :3, 3].std(0))
    p6 = matrix_to_pose6(val.poses)
    np.testing.assert_allclose(val.targets[:, :3], (p6[:, :3] - expected.mean) / expected.std,
                               atol=1e-5)
    np.testing.assert_allclose(val.targets[:, 3:], p6[:, 3:], atol=1e-6)
    img, graph, pose = val[0]
    assert img.shape == (3, 455, 256)  # 18x32 portrait → width 256, height int(256*32/18)


def test_intrinsics(rio):
    root, info = rio
    ds = _ds(root, "val")
    fx, fy, cx, cy = info["intrinsics"]["seq01_02"]
    np.testing.assert_allclose(ds.intrinsics(0), [[fx, 0, cx], [0, fy, cy], [0, 0, 1]])
    assert read_intrinsics(root / "intrinsics.txt")["seq01_01"] == info["intrinsics"]["seq01_01"]
    # tolerant: comma separated, comments, blank lines
    p = root / "k.txt"
    p.write_text("# seq fx fy cx cy\n\nseq01_02, 1, 2, 3, 4\n")
    np.testing.assert_allclose(_ds(root, "val", intrinsics=p).intrinsics(1),
                               [[1, 0, 3], [0, 2, 4], [0, 0, 1]])
    p.write_text("seq01_01 1 2 3\n")
    with pytest.raises(ValueError, match=r"k\.txt, line 1: expected 'seqXX_YY fx fy cx cy'"):
        read_intrinsics(p)
    with pytest.raises(FileNotFoundError, match=r"intrinsics file not found: .*nope\.txt"):
        RIO10(root, 1, "train", intrinsics=root / "nope.txt")
    (root / "intrinsics.txt").write_text("seq01_01 1 2 3 4\n")
    with pytest.raises(KeyError, match=r"no line for sequence 'seq01_02'"):
        _ds(root, "val").intrinsics(0)
    (root / "intrinsics.txt").unlink()
    ds = _ds(root, "val")  # the default file is only needed when intrinsics are asked for
    with pytest.raises(FileNotFoundError, match=r"intrinsics file not found: .*intrinsics\.txt"):
        ds.intrinsics(0)


def test_instance_labels_reader_is_tolerant(tmp_path):
    p = tmp_path / "instances.txt"
    p.write_text("id label\n1 chair\n2\tKitchen Cabinet\t7\n\n# comment\n3, window frame, 12\n"
                 "4 kitchen cabinet\n")
    assert read_instance_labels(p) == {1: "chair", 2: "kitchen cabinet", 3: "window frame",
                                       4: "kitchen cabinet"}
    p.write_text("1 chair\nx table\n")
    with pytest.raises(ValueError, match=r"instances\.txt, line 2: expected '<instance id> "
                                         r"<label>'"):
        read_instance_labels(p)
    p.write_text("1 chair\n5\n")
    with pytest.raises(ValueError, match=r"line 2: instance 5 has no label"):
        read_instance_labels(p)
    with pytest.raises(FileNotFoundError, match="instance labels not found"):
        read_instance_labels(tmp_path / "none.txt")


def test_boxes_from_instances():
    mask = np.zeros((10, 20), np.uint16)
    mask[2:5, 3:7] = 1  # chair: rows 2-4, cols 3-6
    mask[0, :] = 2  # wall: dropped
    mask[6:10, 10:20] = 3  # table
    mask[9, 0] = 8  # not in the labels: ignored
    det = boxes_from_instances(mask, {1: "chair", 2: "wall", 3: "table"},
                               ["chair", "table", "wall"])
    assert det.class_names == ["chair", "table"]
    assert det.class_ids.tolist() == [0, 1]
    np.testing.assert_allclose(det.boxes, [[5 / 20, 3.5 / 10, 4 / 20, 3 / 10],
                                           [15 / 20, 8 / 10, 10 / 20, 4 / 10]], atol=1e-6)
    np.testing.assert_array_equal(det.scores, 1)
    assert det.image_size == (20, 10)
    # min_pixels and a vocabulary without the label
    assert len(boxes_from_instances(mask, {1: "chair", 3: "table"}, ["chair", "table"],
                                    min_pixels=13)) == 1
    assert boxes_from_instances(mask, {1: "chair"}, ["table"]).class_names == []
    with pytest.raises(ValueError, match="integer"):
        boxes_from_instances(mask.astype(np.float32), {}, [])


def test_instance_detections_mode(rio):
    root, info = rio
    ds = _ds(root, "train", detections="instances")
    # vocabulary: labels of the scene minus wall / ceiling / floor, sorted
    assert ds.class_names == ["chair", "kitchen cabinet", "table"]
    g = ds[0].graph  # frame 0 (even): chair + kitchen cabinet
    assert g.class_names == ["chair", "kitchen cabinet"]
    np.testing.assert_array_equal(g.x[:, 4].numpy(), [0, 1])
    w, h = 18, 32
    np.testing.assert_allclose(g.x[:, :4].numpy(),
                               [[3 / w, 4 / h, 4 / w, 4 / h],
                                [13.5 / w, 25 / h, 7 / w, 10 / h]], atol=1e-6)
    assert tuple(g.image_size) == (18, 32)
    assert ds[1].graph.class_names == ["chair"]  # frame 1 (odd): no cabinet
    # export writes the sibling-folder .npz files the other modes read
    assert ds.export_instance_detections() == 4
    assert ds.export_instance_detections() == 0  # resumable: existing files kept
    req = _ds(root, "train", detections="required")
    g2 = req[0].graph
    np.testing.assert_allclose(g2.x.numpy(), g.x.numpy(), atol=1e-5)
    assert req.detection_paths[0].endswith("seq01/seq01_01.npz/frame-000000.color.npz")
    # a missing mask names the file
    (root / "seq01" / "seq01_01" / "frame-000003.instances.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"instance mask not found: "
                                                r".*frame-000003\.instances\.png"):
        ds[2]


def test_detection_files_and_collate(rio):
    root, _ = rio
    ds = _ds(root, "val", image_size=64)
    from org_pyg.data import detection_path

    save_npz(detection_path(ds.image_paths[1]),
             Detections([[0.5, 0.5, 0.2, 0.1]], [4], [0.7], ["sofa"], (18, 32)))
    images, batch, poses = collate([ds[i] for i in range(len(ds))])
    assert images.shape == (3, 3, 113, 64)
    assert batch.num_graphs == 3 and batch.x.shape == (1, 5)
    assert batch.batch.tolist() == [1]


def test_errors_name_the_path(rio):
    root, _ = rio
    with pytest.raises(FileNotFoundError, match=r"RIO10 root not found: .*missing"):
        RIO10(root / "missing", 1)
    with pytest.raises(FileNotFoundError, match=r"scene folder not found: .*seq03"):
        RIO10(root, 3)
    with pytest.raises(ValueError, match="unknown scene 'kitchen'"):
        RIO10(root, "kitchen")
    import shutil

    shutil.rmtree(root / "seq01" / "seq01_02")
    with pytest.raises(FileNotFoundError, match=r"sequence folder not found: .*seq01_02"):
        RIO10(root, 1, "val")
    (root / "seq01" / "seq01_01" / "frame-000001.pose.txt").write_text("1 2 x\n")
    with pytest.raises(ValueError, match=r"frame-000001\.pose\.txt: 'x' is not a number"):
        RIO10(root, 1, "train")
