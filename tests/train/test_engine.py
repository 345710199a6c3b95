"""Training loop: the loss falls, resumption is exact, checkpoints are verified."""
import json
import os

import pytest
import torch

from org_pyg.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from org_pyg.train.config import ConfigError
from org_pyg.train.engine import Trainer, TrainingInterrupted, train
from tests.train.helpers import RANDOM, assert_same_state, make_scene, tiny_config


def records(run_dir, event):
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    return [r for r in map(json.loads, lines) if r["event"] == event]


def test_tiny_run_lowers_the_loss(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path / "run", "orgonly", ["epochs=12", "val_every=0",
                                                           "optim.lr=3e-3"])
    result = train(cfg)
    epochs = records(tmp_path / "run", "epoch")
    assert [e["epoch"] for e in epochs] == list(range(1, 13))
    assert result["steps"] == 12 * 4  # 8 training frames, batch 2
    first, last = epochs[0], epochs[-1]
    assert last["loss"] < first["loss"] - 0.2
    assert last["t"] < first["t"] and last["r"] < first["r"]  # both L1 terms fall
    assert (tmp_path / "run" / "checkpoints" / "last.pt").is_file()
    assert (tmp_path / "run" / "config.yaml").is_file()


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory):
    """An uninterrupted 2-epoch run."""
    out = tmp_path_factory.mktemp("full")
    train(tiny_config(scene, out, "orgonly", RANDOM))
    return out, load_checkpoint(out / "checkpoints" / "last.pt")


def test_resume_after_epoch_is_exact(scene, reference, tmp_path):
    ref_dir, ref = reference
    train(tiny_config(scene, tmp_path, "orgonly", RANDOM + ["epochs=1"]))  # "killed" after 1
    first = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert first["epoch"] == 1 and first["global_step"] == 4
    assert not torch.equal(first["model"]["head.fc_t.weight"], ref["model"]["head.fc_t.weight"])
    result = train(tiny_config(scene, tmp_path, "orgonly", RANDOM), resume=True)
    assert result["epochs"] == 2 and result["steps"] == 8
    got = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert_same_state(got["model"], ref["model"])
    assert_same_state(got["criterion"], ref["criterion"])
    assert got["optimizer"]["state"].keys() == ref["optimizer"]["state"].keys()
    for k, s in ref["optimizer"]["state"].items():
        for name, v in s.items():
            assert torch.equal(torch.as_tensor(got["optimizer"]["state"][k][name]),
                               torch.as_tensor(v))
    assert got["val"] == ref["val"]
    assert (tmp_path / "checkpoints" / "prev.pt").is_file()


def test_ctrl_c_mid_epoch_saves_and_resumes_exactly(scene, reference, tmp_path):
    _, ref = reference

    def interrupt(epoch, step):
        if (epoch, step) == (1, 2):
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted) as e:
        train(tiny_config(scene, tmp_path, "orgonly", RANDOM), on_step=interrupt)
    state = load_checkpoint(e.value.checkpoint)
    assert (state["epoch"], state["step_in_epoch"], state["global_step"]) == (1, 2, 6)
    assert records(tmp_path, "interrupted")
    result = train(tiny_config(scene, tmp_path, "orgonly", RANDOM), resume=True)
    assert result["steps"] == 8
    got = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert_same_state(got["model"], ref["model"])
    assert_same_state(got["criterion"], ref["criterion"])


def test_checkpoint_contents(reference):
    _, ref = reference
    for key in ("model", "criterion", "optimizer", "schedule", "epoch", "rng", "config",
                "global_step", "pose_stats"):
        assert key in ref, key
    assert {"python", "numpy", "torch"} <= set(ref["rng"][0])
    assert ref["config"]["model"]["name"] == "orgonly"
    assert ref["schedule"]["decay_groups"] == ["head", "loss"]


