"""A user's earlier run is never replaced or mixed with a second one: training into
a folder that holds a run needs --resume or --overwrite, an evaluation writes beside
its checkpoint, and a configuration of another network is refused with one line."""
import json

import pytest
import yaml

from org_pyg.cli import main
from org_pyg.experiments.evaluate import evaluate
from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.train.config import dump_config, load_config
from org_pyg.train.runs import RunExistsError, check_resume, config_for_checkpoint
from org_pyg.train.engine import train
from tests.train.helpers import make_scene, tiny_config


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    make_scene(root)
    return root


def write(cfg, path):
    path.write_text(dump_config(cfg))
    return str(path)


def events(run):
    return [json.loads(line)["event"] for line in (run / "metrics.jsonl").open()]


def test_training_into_a_run_needs_resume_or_overwrite(scene, tmp_path, capsys):
    run = tmp_path / "run"
    config = write(tiny_config(scene, run, "orgonly", ["epochs=1", "val_every=0"]),
                   tmp_path / "a.yaml")
    assert main(["train", "--config", config]) == 0
    first = (run / "metrics.jsonl").read_text()
    weights = load_checkpoint(run / "checkpoints" / "last.pt")["global_step"]
    capsys.readouterr()

    assert main(["train", "--config", config]) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg train: error:") and "--resume" in err and "--overwrite" in err
    assert "Traceback" not in err and str(run) in err
    assert (run / "metrics.jsonl").read_text() == first  # nothing appended, nothing rotated
    assert not (run / "checkpoints" / "prev.pt").exists()
    assert load_checkpoint(run / "checkpoints" / "last.pt")["global_step"] == weights

    assert main(["train", "--config", config, "--overwrite"]) == 0
    assert events(run).count("start") == 1  # the old run's log is gone, not appended to
    assert main(["train", "--config", config, "--resume", "--overwrite"]) == 2
    with pytest.raises(RunExistsError):  # the library refuses too
        train(load_config(config))


def test_eval_writes_beside_its_checkpoint(scene, tmp_path):
    run = tmp_path / "run"
    cfg = tiny_config(scene, run, "orgonly", ["epochs=1", "val_every=0"])
    train(cfg)
    other = tiny_config(scene, tmp_path / "another", "orgonly", ["eval.plot=false"])
    evaluation = evaluate(other, run, split="test", progress=False)
    assert evaluation.paths["metrics"] == run / "eval-test" / "metrics.json"
    assert not (tmp_path / "another").exists()


def test_a_config_of_another_network_is_one_line(scene, tmp_path, capsys):
    run = tmp_path / "run"
    train(tiny_config(scene, run, "orgonly", ["epochs=1", "val_every=0"]))
    posenet = write(tiny_config(scene, tmp_path / "p", "posenet"), tmp_path / "p.yaml")
    assert main(["eval", "--config", posenet, "--checkpoint", str(run)]) == 1
    err = capsys.readouterr().err
    assert "checkpoint trained as orgonly; the config says posenet" in err
    assert "Traceback" not in err and "state_dict" not in err and len(err.splitlines()) == 1

    k3 = write(tiny_config(scene, run, "orgonly", ["model.org.k=3"]), tmp_path / "k.yaml")
    assert main(["eval", "--config", k3, "--checkpoint", str(run)]) == 1
    assert "model.org.k = 2; the config says 3" in capsys.readouterr().err


def test_eval_takes_the_architecture_the_config_leaves_out(scene, tmp_path):
    run = tmp_path / "run"
    trained = tiny_config(scene, run, "orgonly", ["epochs=1", "val_every=0"])
    train(trained)
    data = {"dataset": {"root": str(scene), "scene": "chess", "image_size": 32,
                        "pixel_stats": "imagenet"}, "eval": {"plot": False}}
    (tmp_path / "data_only.yaml").write_text(yaml.safe_dump(data))
    cfg = load_config(tmp_path / "data_only.yaml")
    assert cfg.model.org.k != trained.model.org.k  # the defaults differ from the run's
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    used = config_for_checkpoint(cfg, state, run)
    assert used.model.name == "orgonly" and used.model.org.k == trained.model.org.k
    assert used.model.kwargs == trained.model.kwargs
    evaluation = evaluate(cfg, run, split="test", progress=False)
    assert evaluation.info["model"] == "orgonly" and evaluation.frames == 4


