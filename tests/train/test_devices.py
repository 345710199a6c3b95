"""A device the machine does not have is one line, checked before anything loads."""
import pytest
import torch

from org_pyg._device import DeviceError, resolve_device
from org_pyg.cli import main
from org_pyg.train.config import ConfigError, dump_config, load_config

from .helpers import make_scene, tiny_config


@pytest.fixture
def no_accelerators(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)


def test_resolve_device(no_accelerators):
    assert resolve_device("auto") == resolve_device(None) == torch.device("cpu")
    assert resolve_device(" CPU ") == torch.device("cpu")
    for spec, text in (("cuda", "no CUDA device"), ("cuda:1", "no CUDA device"),
                       ("mps", "Metal"), ("gpu", "expected auto, cpu, cuda, cuda:N or mps")):
        with pytest.raises(DeviceError, match=text) as e:
            resolve_device(spec)
        assert repr(spec) in str(e.value) and "\n" not in str(e.value)


def test_config_names_the_device_choices():
    with pytest.raises(ConfigError, match="auto, cpu, cuda, cuda:N or mps"):
        load_config(None, ["device=tpu"])
    assert load_config(None, ["device=mps"]).device == "mps"


@pytest.mark.parametrize("device", ["cuda", "mps"])
def test_train_eval_detect_report_a_missing_device_in_one_line(tmp_path, capsys, device,
                                                               no_accelerators):
    root = tmp_path / "data"
    make_scene(root)
    cfg = tiny_config(root, tmp_path / "run", "orgonly", [f"device={device}"])
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(cfg))
    runs = {"train": ["train", "--config", str(config)],
            "eval": ["eval", "--config", str(config)],
            "detect": ["detect", "--images", str(root), "--weights", str(tmp_path / "w.pth"),
                       "--device", device]}
    for command, argv in runs.items():
        assert main(argv) == 1
        err = capsys.readouterr().err
        assert err.startswith(f"org-pyg {command}: error:") and err.count("\n") == 1, err
        assert repr(device) in err and "Traceback" not in err
    assert not (tmp_path / "run").exists()  # nothing was started