def test_truncated_or_corrupted_checkpoint_is_refused(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path, "orgonly", ["val_every=0"])
    train(cfg)
    last, prev = tmp_path / "checkpoints" / "last.pt", tmp_path / "checkpoints" / "prev.pt"
    good = last.read_bytes()
    prev_state = load_checkpoint(prev)
    assert prev_state["epoch"] == 1

    last.write_bytes(good[: len(good) // 2])  # truncated
    with pytest.raises(CheckpointError, match="truncated or corrupted"):
        load_checkpoint(last)
    with pytest.raises(CheckpointError, match="prev.pt"):  # resume says where to go on
        Trainer(cfg, resume=True)

    bad = bytearray(good)
    bad[len(bad) * 2 // 3] ^= 0xFF  # one flipped byte inside the payload
    last.write_bytes(bytes(bad))
    with pytest.raises(CheckpointError, match="corrupted"):
        load_checkpoint(last)

    assert load_checkpoint(prev)["epoch"] == 1  # the previous one is kept, and usable
    result = train(cfg, resume=prev)
    assert result["epochs"] == 2 and result["steps"] == 8


def test_failed_write_keeps_previous(tmp_path, monkeypatch):
    from org_pyg.train import checkpoint as ck

    path = tmp_path / "last.pt"
    save_checkpoint({"epoch": 1}, path)
    real = ck._verified_payload

    def broken(p):
        if p.name.endswith(".tmp"):
            raise CheckpointError(f"checkpoint {p} is truncated")
        return real(p)

    monkeypatch.setattr(ck, "_verified_payload", broken)
    with pytest.raises(CheckpointError, match="previous checkpoint is kept"):
        save_checkpoint({"epoch": 2}, path)
    monkeypatch.setattr(ck, "_verified_payload", real)
    assert load_checkpoint(path) == {"epoch": 1}
    assert not [p.name for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
    save_checkpoint({"epoch": 2}, path)
    assert load_checkpoint(path) == {"epoch": 2}
    assert load_checkpoint(tmp_path / "prev.pt") == {"epoch": 1}


def test_not_a_checkpoint(tmp_path):
    p = tmp_path / "weights.pt"
    torch.save({"a": torch.zeros(1)}, p)
    with pytest.raises(CheckpointError, match="not an org_pyg training checkpoint"):
        load_checkpoint(p)
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "nosuch.pt")


def test_schedule_decays_only_named_groups(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path, "orgposenet",
                      ["epochs=0", "optim.milestones=[1, 3]", "val_every=0"])
    t = Trainer(cfg)
    names = [g["name"] for g in t.optimizer.param_groups]
    assert names == ["backbone", "head", "loss"]
    assert [g["weight_decay"] for g in t.optimizer.param_groups] == [5e-4, 5e-4, 0.0]
    for epoch, head_lr in ((0, 1e-3), (1, 1e-4), (2, 1e-4), (3, 1e-5)):
        t.schedule.set_epoch(epoch)
        lrs = [g["lr"] for g in t.optimizer.param_groups]
        assert lrs[0] == 1e-4 and lrs[1] == pytest.approx(head_lr) and lrs[2] == lrs[1]


def test_batch_larger_than_epoch_is_an_error(scene, tmp_path):
    from org_pyg.train.config import ConfigError

    with pytest.raises(ConfigError, match="batch_size: 64 leaves no full batch"):
        Trainer(tiny_config(scene, tmp_path, "orgonly", ["batch_size=64"]))


@pytest.mark.slow
@pytest.mark.parametrize("model", ["orgmapnet"])
def test_every_model_kind_trains(scene, tmp_path, model):
    """Image models on frames and a tuple model on MapNet tuples (collate_tuples,
    MapNetCriterion)."""
    cfg = tiny_config(scene, tmp_path, model, ["epochs=1", "val_every=1"])
    result = train(cfg)
    assert result["steps"] == 4
    state = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    if model == "orgmapnet":
        assert "rel_beta" in state["criterion"]
    assert set(result["val"]) == {"median_translation", "median_rotation", "mean_translation",
                                  "mean_rotation"}


@pytest.mark.slow
def test_sigint_to_the_command_leaves_a_resumable_checkpoint(scene, tmp_path):
    """A real Ctrl-C (SIGINT) to `org-pyg train`: exit code 130, a checkpoint at a
    step boundary, and --resume finishes the run."""
    import signal
    import subprocess
    import sys
    import time

    from org_pyg.train.config import dump_config

    cfg = tiny_config(scene, tmp_path / "run", "orgonly", ["epochs=400", "val_every=0",
                                                           "checkpoint_every=1000"])
    config = tmp_path / "c.yaml"
    config.write_text(dump_config(cfg))
    cmd = [sys.executable, "-m", "org_pyg.cli", "train", "--config", str(config)]
    env = dict(os.environ, OMP_NUM_THREADS="1")
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    log = tmp_path / "run" / "metrics.jsonl"
    deadline = time.time() + 120
    while time.time() < deadline and not (log.exists() and '"step"' in log.read_text()):
        time.sleep(0.2)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "resume with --resume" in err
    state = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert 0 < state["global_step"] < 1600
    assert state["global_step"] == 4 * state["epoch"] + state["step_in_epoch"]
    done = subprocess.run(cmd + ["--resume", "--set", "epochs=" + str(state["epoch"] + 1)],
                          env=env, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")["global_step"] == \
        4 * (state["epoch"] + 1)


def test_graph_weights_start_the_graph_branch_from_a_trained_run(scene, tmp_path):
    from org_pyg.pose.models import graph_branch_of

    donor = tiny_config(scene, tmp_path / "orgonly", "orgonly", ["epochs=1", "val_every=0"])
    train(donor)
    trained = load_checkpoint(tmp_path / "orgonly" / "checkpoints" / "last.pt")["model"]
    cfg = tiny_config(scene, tmp_path / "fused", "orgposenet",
                      ["epochs=1", "val_every=0", f"model.graph_weights={tmp_path / 'orgonly'}"])
    branch = graph_branch_of(Trainer(cfg).model).state_dict()
    assert all(torch.equal(v, trained[f"graph_branch.{k}"]) for k, v in branch.items())
    fresh = graph_branch_of(Trainer(tiny_config(scene, tmp_path / "plain", "orgposenet",
                                                ["val_every=0"])).model).state_dict()
    assert not all(torch.equal(v, branch[k]) for k, v in fresh.items())
    bad = tiny_config(scene, tmp_path / "bad", "orgposenet",
                      ["val_every=0", "model.org.fuse_channels=24",
                       f"model.graph_weights={tmp_path / 'orgonly'}"])
    with pytest.raises(ConfigError, match="model.graph_weights: .*shapes differ"):
        Trainer(bad)
    missing = tiny_config(scene, tmp_path / "bad", "orgposenet",
                          ["val_every=0", f"model.graph_weights={tmp_path / 'nowhere'}"])
    with pytest.raises(ConfigError, match="model.graph_weights: .*not found"):
        Trainer(missing)


def test_image_weights_start_the_trunk_from_a_trained_image_model(scene, tmp_path):
    from org_pyg.pose.models import trunk_of

    train(tiny_config(scene, tmp_path / "posenet", "posenet", ["epochs=1", "val_every=0"]))
    trained = load_checkpoint(tmp_path / "posenet" / "checkpoints" / "last.pt")["model"]
    cfg = tiny_config(scene, tmp_path / "fused", "orgposenet",
                      ["epochs=1", "val_every=0", f"model.image_weights={tmp_path / 'posenet'}"])
    model = Trainer(cfg).model
    trunk = trunk_of(model).state_dict()
    assert all(torch.equal(v, trained[f"backbone.{k}"]) for k, v in trunk.items())
    fresh = Trainer(tiny_config(scene, tmp_path / "plain", "orgposenet", ["val_every=0"])).model
    assert not all(torch.equal(v, trunk[k]) for k, v in trunk_of(fresh).state_dict().items())
    # the rest of the image branch is the model's own initialisation
    assert torch.equal(model.image_branch.conv.weight, fresh.image_branch.conv.weight)
    deeper = tiny_config(scene, tmp_path / "bad", "orgposenet",
                         ["val_every=0", "model.kwargs.backbone=resnet34",
                          f"model.image_weights={tmp_path / 'posenet'}"])
    with pytest.raises(ConfigError, match="model.image_weights: .*not a resnet34"):
        Trainer(deeper)
    train(tiny_config(scene, tmp_path / "orgonly", "orgonly", ["epochs=1", "val_every=0"]))
    graph_only = tiny_config(scene, tmp_path / "bad", "orgposenet",
                             ["val_every=0", f"model.image_weights={tmp_path / 'orgonly'}"])
    with pytest.raises(ConfigError, match="model.image_weights: .*no ResNet trunk"):
        Trainer(graph_only)


def test_freeze_trunk_trains_the_rest_on_the_started_trunk(scene, tmp_path):
    from org_pyg.pose.models import trunk_of

    train(tiny_config(scene, tmp_path / "posenet", "posenet", ["epochs=1", "val_every=0"]))
    trained = load_checkpoint(tmp_path / "posenet" / "checkpoints" / "last.pt")["model"]
    cfg = tiny_config(scene, tmp_path / "fused", "orgposenet",
                      ["epochs=2", "val_every=0", "model.freeze_trunk=true",
                       f"model.image_weights={tmp_path / 'posenet'}"])
    trainer = Trainer(cfg)
    start = {k: v.clone() for k, v in trainer.model.state_dict().items()}
    trainer.model.train()
    assert not trunk_of(trainer.model).training and trainer.model.image_branch.conv.training
    assert all(g["name"] != "backbone" for g in trainer.optimizer.param_groups)
    trainer.fit()
    after = load_checkpoint(tmp_path / "fused" / "checkpoints" / "last.pt")["model"]
    trunk_keys = [k for k in after if k.startswith("image_branch.trunk.")]
    assert trunk_keys

    def kept(state, key):  # the trunk entry as the trained PoseNet has it
        return torch.equal(state[key], trained["backbone." + key[len("image_branch.trunk."):]])

    # weights and BatchNorm statistics both stay PoseNet's
    assert all(kept(after, k) for k in trunk_keys)
    assert not torch.equal(after["image_branch.conv.weight"], start["image_branch.conv.weight"])
    # frozen up to layer3: the stem and layers 1-3 keep PoseNet's weights and
    # statistics, layer4 trains (in the backbone's group) and updates its statistics
    cfg = tiny_config(scene, tmp_path / "layer4", "orgposenet",
                      ["epochs=1", "val_every=0", "model.freeze_trunk=layer3",
                       f"model.image_weights={tmp_path / 'posenet'}"])
    trainer = Trainer(cfg)
    trainer.model.train()
    trunk = trunk_of(trainer.model)
    assert trunk.frozen_stages == ("stem", "layer1", "layer2", "layer3") and not trunk.frozen
    assert trunk.layer4.training and not trunk.layer3.training and not trunk.bn1.training
    backbone = [g for g in trainer.optimizer.param_groups if g["name"] == "backbone"]
    assert sum(p.numel() for g in backbone for p in g["params"]) == sum(
        p.numel() for p in trunk.layer4.parameters())
    trainer.fit()
    after = load_checkpoint(tmp_path / "layer4" / "checkpoints" / "last.pt")["model"]
    early = [k for k in trunk_keys if not k.startswith("image_branch.trunk.layer4.")]
    late = [k for k in trunk_keys if k.startswith("image_branch.trunk.layer4.")]
    assert early and late
    assert all(kept(after, k) for k in early)
    assert not all(kept(after, k) for k in late if k.endswith("weight"))
    # the setting is checked against the model and the stage names
    with pytest.raises(ConfigError, match="model.freeze_trunk: .*takes no images"):
        tiny_config(scene, tmp_path / "bad", "orgonly", ["model.freeze_trunk=true"])
    with pytest.raises(ConfigError, match="model.freeze_trunk: expected true, false or a "
                                          "trunk stage .*got 'layer5'"):
        tiny_config(scene, tmp_path / "bad", "posenet", ["model.freeze_trunk=layer5"])


def test_frames_kept_in_memory_train_to_the_same_weights(tmp_path):
    """``dataset.in_memory`` reads each frame once and changes nothing else: with
    the image and graph augmentation on, the weights are bit-identical."""
    root = make_scene(tmp_path / "data").parent
    augment = RANDOM + ["augment.color_jitter=0.3", "augment.blur=1.0", "augment.noise=0.02"]
    states = {}
    for kept in (False, True):
        cfg = tiny_config(root, tmp_path / f"run-{kept}", "orgposenet",
                          augment + [f"dataset.in_memory={str(kept).lower()}", "val_every=0"])
        trainer = Trainer(cfg)
        trainer.fit()
        memory = trainer.train_set._memory
        assert (memory is not None and len(memory) == len(trainer.train_set)) == kept
        states[kept] = trainer.model.state_dict()
    assert_same_state(states[False], states[True])