def test_resume_refuses_another_architecture_and_records_other_changes(scene, tmp_path,
                                                                         capsys):
    run = tmp_path / "run"
    config = write(tiny_config(scene, run, "orgonly", ["epochs=1", "val_every=0"]),
                   tmp_path / "a.yaml")
    assert main(["train", "--config", config]) == 0
    original = (run / "config.yaml").read_text()
    capsys.readouterr()

    assert main(["train", "--config", config, "--set", "model.org.k=3", "--resume"]) == 1
    err = capsys.readouterr().err
    assert "cannot resume" in err and "model.org.k = 2; the config says 3" in err

    assert main(["train", "--config", config, "--set", "epochs=2", "--set", "batch_size=4",
                 "--resume"]) == 0
    err = capsys.readouterr().err
    assert "resuming with changed settings" in err and "batch_size 2 -> 4" in err
    assert (run / "config.yaml").read_text() == original  # the run's first settings
    resumed = [json.loads(line) for line in (run / "metrics.jsonl").open()
               if json.loads(line)["event"] == "resume"][0]
    assert resumed["changed"]["epochs"] == [1, 2]
    step = resumed["step"]
    assert "batch_size: 4" in (run / f"config.resume-{step}.yaml").read_text()

    assert main(["train", "--config", config, "--set", "epochs=2", "--set", "batch_size=4",
                 "--resume"]) == 0
    assert "nothing left to do" in capsys.readouterr().out
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    assert check_resume(load_config(config, ["epochs=2"]), state, run) == {
        "batch_size": (4, 2)}


def test_num_classes_auto_is_stored_and_reused(scene, tmp_path):
    run = tmp_path / "run"
    sets = ["epochs=1", "val_every=0", "model.org.class_encoding=embedding",
            "model.org.num_classes=auto"]
    train(tiny_config(scene, run, "orgonly", sets))
    state = load_checkpoint(run / "checkpoints" / "last.pt")
    counted = state["architecture"]["org"]["num_classes"]
    assert isinstance(counted, int) and counted >= 1
    used = config_for_checkpoint(tiny_config(scene, run, "orgonly", sets), state, run)
    assert used.model.org.num_classes == counted


def test_eval_of_a_corrupt_last_names_prev(scene, tmp_path, capsys):
    run = tmp_path / "run"
    config = write(tiny_config(scene, run, "orgonly", ["epochs=2", "val_every=0",
                                                       "checkpoint_every=1"]),
                   tmp_path / "a.yaml")
    assert main(["train", "--config", config]) == 0
    last = run / "checkpoints" / "last.pt"
    last.write_bytes(last.read_bytes()[:100])
    capsys.readouterr()
    assert main(["eval", "--config", config, "--checkpoint", str(run)]) == 1
    err = capsys.readouterr().err
    assert "prev.pt" in err and "--checkpoint" in err and "Traceback" not in err


@pytest.mark.parametrize("command", ["train", "train-detector"])
def test_both_trainers_refuse_resume_with_overwrite(command, tmp_path, capsys):
    assert main([command, "--resume", "--overwrite"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"org-pyg {command}: error: --resume continues a run")


@pytest.mark.parametrize("command", ["train", "train-detector"])
def test_both_trainers_say_how_to_resume_after_ctrl_c(command, monkeypatch, capsys, tmp_path):
    """One Ctrl-C saved a checkpoint: resume from it; a second one saved nothing."""
    from org_pyg.train import detector, engine
    from org_pyg.train.loop import TrainingAborted, TrainingInterrupted

    ckpt = tmp_path / "checkpoints" / "last.pt"
    args = [command, "--set", f"output={tmp_path / 'run'}"]
    if command == "train-detector":
        args += ["--images", str(tmp_path), "--annotations", str(tmp_path / "a.json")]
    module, name = (engine, "train") if command == "train" else (detector, "train_detector")
    for error, said in ((TrainingInterrupted(ckpt), f"interrupted; resume with --resume "
                                                     f"(checkpoint {ckpt})"),
                        (TrainingAborted(None), "aborted by a second Ctrl-C, nothing saved; "
                                                "no checkpoint was written yet")):
        def fail(*a, _error=error, **kw):
            raise _error
        monkeypatch.setattr(module, name, fail)
        assert main(args) == 130
        assert capsys.readouterr().err.strip() == f"org-pyg {command}: {said}"
