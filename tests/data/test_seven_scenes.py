import re
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader
from torch_geometric.data import Batch

from org_pyg.data import Detections, SevenScenes, collate, save_npz
from org_pyg.data.datasets.common import StatsWarning
from org_pyg.data.stats import PixelStats, PoseStats, write_pose_stats
from org_pyg.data.transforms import MaxObjects
from org_pyg.geometry import qlog, rotation_matrix_to_quaternion

from .fixtures import make_seven_scenes


@pytest.fixture
def scene(tmp_path):
    info = make_seven_scenes(tmp_path, "chess", train=(1, 2), test=(3,), frames=3,
                             size=(32, 24))
    return tmp_path, info


def _ds(root, split="train", **kw):
    kw.setdefault("pixel_stats", None)
    return SevenScenes(root, "chess", split, **kw)


def test_frames_and_poses(scene):
    root, info = scene
    for split in ("train", "test"):
        ds = _ds(root, split)
        rows = info["frames"][split]
        assert len(ds) == len(rows)
        assert ds.image_paths == [r[2] for r in rows]
        assert ds.sequences == [r[0] for r in rows]
        assert ds.frame_ids == [r[1] for r in rows]
        assert ds.poses.shape == (len(rows), 4, 4) and ds.poses.dtype == np.float64
        np.testing.assert_allclose(ds.poses, np.stack([r[3] for r in rows]), atol=1e-8)
        assert ds.depth_paths == [p.replace(".color.png", ".depth.png") for p in ds.image_paths]


def test_train_test_separation(scene):
    root, _ = scene
    train, test = _ds(root, "train"), _ds(root, "test")
    assert set(train.sequences) == {"seq-01", "seq-02"}
    assert set(test.sequences) == {"seq-03"}
    assert not set(train.image_paths) & set(test.image_paths)


def test_item_image_pose_and_graph(scene):
    root, info = scene
    ds = _ds(root, "train")
    for i, (seq, fid, _, T, colour) in enumerate(info["frames"]["train"]):
        img, graph, pose = ds[i]
        # 32x24 → short side 256: 341x256 (int(256 * 32 / 24))
        assert img.shape == (3, 256, 341) and img.dtype == torch.float32
        np.testing.assert_allclose(img.mean(dim=(1, 2)).numpy(), np.array(colour) / 255,
                                   atol=1e-5)
        assert pose.shape == (6,) and pose.dtype == torch.float32
        # 7-Scenes: mean 0, std 1 → the raw camera centre and log quaternion
        q = rotation_matrix_to_quaternion(T[:3, :3])
        np.testing.assert_allclose(pose[:3].numpy(), T[:3, 3], atol=1e-5)
        np.testing.assert_allclose(pose[3:].numpy(), qlog(q), atol=1e-5)
        assert graph.x.shape == (0, 5)  # no detection files: empty graph
    np.testing.assert_array_equal(ds.pose_stats.mean, 0)
    np.testing.assert_array_equal(ds.pose_stats.std, 1)


def test_image_size_options(scene):
    root, _ = scene
    assert _ds(root, image_size=None)[0][0].shape == (3, 24, 32)
    assert _ds(root, image_size=12)[0][0].shape == (3, 12, 16)
    with pytest.raises(ValueError, match="image_size"):
        _ds(root, image_size=0)


def test_pixel_normalisation_and_image_transform(scene, tmp_path):
    root, info = scene
    colour = np.array(info["frames"]["train"][0][4]) / 255
    stats = PixelStats.from_std([0.5, 0.4, 0.3], [0.1, 0.2, 0.25])
    img = _ds(root, pixel_stats=stats, image_size=None)[0][0]
    np.testing.assert_allclose(img[:, 0, 0].numpy(), (colour - stats.mean) / stats.std,
                               atol=1e-5)
    # image_transform sees [0, 1] values, before normalisation
    seen = []
    ds = _ds(root, pixel_stats=stats, image_size=None,
             image_transform=lambda x: seen.append(x.clone()) or x * 0)
    out = ds[0][0]
    np.testing.assert_allclose(seen[0][:, 0, 0].numpy(), colour, atol=1e-6)
    np.testing.assert_allclose(out[:, 0, 0].numpy(), -stats.mean / stats.std, atol=1e-5)
    # no stats.txt: ImageNet with a warning naming the missing file
    with pytest.warns(StatsWarning, match=re.escape(str(root / "chess" / "stats.txt"))):
        ds = SevenScenes(root, "chess", "train")
    np.testing.assert_allclose(ds.pixel_stats.mean, PixelStats.imagenet().mean)


