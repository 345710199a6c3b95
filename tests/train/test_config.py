"""Configuration files: defaults, strict keys, typed overrides (the shipped configs:
tests/test_configs.py)."""
import re

import pytest
import yaml

from org_pyg.train.config import (ConfigError, TrainConfig, apply_overrides,
                                  config_from_dict, dump_config, load_config)


def test_defaults_are_the_papers():
    cfg = load_config(None)
    assert cfg.epochs == 600 and cfg.batch_size == 64
    assert cfg.optim.lr == 1e-3 and cfg.optim.backbone_lr == 1e-4
    assert cfg.optim.weight_decay == 5e-4
    assert cfg.optim.milestones == [300] and cfg.optim.lr_gamma == 0.1
    assert cfg.optim.decay_groups == ["head", "loss"]
    assert (cfg.loss.beta, cfg.loss.gamma) == (0.0, -3.0)
    assert (cfg.tuples.steps, cfg.tuples.skip) == (3, 10)
    assert cfg.dataset.image_size == 256


def test_every_field_has_a_comment():
    import dataclasses

    def walk(obj):
        for f in dataclasses.fields(obj):
            assert f.metadata.get("help"), f"{type(obj).__name__}.{f.name} has no comment"
            v = getattr(obj, f.name)
            if dataclasses.is_dataclass(v):
                walk(v)

    walk(TrainConfig())


