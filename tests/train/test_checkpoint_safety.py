"""Loading a file runs no code, and a well-formed file of the wrong content is one
line naming the file and the key: through `load_checkpoint`, `org-pyg eval`,
`org-pyg train --resume`, `model.graph_weights`, backbone and detector weights, and
the ablation runner. Old (version 1) checkpoints are refused with the way to
upgrade a trusted one."""
import hashlib
import io
import json
import os

import numpy as np
import pytest
import torch

from org_pyg.cli import main
from org_pyg.train.checkpoint import (CheckpointError, load_checkpoint, save_checkpoint,
                                      upgrade_checkpoint)
from org_pyg.train.config import dump_config
from org_pyg.train.engine import Trainer, train

from .helpers import make_scene, tiny_config


class Payload:
    """Unpickling this creates ``marker``: the stand-in for any code a file could run."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return open, (self.marker, "w")


def container(path, obj, version=2):
    """``obj`` in the checkpoint container, with a valid header and digest (what a
    crafted file looks like: the digest guards against corruption, not intent)."""
    buf = io.BytesIO()
    torch.save(obj, buf)
    payload = buf.getvalue()
    header = json.dumps({"version": version, "size": len(payload),
                         "sha256": hashlib.sha256(payload).hexdigest()})
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"org_pyg-checkpoint " + header.encode() + b"\n" + payload)
    return path


def one_error_line(capsys, command):
    err = capsys.readouterr().err
    assert err.startswith(f"org-pyg {command}: error:"), err
    assert "Traceback" not in err and err.count("\n") == 1, err
    return err


def trained_run(tmp_path):
    """A trained tiny ORGOnly run: ``(config file, config, checkpoint)``."""
    root = tmp_path / "data"
    make_scene(root)
    cfg = tiny_config(root, tmp_path / "run", model="orgonly", overrides=["epochs=1"])
    result = train(cfg)
    path = tmp_path / "cfg.yaml"
    path.write_text(dump_config(cfg))
    return path, cfg, result["checkpoint"]


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One run that the tests read and never change."""
    return trained_run(tmp_path_factory.mktemp("safety"))


@pytest.fixture
def own_run(tmp_path):
    """A run of the test's own, to change."""
    return trained_run(tmp_path)


# --------------------------------------------------------------------------- no code runs
def test_load_checkpoint_refuses_a_payload_that_would_run_code(tmp_path):
    marker = tmp_path / "marker"
    bad = container(tmp_path / "shared.pt", {"model": Payload(marker)})
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(bad)
    assert not marker.exists()
    msg = str(e.value)
    assert str(bad) in msg and "not allowed" in msg and "nothing in it was run" in msg
    assert "(io.open)" in msg and "\n" not in msg


def test_eval_resume_and_graph_weights_run_no_code(run, tmp_path, capsys):
    config, cfg, _ = run
    marker = tmp_path / "marker"
    bad = container(tmp_path / "evil" / "checkpoints" / "last.pt", {"model": Payload(marker)})
    assert main(["eval", "--config", str(config), "--checkpoint", str(bad)]) == 1
    assert "not allowed" in one_error_line(capsys, "eval")
    assert main(["train", "--config", str(config), "--resume", str(bad)]) == 1
    assert "not allowed" in one_error_line(capsys, "train")
    new = tmp_path / "new.yaml"
    graph = tiny_config(cfg.dataset.root, tmp_path / "run2", "orgposenet",
                        ["epochs=1", f"model.graph_weights={bad}"])
    new.write_text(dump_config(graph))
    assert main(["train", "--config", str(new)]) == 1
    err = one_error_line(capsys, "train")
    assert "model.graph_weights" in err and str(bad) in err
    assert not marker.exists()


def test_backbone_and_detector_weights_run_no_code(tmp_path, capsys):
    from org_pyg.detect import FCOSDetector
    from org_pyg.pose import PoseNet

    marker = tmp_path / "marker"
    bad = tmp_path / "weights.pth"
    torch.save({"conv1.weight": Payload(marker)}, bad)
    with pytest.raises(ValueError, match="weights.pth"):
        PoseNet(backbone="resnet18", backbone_weights=bad)
    with pytest.raises(ValueError, match="objects other than tensors"):
        FCOSDetector(bad)
    images = tmp_path / "images"
    images.mkdir()
    assert main(["detect", "--weights", str(bad), "--images", str(images),
                 "--out", str(tmp_path / "det")]) == 1
    assert "weights.pth" in one_error_line(capsys, "detect")
    assert not marker.exists()