def test_pose_stats_file_is_read(scene):
    root, info = scene
    write_pose_stats(root / "chess" / "pose_stats.txt", PoseStats([1.0, 2.0, 3.0],
                                                                  [2.0, 4.0, 0.5]))
    ds = _ds(root, "test")
    T = info["frames"]["test"][0][3]
    np.testing.assert_allclose(ds[0].pose[:3].numpy(), (T[:3, 3] - [1, 2, 3]) / [2, 4, 0.5],
                               atol=1e-5)
    # explicit arguments win over the file
    ds = _ds(root, "test", pose_stats=None)
    np.testing.assert_allclose(ds.targets[0, :3], T[:3, 3], atol=1e-5)
    ds = _ds(root, "test", pose_stats=([1, 1, 1], [1, 1, 1]))
    np.testing.assert_allclose(ds.targets[0, :3], T[:3, 3] - 1, atol=1e-5)


def _write_dets(image_path, n, image_size=(32, 24)):
    from org_pyg.data import detection_path

    rng = np.random.default_rng(n)
    boxes = np.column_stack([rng.uniform(0.3, 0.7, (n, 2)), rng.uniform(0.05, 0.2, (n, 2))])
    det = Detections(boxes, np.arange(n) % 3, np.full(n, 0.9), [f"c{i % 3}" for i in range(n)],
                     image_size)
    save_npz(detection_path(image_path), det)
    return det


def test_detections_attached_optional_required_none(scene):
    root, _ = scene
    ds = _ds(root)
    det = _write_dets(ds.image_paths[1], 4)
    assert ds.detection_paths[1].endswith("chess/seq-01.npz/frame-000001.color.npz")
    g = ds[1].graph
    assert g.x.shape == (4, 5)
    np.testing.assert_allclose(g.x[:, :4].numpy(), det.boxes, atol=1e-4)
    np.testing.assert_array_equal(g.x[:, 4].numpy(), det.class_ids)
    assert g.class_names == det.class_names
    assert tuple(g.image_size) == (32, 24)  # the stored image's size
    assert ds[0].graph.x.shape == (0, 5)  # optional: empty graph
    # required: a clear error naming the missing file
    req = _ds(root, detections="required")
    assert req[1].graph.x.shape == (4, 5)
    with pytest.raises(FileNotFoundError, match=re.escape(req.detection_paths[0])):
        req[0]
    # none: never read
    assert _ds(root, detections="none")[1].graph.x.shape == (0, 5)
    with pytest.raises(ValueError, match="detections mode 'sometimes'"):
        _ds(root, detections="sometimes")
    # graph transform applied
    assert _ds(root, transform=MaxObjects(2))[1].graph.x.shape == (2, 5)


def test_collate_and_dataloader(scene):
    root, _ = scene
    ds = _ds(root, image_size=16)
    _write_dets(ds.image_paths[0], 3)
    _write_dets(ds.image_paths[2], 5)
    images, batch, poses = collate([ds[i] for i in range(4)])
    assert images.shape == (4, 3, 16, 21)
    assert isinstance(batch, Batch) and batch.num_graphs == 4
    assert batch.x.shape == (8, 5)
    assert batch.batch.tolist() == [0, 0, 0, 2, 2, 2, 2, 2]
    assert poses.shape == (4, 6)
    torch.testing.assert_close(poses[1], ds[1].pose)
    loader = DataLoader(ds, batch_size=3, collate_fn=collate)
    sizes = [b[0].shape[0] for b in loader]
    assert sizes == [3, 3]
    with pytest.raises(ValueError, match="different sizes"):
        collate([_ds(root, image_size=16)[0], _ds(root, image_size=8)[0]])
    with pytest.raises(ValueError, match="no items"):
        collate([])