def test_unknown_key_names_key_and_file(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("epochs: 3\noptim:\n  lr: 0.1\n  learning_rate: 0.2\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert "optim.learning_rate" in str(e.value) and str(p) in str(e.value)
    p.write_text("epoch: 3\n")
    with pytest.raises(ConfigError, match="'epoch'"):
        load_config(p)


def test_wrong_type_names_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("batch_size: many\n")
    with pytest.raises(ConfigError, match=r"batch_size: expected an int, got 'many'"):
        load_config(p)
    p.write_text("dataset:\n  drop_classes: person\n")
    with pytest.raises(ConfigError, match="dataset.drop_classes"):
        load_config(p)


def test_yaml_values_are_typed(tmp_path):
    p = tmp_path / "ok.yaml"
    p.write_text("optim:\n  lr: 1e-3\n  milestones: [10, 20]\nepochs: 30.0\n"
                 "model:\n  name: posenet\n  kwargs: {backbone: resnet18}\n")
    cfg = load_config(p)
    assert cfg.optim.lr == 1e-3 and isinstance(cfg.optim.lr, float)  # YAML reads '1e-3' as str
    assert cfg.optim.milestones == [10, 20] and cfg.epochs == 30 and isinstance(cfg.epochs, int)
    assert cfg.model.kwargs == {"backbone": "resnet18"}


def test_set_overrides_are_typed():
    cfg = load_config(None, ["epochs=7", "optim.lr=5e-4", "progress=no", "dataset.scene=01",
                             "dataset.max_objects=12", "optim.milestones=[3, 5]",
                             "model.kwargs.backbone=resnet18", "model.org.k=3",
                             "model.org.channels=[8, 8]", "model.org.num_classes=7",
                             "model.org.dynamic=no", "optim.grad_clip=null"])
    assert cfg.epochs == 7 and cfg.optim.lr == 5e-4 and cfg.progress is False
    assert cfg.dataset.scene == "01"  # strings stay verbatim
    assert cfg.dataset.max_objects == 12 and cfg.optim.milestones == [3, 5]
    assert cfg.model.kwargs == {"backbone": "resnet18"}
    assert cfg.model.org.k == 3 and cfg.model.org.channels == [8, 8]
    assert cfg.model.org.num_classes == 7 and cfg.model.org.dynamic is False
    assert cfg.optim.grad_clip is None
    cfg = apply_overrides(cfg, ["dataset.max_objects=none"])
    assert cfg.dataset.max_objects is None


@pytest.mark.parametrize("override, match", [
    ("epochs=ten", "epochs=ten: expected an int"),
    ("optim.lrr=1", "unknown key 'lrr'"),
    ("nosuch.key=1", "unknown key 'nosuch'"),
    ("optim=1", "is a section"),
    ("epochs", "expected key.sub=value"),
    ("progress=maybe", "expected a bool"),
    ("batch_size=0", "batch_size: expected >= 1"),
    ("model.name=resnet", "model.name"),
])
def test_bad_overrides(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(None, [override])


def test_dump_round_trips():
    cfg = load_config(None, ["model.kwargs.backbone=resnet18", "optim.milestones=[1,2]",
                             "dataset.keep_classes=[chair]"])
    text = dump_config(cfg)
    assert "# posenet | mapnet" in text  # comments are written
    again = config_from_dict(yaml.safe_load(text))
    assert again == cfg


@pytest.mark.parametrize("key, value, new", [
    ("k", "3", "model.org.k"), ("org_layers", "2", "model.org.layers"),
    ("org_channels", "[8, 8]", "model.org.channels"), ("aggr", "sum", "model.org.aggr"),
    ("dynamic", "false", "model.org.dynamic"), ("in_channels", "5", "model.org.in_channels"),
    ("fuse_channels", "8", "model.org.fuse_channels"),
    ("graph_channels", "8", "model.org.out_channels"),
    ("org_kwargs.class_encoding", "onehot", "model.org.class_encoding"),
    ("org_kwargs.loop", "false", "model.org.loop"),
])
def test_old_org_spellings_name_the_new_key(tmp_path, key, value, new):
    old = f"model.kwargs.{key}"
    msg = f"{old}: moved to {new}"
    with pytest.raises(ConfigError, match="^" + re.escape(f"--set {old}={value}: {msg}")):
        load_config("synthetic/orgposenet", [f"{old}={value}"])
    p = tmp_path / "old.yaml"
    inner = f"{{{key.split('.')[1]}: {value}}}" if "." in key else value
    p.write_text(f"model:\n  name: orgonly\n  kwargs:\n    {key.split('.')[0]}: {inner}\n")
    with pytest.raises(ConfigError, match="^" + re.escape(f"{p}: {msg}")):
        load_config(p)


def test_a_bad_org_value_names_the_file_and_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("model:\n  name: orgonly\n  org:\n    layers: 2\n    k: 0\n")
    with pytest.raises(ConfigError, match=f"^{p}: model\\.org\\.k: expected an int >= 1, "
                                          f"got 0$"):
        load_config(p)
    p.write_text("model:\n  org:\n    kk: 3\n")
    with pytest.raises(ConfigError, match=r"unknown key 'model\.org\.kk'.*ORGConfig"):
        load_config(p)
    p.write_text("model:\n  org:\n    k: three\n")
    with pytest.raises(ConfigError, match=r"model\.org\.k: expected an int, got 'three'"):
        load_config(p)
    with pytest.raises(ConfigError, match=r"model\.org\.aggr: expected one of"):
        load_config(None, ["model.org.aggr=min"])
    # the image-only models take no ORG settings, unless they are the defaults
    p.write_text("model:\n  name: posenet\n  org: {k: 3}\n")
    with pytest.raises(ConfigError, match=f"^{p}: model\\.org: model 'posenet' takes no "
                                          f"graphs"):
        load_config(p)
    assert load_config(None, ["model.name=mapnet", "model.org.layers=4"]).model.org.layers == 4


def test_model_org_is_set_whole_or_by_key():
    cfg = load_config("synthetic/orgposenet")
    assert (cfg.model.org.layers, cfg.model.org.k) == (4, 5) and "k" not in cfg.model.kwargs
    cfg = apply_overrides(cfg, ["model.org={k: 3, class_encoding: onehot, num_classes: auto}"])
    assert (cfg.model.org.layers, cfg.model.org.k, cfg.model.org.num_classes) == (None, 3, "auto")
    cfg = apply_overrides(cfg, ["model.org={}"])
    assert cfg.model.org.is_default() and cfg.model.org.k == 5
    with pytest.raises(ConfigError, match="is a section"):
        apply_overrides(cfg, ["model.org=3"])


def test_an_org_run_config_round_trips(tmp_path):
    """A checkpoint stores config_to_dict; its config.yaml is dump_config."""
    from org_pyg.train.config import config_to_dict

    cfg = load_config("synthetic/orgonly", ["model.org.k=3", "model.org.channels=[8, 16]",
                                            "model.org.class_encoding=embedding",
                                            "model.org.num_classes=auto"])
    assert config_from_dict(yaml.safe_load(dump_config(cfg))) == cfg
    data = config_to_dict(cfg)
    assert data["model"]["org"]["k"] == 3 and data["model"]["org"]["num_classes"] == "auto"
    assert config_from_dict(yaml.safe_load(yaml.safe_dump(data))) == cfg


def test_missing_file():
    with pytest.raises(FileNotFoundError, match="nosuch.yaml"):
        load_config("nosuch.yaml")


# --------------------------------------------------------------------------- messages:
# a bad --set value is blamed on --set, numeric ranges and detections name the field
def test_a_bad_set_value_is_attributed_to_set_not_the_file(tmp_path):
    p = tmp_path / "run.yaml"
    p.write_text("epochs: 3\noptim:\n  lr: 1e-3\n")
    for override, rest in [("optim.lr=abc", "expected a number, got 'abc'"),
                           ("optim.lr=-1", "optim.lr: expected >= 0, got -1.0")]:
        with pytest.raises(ConfigError) as e:
            load_config(p, [override])
        msg = str(e.value)
        assert msg == f"--set {override}: {rest}"
        assert str(p) not in msg
    # among several overrides, the one that set the key; a section set whole counts
    with pytest.raises(ConfigError) as e:
        load_config(p, ["epochs=2", "optim.weight_decay=-0.5", "batch_size=4"])
    assert str(e.value).startswith("--set optim.weight_decay=-0.5: optim.weight_decay: ")
    with pytest.raises(ConfigError) as e:
        load_config(p, ["model.org={k: 0}"])
    assert str(e.value) == "--set model.org={k: 0}: model.org.k: expected an int >= 1, got 0"
    # a value the file gave is still the file's
    p.write_text("optim:\n  lr: -1\n")
    with pytest.raises(ConfigError) as e:
        load_config(p, ["epochs=2"])
    assert str(e.value) == f"{p}: optim.lr: expected >= 0, got -1.0"


@pytest.mark.parametrize("override, message", [
    ("optim.lr=-1", "optim.lr: expected >= 0, got -1.0"),
    ("optim.backbone_lr=-1e-4", "optim.backbone_lr: expected >= 0, got -0.0001"),
    ("optim.weight_decay=-1", "optim.weight_decay: expected >= 0, got -1.0"),
    ("optim.eps=0", "optim.eps: expected > 0, got 0.0"),
    ("optim.betas=[0.9, 1.5]", "optim.betas: expected two numbers in [0, 1), got [0.9, 1.5]"),
    ("optim.lr_gamma=0", "optim.lr_gamma: expected > 0, got 0.0"),
    ("optim.milestones=[10, -3]", "optim.milestones: expected epochs >= 0, got [10, -3]"),
    ("optim.grad_clip=0", "optim.grad_clip: expected null or > 0, got 0.0"),
    ("loss.rotation_weight=-1", "loss.rotation_weight: expected >= 0, got -1.0"),
    ("dataset.max_objects=-1", "dataset.max_objects: expected null or >= 0, got -1"),
    ("epochs=-1", "epochs: expected >= 0, got -1"),
    ("batch_size=0", "batch_size: expected >= 1, got 0"),
    ("eval.keep_ratio=1.5", "eval.keep_ratio: expected in [0, 1], got 1.5"),
    ("augment.keep_ratio=-0.1", "augment.keep_ratio: expected in [0, 1], got -0.1"),
    ("augment.false_ratio=-0.5", "augment.false_ratio: expected finite and >= 0, got -0.5"),
    ("augment.false_ratio=inf", "augment.false_ratio: expected finite and >= 0, got inf"),
    ("augment.blur=inf", "augment.blur: expected finite and >= 0, got inf"),
    ("augment.false_score=high", "augment.false_score: expected copy or low, got 'high'"),
    ("augment.score_drop=1.5", "augment.score_drop: expected in [0, 1], got 1.5"),
    ("augment.keep_ratio_min=1.5", "augment.keep_ratio_min: expected null or in [0, "
                                   "augment.keep_ratio], got 1.5"),
    ("augment.hue=0.6", "augment.hue: expected in [0, 0.5], got 0.6"),
    ("augment.color_cast=1", "augment.color_cast: expected in [0, 1), got 1.0"),
    ("augment.box_jitter=-1", "augment.box_jitter: expected finite and >= 0, got -1.0"),
])
def test_numeric_ranges_name_the_field(override, message):
    with pytest.raises(ConfigError) as e:
        load_config(None, [override])
    assert str(e.value) == f"--set {override}: {message}"


def test_numeric_edge_values_are_accepted():
    cfg = load_config(None, ["optim.lr=0", "optim.backbone_lr=0", "optim.weight_decay=0",
                             "optim.milestones=[]", "optim.grad_clip=1", "epochs=0",
                             "dataset.max_objects=0", "eval.keep_ratio=0"])
    assert cfg.optim.lr == 0.0 and cfg.optim.backbone_lr == 0.0 and cfg.epochs == 0


def test_a_bad_detections_value_names_the_key_and_dataset(tmp_path):
    with pytest.raises(ConfigError) as e:
        load_config(None, ["dataset.detections=sometimes"])
    assert str(e.value) == ("--set dataset.detections=sometimes: dataset.detections: "
                            "expected one of optional | required | none, got 'sometimes' "
                            "(dataset 7scenes)")
    with pytest.raises(ConfigError, match=re.escape(
            "expected one of optional | required | none | instances, got 'masks' "
            "(dataset rio10)")):
        load_config(None, ["dataset.name=rio10", "dataset.detections=masks"])
    with pytest.raises(ConfigError, match=re.escape("got 'instances' (dataset 7scenes)")):
        load_config(None, ["dataset.detections=instances"])
    assert load_config(None, ["dataset.name=rio10",
                              "dataset.detections=instances"]).dataset.detections == "instances"
    p = tmp_path / "bad.yaml"
    p.write_text("dataset:\n  name: robotcar\n  detections: sometimes\n")
    with pytest.raises(ConfigError) as e:
        load_config(p)
    assert str(e.value) == (f"{p}: dataset.detections: expected one of optional | required | "
                            f"none, got 'sometimes' (dataset robotcar)")


def test_the_config_detection_modes_are_the_datasets():
    from org_pyg.data.datasets import DATASETS
    from org_pyg.data.datasets.common import DETECTION_MODES
    from org_pyg.train.config import detection_modes

    for name, cls in DATASETS.items():
        assert detection_modes(name) == DETECTION_MODES + cls.extra_detection_modes, name


def test_the_keys_a_user_set_are_a_field_that_replace_keeps():
    import dataclasses

    from org_pyg.train.config import config_to_dict, dump_config, is_set, load_config

    cfg = load_config(None, ["model.name=orgposenet", "model.org.k=3"])
    assert cfg.given == {"model.name", "model.org.k"}
    assert is_set(cfg, "model.org.k") and not is_set(cfg, "optim.lr")
    copy = dataclasses.replace(cfg, epochs=3)
    assert copy.given == cfg.given and is_set(copy, "model.org.k")
    assert "given" not in config_to_dict(cfg)
    assert not [ln for ln in dump_config(cfg).splitlines() if ln.startswith("given")]
    with pytest.raises(ConfigError, match="unknown key 'given'"):
        load_config(None, ["given=[epochs]"])
