"""DetectionPoseDataset: items match the source, the processed cache is reused and
rebuilt when the source changes; the detection-graph example runs."""
import os
import runpy
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from torch_geometric.loader import DataLoader

from org_pyg.data import Detections, FilterClasses, SevenScenes, load_npz, save_npz
from org_pyg.data.datasets.synthetic import SyntheticScene, build_synthetic
from org_pyg.data.graph_dataset import DetectionPoseDataset
from org_pyg.geometry import matrix_to_tq

from .fixtures import make_seven_scenes

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return build_synthetic("tiny", 0, root=tmp_path_factory.mktemp("graphs") / "scene")


def test_items_match_the_source(scene, tmp_path):
    src = SyntheticScene(scene, "tiny", 0, "test")
    ds = DetectionPoseDataset(tmp_path / "g", src)
    assert len(ds) == len(src)
    for i in range(len(src)):
        _, graph, pose = src[i]
        item = ds[i]
        torch.testing.assert_close(item.x, graph.x)
        torch.testing.assert_close(item.score, graph.score)
        assert item.class_names == graph.class_names
        torch.testing.assert_close(item.y, pose[None])
        assert item.sequence == src.sequences[i]
        assert int(item.frame) == i and int(item.frame_id) == src.frame_ids[i]
        assert item.image_size == (80, 60)
    # de-normalised targets are the poses on disk
    t, q = ds.to_poses(ds.y)
    t_ref, q_ref = matrix_to_tq(src.poses)
    np.testing.assert_allclose(t.numpy(), np.asarray(t_ref), atol=1e-5)
    assert np.all(np.abs(np.abs((q.numpy() * np.asarray(q_ref)).sum(-1)) - 1) < 1e-5)
    # batches, with transforms applied on access
    flt = DetectionPoseDataset(tmp_path / "g", src, transform=FilterClasses(drop=["person"]))
    batch = next(iter(DataLoader(flt, batch_size=5)))
    assert batch.num_graphs == 5 and batch.y.shape == (5, 6)
    assert "person" not in [n for names in batch.class_names for n in names]


def test_processed_cache_reused_and_rebuilt(scene, tmp_path):
    src = SyntheticScene(scene, "tiny", 0, "train")
    ds = DetectionPoseDataset(tmp_path / "g", src)
    files = sorted((tmp_path / "g" / "processed").glob("graphs-*.pt"))
    assert len(files) == 1
    stamp = files[0].stat().st_mtime_ns
    again = DetectionPoseDataset(tmp_path / "g", SyntheticScene(scene, "tiny", 0, "train"))
    assert again.fingerprint == ds.fingerprint
    assert files[0].stat().st_mtime_ns == stamp
    # reopened without the source
    alone = DetectionPoseDataset(tmp_path / "g")
    assert len(alone) == len(ds) and torch.equal(alone.y, ds.y)
    np.testing.assert_allclose(alone.pose_stats.mean, src.pose_stats.mean)

    # change one detection file: processed anew, old file removed
    path = Path(src.detection_paths[3])
    det = load_npz(path)
    changed = Detections(det.boxes[:1], det.class_ids[:1], det.scores[:1],
                         det.class_names[:1], det.image_size)
    save_npz(path, changed)
    os.utime(path, ns=(stamp + 10**9, stamp + 10**9))
    new = DetectionPoseDataset(tmp_path / "g", SyntheticScene(scene, "tiny", 0, "train"))
    assert new.fingerprint != ds.fingerprint
    assert new[3].num_nodes == 1 and ds[3].num_nodes == len(det)
    assert [p.name for p in (tmp_path / "g" / "processed").glob("graphs-*.pt")] == \
        [f"graphs-{new.fingerprint}.pt"]
    # other pose statistics: other targets, other fingerprint
    other = SyntheticScene(scene, "tiny", 0, "train", pose_stats=None)
    assert DetectionPoseDataset(tmp_path / "g", other).fingerprint != new.fingerprint


def test_named_source_and_seven_scenes(tmp_path):
    made = make_seven_scenes(tmp_path / "7s", frames=2)
    src = SevenScenes(tmp_path / "7s", "chess", "train")
    save_npz(Path(src.detection_paths[0]).as_posix(), Detections(
        [[0.5, 0.5, 0.2, 0.1]], [3], [0.9], ["cup"], (32, 24)))
    ds = DetectionPoseDataset(tmp_path / "g", "7scenes",
                              {"root": str(tmp_path / "7s"), "scene": "chess", "split": "train"})
    assert len(ds) == len(made["frames"]["train"])
    assert ds[0].num_nodes == 1 and ds[0].class_names == ["cup"]
    assert ds[1].num_nodes == 0  # no detection file: an empty graph
    assert ds.record["name"] == "7scenes"
    with pytest.raises(ValueError, match="unknown source"):
        DetectionPoseDataset(tmp_path / "h", "nowhere", {})
    with pytest.raises(FileNotFoundError, match="source"):
        DetectionPoseDataset(tmp_path / "empty")


def test_detection_graphs_example(scene, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(sys, "argv", ["detection_graphs.py"])
    module = runpy.run_path(str(ROOT / "examples" / "detection_graphs.py"))
    rows = module["main"](["--preset", "tiny", "--epochs", "1", "--root", str(scene),
                           "--graphs", str(tmp_path / "graphs")])
    out = capsys.readouterr().out
    assert "ORGOnly" in out and "EdgeCNN (kNN)" in out and "median t (m)" in out
    assert [r[0] for r in rows] == ["mean pose", "nearest set", "ORGOnly", "EdgeCNN (kNN)"]
    # the boxes carry pose: the nearest detection set beats the mean pose
    assert rows[1][3] < rows[0][3] and rows[1][4] < rows[0][4]
    assert all(np.isfinite(r[3]) and np.isfinite(r[4]) for r in rows)
