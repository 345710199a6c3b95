"""A dataset format added with `register_dataset` is trained and evaluated from a
configuration like the built-in ones (`dataset.name: <name>`)."""
import numpy as np
import pytest

from org_pyg.data import register_dataset
from org_pyg.data.datasets import DATASETS, FrameIndex, RelocDataset, dataset_names
from org_pyg.data.datasets.registry import unregister_dataset
from org_pyg.experiments.evaluate import evaluate
from org_pyg.train.config import ConfigError, load_config
from org_pyg.train.engine import train
from tests.data.fixtures import make_seven_scenes

NAME = "poselist"


class PoseList(RelocDataset):
    """A toy format: ``<root>/<scene>/<split>.txt`` lists ``image tx ty tz`` lines
    (identity rotations), images beside it."""

    name = "pose list"
    splits = ("train", "test")

    def _index(self) -> FrameIndex:
        folder = self.root / self.scene
        images, poses = [], []
        for line in (folder / f"{self.split}.txt").read_text().splitlines():
            image, *t = line.split()
            pose = np.eye(4)
            pose[:3, 3] = [float(v) for v in t]
            images.append(str(folder / image))
            poses.append(pose)
        return FrameIndex(images, np.stack(poses), ["walk"] * len(images))


@pytest.fixture
def toy(tmp_path):
    register_dataset(NAME, PoseList)
    out = make_seven_scenes(tmp_path / "src", frames=3)
    scene = tmp_path / "data" / "lab"
    scene.mkdir(parents=True)
    for split, rows in out["frames"].items():
        lines = []
        for i, (_, _, image, T, _) in enumerate(rows):
            name = f"{split}-{i}.png"
            (scene / name).write_bytes(open(image, "rb").read())
            lines.append(f"{name} {T[0, 3]} {T[1, 3]} {T[2, 3]}")
        (scene / f"{split}.txt").write_text("\n".join(lines) + "\n")
    yield tmp_path / "data"
    unregister_dataset(NAME)


def test_register_dataset_is_checked():
    with pytest.raises(ValueError, match="already registered"):
        register_dataset("7scenes", PoseList)
    with pytest.raises(TypeError, match="RelocDataset subclass"):
        register_dataset("other", dict)
    with pytest.raises(ValueError, match="lower-case"):
        register_dataset("Other", PoseList)
    with pytest.raises(ValueError, match="built-in"):
        unregister_dataset("rio10")
    with pytest.raises(ConfigError, match="dataset.name"):
        load_config(None, [f"dataset.name={NAME}"])


def test_a_registered_format_trains_and_evaluates(toy, tmp_path):
    assert NAME in dataset_names() and DATASETS[NAME] is PoseList
    cfg = load_config(None, [
        f"dataset.name={NAME}", f"dataset.root={toy}", "dataset.scene=lab",
        "dataset.image_size=24", "dataset.pixel_stats=imagenet", "dataset.val_split=test",
        "model.name=posenet", "model.kwargs.backbone=resnet18",
        "model.kwargs.feat_channels=16", "epochs=1", "batch_size=2", "progress=false",
        f"output={tmp_path / 'run'}", "eval.plot=false"])
    result = train(cfg)
    assert result["steps"] == 3 and np.isfinite(result["val"]["median_translation"])
    evaluation = evaluate(cfg, result["checkpoint"], split="test", progress=False)
    assert evaluation.frames == 3 and evaluation.info["dataset"] == NAME
