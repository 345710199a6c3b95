"""`log.tensorboard`: off by default, an error naming the key without tensorboard,
and scalars written through the SummaryWriter when it is on."""
import sys
import types

import pytest

from org_pyg.cli import main
from org_pyg.train.config import ConfigError, load_config
from org_pyg.train.engine import train
from tests.train.helpers import tiny_config


class FakeWriter:
    """Stands in for torch.utils.tensorboard.SummaryWriter and records its calls."""

    instances = []

    def __init__(self, log_dir):
        self.log_dir, self.scalars, self.closed = log_dir, [], False
        FakeWriter.instances.append(self)

    def add_scalar(self, tag, value, step):
        self.scalars.append((tag, value, step))

    def flush(self):
        pass

    def close(self):
        self.closed = True


def test_tensorboard_is_off_by_default():
    assert load_config(None, []).log.tensorboard is False
    assert load_config(None, ["log.tensorboard=true"]).log.tensorboard is True


def test_tensorboard_without_the_package_is_an_error_naming_the_key(scene, tmp_path,
                                                                  monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # import fails
    cfg = tiny_config(scene, tmp_path / "run", "orgonly", ["epochs=1", "log.tensorboard=true"])
    with pytest.raises(ConfigError, match=r"log\.tensorboard.*tensorboard package"):
        train(cfg)
    # the command prints it as an input error
    rc = main(["train", "--set", f"dataset.root={scene}", "--set", "dataset.scene=chess",
               "--set", f"output={tmp_path / 'cli'}", "--set", "log.tensorboard=true",
               "--set", "model.name=orgonly", "--set", "progress=false"])
    assert rc == 1
    assert "org-pyg train: error: log.tensorboard: true needs the tensorboard package" in \
        capsys.readouterr().err
    # off (the default), the same run trains without it
    train(tiny_config(scene, tmp_path / "off", "orgonly", ["epochs=1", "val_every=0"]))
    assert not (tmp_path / "off" / "tb").exists()


def test_tensorboard_on_writes_scalars(scene, tmp_path, monkeypatch):
    FakeWriter.instances.clear()
    module = types.ModuleType("torch.utils.tensorboard")
    module.SummaryWriter = FakeWriter
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", module)
    cfg = tiny_config(scene, tmp_path / "run", "orgonly", ["epochs=1", "log.tensorboard=true"])
    train(cfg)
    (writer,) = FakeWriter.instances
    assert writer.log_dir == str(tmp_path / "run" / "tb") and writer.closed
    tags = {tag for tag, _, _ in writer.scalars}
    assert {"step/loss", "epoch/loss", "val/median_translation"} <= tags