@pytest.mark.slow
def test_the_ablation_runner_resumes_through_the_safe_loader(tmp_path):
    from org_pyg.experiments import ablate
    from tests.experiments.test_ablate import BASE, TINY

    marker = tmp_path / "marker"
    out = tmp_path / "abl"
    container(out / "cells" / "base" / "run" / "checkpoints" / "last.pt",
              {"model": Payload(marker)})
    with pytest.raises(CheckpointError, match="not allowed"):
        ablate.run_ablation(BASE, out, TINY + [f"dataset.root={tmp_path / 'scene'}"],
                            ["base"], quiet=True)
    assert not marker.exists()


def test_save_checkpoint_refuses_objects_the_loader_would_refuse(tmp_path):
    path = tmp_path / "last.pt"
    save_checkpoint({"epoch": 1}, path)
    with pytest.raises(CheckpointError, match="not allowed"):
        save_checkpoint({"epoch": 2, "array": np.zeros(3)}, path)
    assert load_checkpoint(path) == {"epoch": 1}  # nothing was replaced
    assert [p.name for p in tmp_path.iterdir()] == ["last.pt"]


def test_a_training_checkpoint_loads_with_the_weights_only_loader(run):
    state = torch.load(io.BytesIO(run[2].read_bytes().split(b"\n", 1)[1]), weights_only=True)
    assert state["rng"][0]["numpy"][0] == "MT19937" and state["global_step"] > 0


# --------------------------------------------------------------------------- old files
def old_style(state):
    """``state`` as version 1 stored it: NumPy's RNG state as the tuple NumPy gives."""
    old = dict(state)
    old["rng"] = [dict(r, numpy=np.random.get_state()) for r in state["rng"]]
    return old


def test_an_old_checkpoint_is_refused_then_upgraded_when_trusted(own_run, tmp_path, capsys):
    config, cfg, ckpt = own_run
    state = load_checkpoint(ckpt)
    container(ckpt, old_style(state), version=1)
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(ckpt)
    assert "checkpoint version 1" in str(e.value) and "--trust" in str(e.value)

    assert main(["checkpoint", "upgrade", str(ckpt)]) == 1
    assert "--trust" in one_error_line(capsys, "checkpoint")
    trusted = load_checkpoint(ckpt, trusted=True)  # the documented unsafe way
    assert isinstance(trusted["rng"][0]["numpy"][1], torch.Tensor)

    before = ckpt.read_bytes()
    assert main(["checkpoint", "upgrade", str(ckpt), "--trust"]) == 0
    assert ckpt.with_name("last.v1.pt").read_bytes() == before  # the original is kept
    upgraded = load_checkpoint(ckpt)
    assert upgraded["global_step"] == state["global_step"]
    assert torch.equal(upgraded["model"]["head.fc_t.weight"],
                       state["model"]["head.fc_t.weight"])
    assert main(["checkpoint", "upgrade", str(ckpt), "--trust"]) == 0
    assert "nothing to do" in capsys.readouterr().out
    # the upgraded file continues the run
    more = tiny_config(cfg.dataset.root, cfg.output, "orgonly", ["epochs=2"])
    assert train(more, resume=True)["epochs"] == 2


def test_upgrade_refuses_without_trust_from_python(tmp_path):
    path = container(tmp_path / "old.pt", {"numpy": np.zeros(2)}, version=1)
    with pytest.raises(CheckpointError, match="trust"):
        upgrade_checkpoint(path)
    out = upgrade_checkpoint(path, trust=True, out=tmp_path / "new.pt")
    assert torch.equal(load_checkpoint(out)["numpy"], torch.zeros(2, dtype=torch.float64))


# --------------------------------------------------------------------------- wrong content
def test_a_payload_that_is_not_a_dict_is_one_line(run, tmp_path, capsys):
    config = run[0]
    five = container(tmp_path / "five.pt", 5)
    with pytest.raises(CheckpointError, match="payload is a int"):
        load_checkpoint(five)
    for command in (["eval", "--checkpoint"], ["train", "--resume"]):
        assert main([command[0], "--config", str(config), command[1], str(five)]) == 1
        err = one_error_line(capsys, command[0])
        assert "five.pt" in err and "not a dict" in err


@pytest.mark.parametrize("change, key", [
    (lambda s: s.pop("optimizer"), "optimizer"),
    (lambda s: s.update(epoch="3"), "epoch"),
    (lambda s: s["model"].update({"head.fc_t.weight": torch.zeros(7, 7)}), "model"),
    (lambda s: s["model"].update({"extra": [1, 2]}), "model"),
    (lambda s: s.update(rng=[{"python": 1}]), "rng"),
    (lambda s: s["optimizer"].update(param_groups=[]), "optimizer"),
])
def test_a_wrong_training_state_on_resume_is_one_line_naming_the_key(run, tmp_path, capsys,
                                                                     change, key):
    config, _, ckpt = run
    state = load_checkpoint(ckpt)
    change(state)
    bad = container(tmp_path / "bad.pt", state)
    assert main(["train", "--config", str(config), "--resume", str(bad)]) == 1
    err = one_error_line(capsys, "train")
    assert "bad.pt" in err and repr(key) in err, err