def test_errors_name_the_path(scene, tmp_path):
    root, info = scene
    with pytest.raises(FileNotFoundError, match=re.escape(str(tmp_path / "nowhere"))):
        SevenScenes(tmp_path / "nowhere", "chess")
    with pytest.raises(FileNotFoundError, match=r"scene folder not found: .*fire"):
        SevenScenes(root, "fire")
    with pytest.raises(ValueError, match="unknown split 'val'"):
        SevenScenes(root, "chess", "val")
    (root / "chess" / "TestSplit.txt").unlink()
    with pytest.raises(FileNotFoundError, match=r"split file not found: .*TestSplit\.txt"):
        SevenScenes(root, "chess", "test")
    (root / "chess" / "TestSplit.txt").write_text("sequence3\nseq 9\n")
    with pytest.raises(ValueError, match=r"TestSplit\.txt, line 2: expected 'sequenceN'"):
        SevenScenes(root, "chess", "test")
    (root / "chess" / "TestSplit.txt").write_text("sequence9\n")
    with pytest.raises(FileNotFoundError, match=r"sequence folder not found: .*seq-09"):
        SevenScenes(root, "chess", "test")
    # a missing pose file and a malformed one
    pose = root / "chess" / "seq-03" / "frame-000001.pose.txt"
    (root / "chess" / "TestSplit.txt").write_text("sequence3\n")
    text = pose.read_text()
    pose.write_text("1 0 0\n0 1 0\n")
    with pytest.raises(ValueError, match=r"frame-000001\.pose\.txt: expected 16 numbers"):
        SevenScenes(root, "chess", "test")
    pose.unlink()
    with pytest.raises(FileNotFoundError, match=r"pose file not found: .*frame-000001\.pose"):
        SevenScenes(root, "chess", "test")
    pose.write_text(text)
    # a missing image, found when read
    ds = _ds(root, "test")
    (root / "chess" / "seq-03" / "frame-000002.color.png").unlink()
    with pytest.raises(FileNotFoundError, match=r"colour image of frame 2 not found: "
                                                r".*frame-000002\.color\.png"):
        ds[2]
    with pytest.raises(IndexError):
        ds[10]


def test_intrinsics(scene):
    root, _ = scene
    K = _ds(root).intrinsics(0)
    np.testing.assert_allclose(K, [[525, 0, 320], [0, 525, 240], [0, 0, 1]])


def test_load_images_false_reads_only_the_header(scene, monkeypatch):
    """load_images=False (ORGOnly): an empty image, the same pose and the same graph,
    its boxes normalised by the stored size read from the file's header."""
    root, _ = scene
    full = _ds(root, "train", detections="required")
    for i in range(len(full)):
        _write_dets(full.image_paths[i], 3)
    img, graph, pose = full[0]
    monkeypatch.setattr("org_pyg.data.datasets.common.read_rgb",
                        lambda *a, **k: pytest.fail("decoded an image"))
    light = _ds(root, "train", detections="required", load_images=False)
    no_img, light_graph, light_pose = light[0]
    assert no_img.shape == (3, 0, 0) and img.shape == (3, 256, 341)
    assert torch.equal(light_pose, pose) and torch.equal(light_graph.x, graph.x)
    assert light.stored_image_size(0) == (32, 24)
    images, graphs, poses = collate([light[0], light[0]])
    assert images.shape == (2, 3, 0, 0) and graphs.num_graphs == 2
    Path(light.image_paths[1]).unlink()
    with pytest.raises(FileNotFoundError, match="colour image of frame 1"):
        light[1]


class _ScaleBoxesInPlace:
    """A graph transform that changes its input in place, as PyG transforms may."""

    def __call__(self, data):
        data.x[:, :4] *= 2
        return data


@pytest.mark.parametrize("load_images", [True, False])
def test_in_memory_decodes_each_frame_once_and_augments_every_read(scene, load_images):
    root, _ = scene
    noise = lambda img: img + 0.1 * torch.randn_like(img)  # noqa: E731
    kept = _ds(root, detections="required", in_memory=True, load_images=load_images,
               transform=_ScaleBoxesInPlace(), image_transform=noise)
    plain = _ds(root, detections="required", load_images=load_images,
                transform=_ScaleBoxesInPlace())
    for i in range(len(kept)):
        _write_dets(kept.image_paths[i], 3)
    first = kept[1]
    # the files are gone: the second read comes from memory
    Path(kept.image_paths[1]).unlink()
    Path(kept.detection_paths[1]).unlink()
    second = kept[1]
    with pytest.raises(FileNotFoundError):
        plain[1]
    # the in-place transform ran on a copy each time: the same graph both reads
    assert torch.equal(first.graph.x, second.graph.x)
    assert torch.equal(first.graph.x[:, 4], torch.tensor([0.0, 1.0, 2.0]))
    assert torch.equal(first.pose, second.pose)
    if load_images:  # augmentation runs on every read
        assert first.image.shape == (3, 256, 341) and not torch.equal(first.image, second.image)
    else:
        assert first.image.shape == second.image.shape == (3, 0, 0)
    # frames not read before still come from their files
    np.testing.assert_allclose(kept[0].graph.x.numpy(), plain[0].graph.x.numpy())
