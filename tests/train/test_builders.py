"""Builders: `dataset.box_units` reaches every split's graphs, and
`model.org.num_classes: auto` is counted from the dataset, and the `model.org` block
reaches the built model."""
import pytest
import torch

from org_pyg.train.builders import (build_dataset, build_model_from_config,
                                    build_train_dataset, count_classes, model_kwargs,
                                    org_config)
from org_pyg.train.config import ConfigError, load_config
from tests.train.helpers import make_scene, tiny_config


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("scene")
    make_scene(root, frames=2, size=(48, 32))
    return root


def test_pixel_boxes_reach_train_and_test_graphs(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path / "run")
    pix = tiny_config(scene, tmp_path / "run", overrides=["dataset.box_units=pixels"])
    size = torch.tensor([48.0, 32.0, 48.0, 32.0])
    for split, train in (("test", False), ("train", True)):
        plain = (build_train_dataset(cfg) if train else build_dataset(cfg, split))[0].graph.x
        scaled = (build_train_dataset(pix) if train else build_dataset(pix, split))[0].graph.x
        assert plain.shape[0] >= 2
        assert torch.allclose(scaled[:, :4], plain[:, :4] * size)
        assert torch.equal(scaled[:, 4], plain[:, 4])
    with pytest.raises(ConfigError, match="dataset.box_units"):
        tiny_config(scene, tmp_path / "run", overrides=["dataset.box_units=inches"])


def test_num_classes_auto_is_counted_from_the_detection_files(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path / "run")
    n, source = count_classes(cfg)
    assert 1 <= n <= 5 and "largest class id" in source  # make_scene draws class ids 0..4
    top = max(int(g.x[:, 4].max()) for split in ("train", "test")
              for _, g, _ in build_dataset(cfg, split))
    assert n == top + 1
    emb = tiny_config(scene, tmp_path / "run", overrides=[
        "model.org.class_encoding=embedding", "model.org.num_classes=auto"])
    assert org_config(emb).num_classes == n and model_kwargs(emb)["org"].num_classes == n
    assert emb.model.org.num_classes == "auto"  # config unchanged
    enc = build_model_from_config(emb).graph_branch.encoder
    assert enc.class_encoding == "embedding" and enc.embedding.num_embeddings == n
    onehot = tiny_config(scene, tmp_path / "run", "orgmapnet", overrides=[
        "model.org.class_encoding=onehot", "model.org.num_classes=7"])
    assert build_model_from_config(onehot).model.graph_branch.encoder.num_classes == 7
    assert build_model_from_config(cfg).graph_branch.encoder.class_encoding == "scalar"
    # model.org.score_feature: the detection files' scores reach the model's input
    scored = tiny_config(scene, tmp_path / "run", overrides=["model.org.score_feature=true"])
    model = build_model_from_config(scored).eval()
    assert model.graph_branch.encoder.in_channels == 6
    batch = build_dataset(scored, "test")[0].graph
    assert batch.score.shape == (batch.num_nodes,)


