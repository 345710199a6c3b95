"""A model added with ``register_model`` is trained, evaluated and ablated like the
built-in ones: what it takes comes from its declared attributes, not its name."""
import json

import pytest
import torch
from torch_geometric.nn import global_mean_pool

from org_pyg.experiments.ablate import run_ablation
from org_pyg.experiments.evaluate import evaluate
from org_pyg.pose.models import MODELS, model_kind, register_model, unregister_model
from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.train.config import load_config
from org_pyg.train.engine import train
from tests.train.helpers import make_scene

NAME = "toy_boxes"
CALLS = []


class ToyBoxes(torch.nn.Module):
    """The pose from the mean box of a frame: takes graphs, no images."""

    def __init__(self, hidden: int = 8):
        super().__init__()
        self.net = torch.nn.Sequential(torch.nn.Linear(5, hidden), torch.nn.ReLU(),
                                       torch.nn.Linear(hidden, 6))

    def forward(self, images, graphs):
        CALLS.append(images)
        x = global_mean_pool(graphs.x, graphs.batch, size=graphs.num_graphs)
        return self.net(x)


@pytest.fixture
def toy():
    register_model(NAME, takes_images=False, takes_graphs=True)(ToyBoxes)
    CALLS.clear()
    yield
    unregister_model(NAME)
    for attr in ("takes_images", "takes_graphs"):
        delattr(ToyBoxes, attr)


def overrides(root, out):
    return [f"model.name={NAME}", "model.kwargs.hidden=4", f"dataset.root={root}",
            "dataset.scene=chess", "dataset.image_size=32", "dataset.pixel_stats=imagenet",
            "epochs=2", "batch_size=2", f"output={out}", "val_every=1", "progress=false",
            "log_every=1", "eval.plot=false"]


def test_register_model_declares_what_the_model_takes(toy):
    kind = model_kind(NAME)
    assert (kind.takes_images, kind.takes_graphs, kind.takes_tuples) == (False, True, False)
    assert model_kind("posenet").takes_graphs is False and model_kind("mapnet").takes_tuples
    with pytest.raises(ValueError, match="already registered"):
        register_model(NAME)(ToyBoxes)
    with pytest.raises(ValueError, match="unknown model attributes"):
        register_model("other", takes_depth=True)
    with pytest.raises(ValueError, match="built-in"):
        unregister_model("posenet")


def test_a_registered_model_trains_evaluates_and_ablates(toy, tmp_path):
    root = make_scene(tmp_path / "data").parent
    cfg = load_config(None, overrides(root, tmp_path / "run"))
    result = train(cfg)
    assert result["epochs"] == 2 and result["steps"] > 0
    # called as model(images, graphs); it takes no images, so none were decoded
    assert CALLS and all(i is None or i.numel() == 0 for i in CALLS)
    state = load_checkpoint(result["checkpoint"])
    assert any(k.startswith("net.") for k in state["model"])

    evaluation = evaluate(cfg, tmp_path / "run", split="test", progress=False)
    assert evaluation.frames == 4 and evaluation.info["model"] == NAME
    assert evaluation.overall.median_translation > 0

    grid = tmp_path / "grid.yaml"
    grid.write_text("cells:\n  - {name: keep0.5, group: Objects, label: keep 0.5, "
                    "set: [eval.keep_ratio=0.5]}\n")
    out = tmp_path / "ablation"
    res = run_ablation(None, out, overrides(root, tmp_path / "unused")[:-1], grid=grid,
                       quiet=True)
    assert sorted(res["ran"]) == ["base", "keep0.5"]
    table = json.loads((out / "ablation.json").read_text())
    assert {r["cell"] for r in table["rows"]} >= {"base", "keep0.5"}
    assert NAME not in MODELS or model_kind(NAME).takes_graphs