@pytest.mark.parametrize("change, expect", [
    (lambda s: s.pop("model"), "'model' is missing"),
    (lambda s: s["model"].update({"head.fc_t.weight": torch.zeros(7, 7)}), "'model'"),
    (lambda s: s["architecture"].update(name="nosuchnet"), "nosuchnet"),
    (lambda s: s.update(architecture=[1]), "'architecture'"),
])
def test_a_wrong_state_on_eval_is_one_line(run, tmp_path, capsys, change, expect):
    config, _, ckpt = run
    state = load_checkpoint(ckpt)
    change(state)
    bad = container(tmp_path / "bad.pt", state)
    assert main(["eval", "--config", str(config), "--checkpoint", str(bad)]) == 1
    err = one_error_line(capsys, "eval")
    assert "bad.pt" in err and expect in err, err


# --------------------------------------------------------------------------- run folder
def test_metrics_are_fsynced_with_each_checkpoint(tmp_path, monkeypatch):
    root = tmp_path / "data"
    make_scene(root)
    cfg = tiny_config(root, tmp_path / "run", "orgonly", ["epochs=2", "checkpoint_every=1"])
    synced = []
    real = os.fsync

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}") if os.path.exists("/proc/self/fd")
                      else fd)
        return real(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    train(cfg)
    log = str(tmp_path / "run" / "metrics.jsonl")
    assert synced.count(log) == 2  # once per checkpoint, after its log line


def test_stray_temporaries_are_removed_when_the_run_starts_again(tmp_path):
    root = tmp_path / "data"
    make_scene(root)
    cfg = tiny_config(root, tmp_path / "run", "orgonly", ["epochs=1"])
    train(cfg)
    run_dir = tmp_path / "run"
    stray = [run_dir / "checkpoints" / ".last.pt.0a1b2c3d.tmp",
             run_dir / "checkpoints" / ".prev.pt.link.tmp", run_dir / ".config.yaml.deadbeef.tmp"]
    for p in stray:
        p.write_bytes(b"half a file")
    mine = run_dir / ".notes.tmp"  # not a name the writers use
    mine.write_text("keep")
    Trainer(tiny_config(root, run_dir, "orgonly", ["epochs=2"]), resume=True)
    assert not any(p.exists() for p in stray) and mine.read_text() == "keep"


def test_a_worker_error_reaches_the_user_as_its_own_line(tmp_path, capsys):
    root = tmp_path / "data"
    scene = make_scene(root)
    cfg = tiny_config(root, tmp_path / "run", "orgonly", ["num_workers=1"])
    config = tmp_path / "cfg.yaml"
    config.write_text(dump_config(cfg))
    image = sorted((scene / "seq-02").glob("*.color.png"))[0]
    image.write_bytes(b"not a png")  # read by a worker, not when the dataset is built
    assert main(["train", "--config", str(config)]) == 1
    err = one_error_line(capsys, "train")
    assert image.name in err and "DataLoader worker" not in err


@pytest.mark.slow
def test_the_demo_loads_backbone_weights_through_the_safe_loader(tmp_path, capsys):
    marker = tmp_path / "marker"
    bad = tmp_path / "weights.pth"
    torch.save({"conv1.weight": Payload(marker)}, bad)
    rc = main(["demo", "--preset", "tiny", "--epochs", "1", "--models", "posenet",
               "--out", str(tmp_path / "demo"), "--data-root", str(tmp_path / "scene"),
               "--backbone-weights", str(bad), "--no-progress"])
    assert rc == 1 and not marker.exists()
    # PoseNet alone reads no graph: no detector is trained before the weights fail
    assert not list((tmp_path / "scene").rglob("detector.pt"))
    assert "weights.pth" in one_error_line(capsys, "demo")


@pytest.mark.parametrize("header", [b'{"version": 2, "size": Infinity, "sha256": "00"}',
                                    b'[2, 3]', b'"text"', b'{"version": 2}', b'\xff\xfe'])
def test_a_damaged_header_is_one_line(tmp_path, header):
    path = tmp_path / "last.pt"
    path.write_bytes(b"org_pyg-checkpoint " + header + b"\n" + b"payload")
    with pytest.raises(CheckpointError) as e:
        load_checkpoint(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)