@pytest.mark.parametrize("override, match", [
    ("model.org.class_encoding=embedding", "model.org.num_classes: class_encoding="),
    ("model.org.class_encoding=words", "model.org.class_encoding: expected one"),
    ("model.org={class_encoding: onehot, num_classes: 0}",
     "model.org.num_classes: expected an int >= 1, 'auto'"),
])
def test_class_encoding_settings_are_checked(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(None, [override])


def test_set_model_org_reaches_the_built_layers(scene, tmp_path):
    for name in ("orgposenet", "orgonly", "orgmapnet"):
        cfg = tiny_config(scene, tmp_path / "run", name,
                          overrides=["model.org.k=3", "model.org.layers=3",
                                     "model.org.aggr=sum"])
        assert cfg.model.org.k == 3 and isinstance(cfg.model.org.k, int)
        model = build_model_from_config(cfg)
        branch = getattr(model, "model", model).graph_branch
        assert branch.k == 3 and branch.channels == (8, 8, 8)  # [8, 8] and its last repeated
        assert [(c.k, c.aggr) for c in branch.convs] == [(3, "sum")] * 3
        assert branch.fuse.lin.out_features == 16 and branch.out_channels == 16
    plain = build_model_from_config(tiny_config(scene, tmp_path / "run", "orgonly"))
    assert plain.graph_branch.k == 2 and len(plain.graph_branch.convs) == 2


def test_dataset_kwargs_may_differ_per_split(tmp_path):
    """`dataset.kwargs.traversal: {train: A, test: B}`: each split reads its own
    traversal; a plain value applies to every split."""
    from tests.data.fixtures import make_robotcar

    a, b = "2014-11-28-12-07-13", "2014-12-09-13-21-02"
    make_robotcar(tmp_path / "rc", traversals=(a, b), images=4, processed=True)
    base = ["dataset.name=robotcar", f"dataset.root={tmp_path / 'rc'}", "dataset.scene=full",
            "dataset.detections=none", "dataset.image_size=8", "dataset.pose_stats=none",
            "dataset.pixel_stats=none", "model.name=posenet"]
    cfg = load_config(None, base + [f"dataset.kwargs.traversal={{train: {a}, test: [{b}]}}"])
    assert build_dataset(cfg, "train").traversals == [a]
    assert build_dataset(cfg, "test").traversals == [b]
    same = load_config(None, base + [f"dataset.kwargs.traversal={a}"])
    assert build_dataset(same, "test").traversals == [a]
    # a split the mapping leaves out keeps the route's default traversals
    only_test = load_config(None, base + [f"dataset.kwargs.traversal={{test: {b}}}"])
    with pytest.raises(FileNotFoundError, match="2014-12-02-15-30-08"):
        build_dataset(only_test, "train")


def test_orgonly_datasets_skip_the_images(scene, tmp_path):
    """ORGOnly sees only the detections: its frames come without decoded images,
    with the same graphs as an image model's frames."""
    org = tiny_config(scene, tmp_path / "run", model="orgonly")
    img = tiny_config(scene, tmp_path / "run", model="orgposenet")
    for split in ("train", "test"):
        light, full = build_dataset(org, split)[0], build_dataset(img, split)[0]
        assert light[0].shape == (3, 0, 0) and full[0].dim() == 3 and full[0].numel() > 0
        assert torch.equal(light.graph.x, full.graph.x) and torch.equal(light.pose, full.pose)


def test_photometric_augmentation_reaches_training_images_only(scene, tmp_path):
    from org_pyg.data.image_transforms import PhotometricAugment

    aug = tiny_config(scene, tmp_path / "run", overrides=[
        "augment.color_jitter=0.4", "augment.blur=1.5", "augment.noise=0.05"])
    train = build_train_dataset(aug)
    assert isinstance(train.image_transform, PhotometricAugment)
    assert train.image_transform.blur.max_sigma == 1.5
    assert train.image_transform.noise.max_std == 0.05
    assert build_dataset(aug, "test").image_transform is None
    assert build_train_dataset(tiny_config(scene, tmp_path / "run")).image_transform is None
    torch.manual_seed(0)
    a = train[0][0]
    plain = build_dataset(aug, "train")[0][0]
    assert a.shape == plain.shape and not torch.allclose(a, plain)
    for bad in ("augment.blur=-1", "augment.noise=2"):
        with pytest.raises(ConfigError, match=bad.split("=")[0]):
            tiny_config(scene, tmp_path / "run", overrides=[bad])


def test_fused_adam_takes_the_same_step_as_the_loop(scene, tmp_path):
    from org_pyg.train.builders import build_criterion, build_optimizer

    params = {}
    for fused in (True, False):
        cfg = tiny_config(scene, tmp_path / "run", "orgonly", [f"optim.fused={fused}"])
        torch.manual_seed(0)
        model = build_model_from_config(cfg)
        criterion = build_criterion(cfg)
        opt, _ = build_optimizer(cfg, model, criterion)
        assert bool(opt.defaults.get("fused")) is fused
        for p in list(model.parameters()) + list(criterion.parameters()):
            p.grad = torch.ones_like(p)
        opt.step()
        params[fused] = torch.cat([p.detach().flatten() for p in model.parameters()])
    assert torch.allclose(params[True], params[False], atol=1e-6)


def test_detection_files_are_read_once_per_dataset(scene, tmp_path, monkeypatch):
    from org_pyg.data.datasets import common

    cfg = tiny_config(scene, tmp_path / "run", "orgonly")
    ds = build_dataset(cfg, "train")
    reads = []
    real = common.load_npz
    monkeypatch.setattr(common, "load_npz", lambda *a, **k: reads.append(a[0]) or real(*a, **k))
    first = [ds[i].graph.x for i in range(len(ds))]
    again = [ds[i].graph.x for i in range(len(ds))]
    assert len(reads) == len(ds)  # the second epoch reads no file
    assert all(torch.equal(a, b) for a, b in zip(first, again))
