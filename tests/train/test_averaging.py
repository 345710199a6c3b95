"""Weight averaging over the last epochs (``optim.average_from``): the average is
the mean of the epoch-end states, it is what is validated, saved and evaluated,
and resuming continues it exactly."""
import pytest
import torch

from org_pyg.train.averaging import WeightAverage, recompute_batchnorm
from org_pyg.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from org_pyg.train.config import ConfigError
from org_pyg.train.engine import Trainer, TrainingInterrupted, train
from tests.train.helpers import RANDOM, assert_same_state, tiny_config


def test_weight_average_is_the_running_mean():
    net = torch.nn.Sequential(torch.nn.Linear(3, 2), torch.nn.BatchNorm1d(2))
    avg = WeightAverage(net)
    states = []
    for i in range(3):
        with torch.no_grad():
            for p in net.parameters():
                p.normal_()
        net.train()(torch.randn(8, 3))  # moves the BatchNorm statistics and counter
        states.append({k: v.clone() for k, v in net.state_dict().items()})
        avg.update(net)
    assert avg.count == 3
    got = avg.state_dict()
    for k, v in got.items():
        if v.is_floating_point():
            torch.testing.assert_close(v, sum(s[k] for s in states) / 3)
        else:  # the batch counter: the latest
            assert torch.equal(v, states[-1][k])
    assert not avg.module.training
    assert not any(p.requires_grad for p in avg.module.parameters())
    assert all(p.requires_grad for p in net.parameters())  # the trained model is untouched


class _Frozen(torch.nn.BatchNorm1d):
    def train(self, mode=True):  # stays in eval mode, as a frozen trunk's layers do
        return super().train(False)


def test_recompute_batchnorm_is_the_mean_over_the_batches():
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.BatchNorm1d(4), _Frozen(4))
    net.eval()
    frozen = net[2].running_mean.clone()
    batches = [torch.randn(6, 3) * (i + 1) for i in range(3)]
    assert recompute_batchnorm(net, batches, lambda m, b: m(b)) == 1
    with torch.no_grad():
        h = [net[0](b) for b in batches]
    torch.testing.assert_close(net[1].running_mean, sum(x.mean(0) for x in h) / 3)
    torch.testing.assert_close(net[1].running_var, sum(x.var(0) for x in h) / 3)
    assert int(net[1].num_batches_tracked) == 3 and net[1].momentum == 0.1
    assert torch.equal(net[2].running_mean, frozen)  # a layer kept in eval mode: untouched
    assert not net.training  # the mode it had


def test_averaging_leaves_the_training_unchanged(scene, tmp_path):
    """The statistics' pass (at every validation here) draws nothing from the
    generators that training uses: the trained weights are those of a run without
    averaging."""
    train(tiny_config(scene, tmp_path / "plain", "orgposenet", RANDOM + ["epochs=3"]))
    train(tiny_config(scene, tmp_path / "avg", "orgposenet",
                      RANDOM + ["epochs=3", "optim.average_from=0", "val_every=1"]))
    plain = load_checkpoint(tmp_path / "plain" / "checkpoints" / "last.pt")
    averaged = load_checkpoint(tmp_path / "avg" / "checkpoints" / "last.pt")
    assert_same_state(averaged["trained_model"], plain["model"])
    assert averaged["average_count"] == 3


def _epoch_end_states(trainer):
    """Hook recording the trained model's state after the last step of each epoch."""
    states = []

    def hook(epoch, step):
        if step == trainer.steps_per_epoch:
            states.append({k: v.clone() for k, v in trainer.model.state_dict().items()})
    return states, hook


def test_checkpoint_holds_the_average_of_the_last_epochs(scene, tmp_path):
    cfg = tiny_config(scene, tmp_path, "orgposenet",
                      ["epochs=4", "optim.average_from=2", "val_every=1"])
    trainer = Trainer(cfg)
    states, trainer.on_step = _epoch_end_states(trainer)
    trainer.fit()
    state = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert state["average_count"] == 2
    assert_same_state(state["trained_model"], states[-1])
    stats = [k for k in states[-1] if k.endswith(("running_mean", "running_var"))]
    assert stats
    for k, v in state["model"].items():
        if v.is_floating_point() and k not in stats:
            torch.testing.assert_close(v, (states[2][k] + states[3][k]) / 2)
    # the BatchNorm statistics are recomputed for the averaged weights: neither the
    # trained model's nor the average of its statistics
    for k in stats:
        assert not torch.allclose(state["model"][k], states[-1][k]), k
        assert not torch.allclose(state["model"][k], (states[2][k] + states[3][k]) / 2), k
    # evaluation reads the average, and it is what the last validation measured
    from org_pyg.experiments.evaluate import evaluate

    ev = evaluate(cfg, tmp_path / "checkpoints" / "last.pt", split=cfg.dataset.val_split,
                  progress=False)
    assert ev.overall.median_translation == pytest.approx(state["val"]["median_translation"])


def test_epochs_before_the_average_save_the_trained_model(scene, tmp_path):
    train(tiny_config(scene, tmp_path / "off", "orgonly", ["epochs=2"]))
    plain = load_checkpoint(tmp_path / "off" / "checkpoints" / "last.pt")
    assert "trained_model" not in plain and "average_count" not in plain
    # with averaging set but not yet begun (interrupted in its first epoch), likewise
    def interrupt(epoch, step):
        raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted) as e:
        train(tiny_config(scene, tmp_path / "on", "orgonly", ["epochs=2",
                                                              "optim.average_from=1"]),
              on_step=interrupt)
    early = load_checkpoint(e.value.checkpoint)
    assert "trained_model" not in early and early["global_step"] == 1


def test_resume_continues_the_average_exactly(scene, tmp_path):
    extra = RANDOM + ["epochs=4", "optim.average_from=1", "val_every=0"]
    train(tiny_config(scene, tmp_path / "ref", "orgonly", extra))
    ref = load_checkpoint(tmp_path / "ref" / "checkpoints" / "last.pt")

    def interrupt(epoch, step):  # mid-epoch, after two epochs were averaged
        if (epoch, step) == (2, 2):
            raise KeyboardInterrupt

    run = tmp_path / "cut"
    with pytest.raises(TrainingInterrupted):
        train(tiny_config(scene, run, "orgonly", extra), on_step=interrupt)
    mid = load_checkpoint(run / "checkpoints" / "last.pt")
    assert mid["average_count"] == 1 and mid["epoch"] == 2
    train(tiny_config(scene, run, "orgonly", extra), resume=True)
    got = load_checkpoint(run / "checkpoints" / "last.pt")
    assert got["average_count"] == ref["average_count"] == 3
    assert_same_state(got["model"], ref["model"])
    assert_same_state(got["trained_model"], ref["trained_model"])


def test_resume_refuses_a_bad_average_count(scene, tmp_path):
    extra = ["epochs=3", "optim.average_from=0", "val_every=0"]
    train(tiny_config(scene, tmp_path, "orgonly", extra[1:] + ["epochs=2"]))
    path = tmp_path / "checkpoints" / "last.pt"
    state = load_checkpoint(path)
    state["average_count"] = "two"
    save_checkpoint(state, path)
    with pytest.raises(CheckpointError, match="average_count"):
        Trainer(tiny_config(scene, tmp_path, "orgonly", extra), resume=True)


@pytest.mark.parametrize("value", ["-1", "2"])
def test_average_from_must_leave_an_epoch_to_average(scene, tmp_path, value):
    with pytest.raises(ConfigError, match="optim.average_from"):
        tiny_config(scene, tmp_path, "orgonly", ["epochs=2", f"optim.average_from={value}"])
