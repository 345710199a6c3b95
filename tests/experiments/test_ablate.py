"""`org-pyg ablate`: the grid derived from a base config, its class-encoding and
box-unit cells as plain config fields, and a run on the tiny synthetic scene that
writes the table, resumes, and leaves checkpoints `org-pyg eval` can read."""
import json
import re

import pytest
import torch
from org_pyg.cli import main
from org_pyg.experiments import ablate
from org_pyg.train.config import ConfigError, load_config

BASE = "synthetic/orgposenet"


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def names(cells):
    return [c.name for c in cells]


def by_name(cells):
    return {c.name: c for c in cells}


# --------------------------------------------------------------------------- grid
def test_default_grid_of_the_paper_config():
    cfg = load_config(BASE)
    cells = ablate.default_grid(cfg)
    assert names(cells) == ["base", "layers0", "layers1", "layers2", "layers3", "k3",
                            "aggr_sum", "static", "keep0.2", "keep0.6", "keep0.8",
                            "class_embedding", "pixel_boxes"]
    c = by_name(cells)
    assert c["base"].overrides == [] and c["base"].label == "4 (base)"
    assert ("Objects detected", "keep ratio = 1 (base)") in c["base"].extra_rows
    assert c["layers0"].overrides == ["model.name=posenet",
                                      "model.kwargs={backbone: resnet34, backbone_weights: null}"]
    assert c["layers0"].label == "0 (PoseNet)"
    assert c["layers2"].overrides == ["model.org.layers=2"]
    assert c["k3"].overrides == ["model.org.k=3"] and c["k3"].label == "k = 5 → 3"
    assert c["aggr_sum"].overrides == ["model.org.aggr=sum"]
    assert c["static"].overrides == ["model.org.dynamic=false"]
    assert c["keep0.6"].overrides == ["eval.keep_ratio=0.6"]
    assert c["class_embedding"].overrides == ["model.org.class_encoding=embedding",
                                              "model.org.num_classes=auto"]
    assert c["pixel_boxes"].overrides == ["dataset.box_units=pixels"]
    test_only = [x.name for x in cells if x.test_only]
    assert test_only == ["keep0.2", "keep0.6", "keep0.8"]
    # every cell's overrides resolve to a valid config
    for cell in cells:
        cfg = ablate.cell_config(BASE, [], cell)
        assert cfg.seed == 0
    cfg = ablate.cell_config(BASE, [], c["layers0"])
    assert cfg.model.name == "posenet" and cfg.model.kwargs == {"backbone": "resnet34",
                                                                "backbone_weights": None}
    cfg = ablate.cell_config(BASE, [], c["pixel_boxes"])
    assert cfg.dataset.box_units == "pixels" and cfg.model.org.class_encoding == "scalar"
    cfg = ablate.cell_config(BASE, [], c["k3"])
    assert cfg.model.org.k == 3 and cfg.model.org.layers == 4
    cfg = ablate.cell_config(BASE, [], c["class_embedding"])
    assert (cfg.model.org.class_encoding, cfg.model.org.num_classes) == ("embedding", "auto")
    assert cfg.dataset.box_units == "normalized"


def test_grid_follows_the_base_settings():
    cfg = load_config("synthetic/orgmapnet",
                      ["model.org.k=3", "model.org.layers=2", "model.org.aggr=sum",
                       "model.org.fuse_channels=64", "eval.keep_ratio=0.6"])
    c = by_name(ablate.default_grid(cfg))
    # the image-only network takes no ORG settings: the cell resets them
    assert c["layers0"].overrides[0] == "model.name=mapnet"
    assert c["layers0"].overrides[-1] == "model.org={}"
    assert ablate.cell_config("synthetic/orgmapnet", [], c["layers0"]).model.org.is_default()
    assert "layers2" not in c and c["base"].label == "2 (base)" and "layers4" in c
    assert c["k5"].overrides == ["model.org.k=5"]
    assert c["aggr_max"].overrides == ["model.org.aggr=max"]
    assert "keep0.6" not in c and c["keep1"].overrides == ["eval.keep_ratio=1"]
    # a base that already embeds classes / feeds pixels gets the opposite cells
    emb = load_config(BASE, ["model.org={class_encoding: onehot, num_classes: 9}",
                             "dataset.box_units=pixels"])
    c = by_name(ablate.default_grid(emb))
    assert c["class_scalar"].overrides == ["model.org.class_encoding=scalar"]
    assert c["class_scalar"].label == "onehot → scalar"
    assert c["normalized_boxes"].overrides == ["dataset.box_units=normalized"]
    assert "class_embedding" not in c and "pixel_boxes" not in c
    # a base with an explicit class count keeps it for the embedding cell
    c = by_name(ablate.default_grid(load_config(BASE, ["model.org.num_classes=12"])))
    assert c["class_embedding"].overrides == ["model.org.class_encoding=embedding"]

    only = load_config("synthetic/orgonly")
    assert by_name(ablate.default_grid(only))["layers0"].overrides == \
        ["model.org.layers=0"]
    with pytest.raises(ablate.AblationError, match="model.name"):
        ablate.default_grid(load_config("synthetic/posenet"))


def test_select_cells_and_errors(tmp_path):
    cells = ablate.default_grid(load_config(BASE))
    assert names(ablate.select_cells(cells, ["keep0.2"])) == ["base", "keep0.2"]
    with pytest.raises(ablate.AblationError, match="nope"):
        ablate.select_cells(cells, ["nope"])
    with pytest.raises(ablate.AblationError, match="ablate.colour"):
        ablate.cell_config(BASE, ["ablate.colour=red"], cells[0])
    with pytest.raises(ablate.AblationError, match="ablate.boxes.*dataset.box_units"):
        ablate.cell_config(BASE, ["ablate.boxes=pixels"], cells[0])
    with pytest.raises(ConfigError, match="dataset.box_units"):
        ablate.cell_config(BASE, ["dataset.box_units=inches"], cells[0])
    with pytest.raises(ConfigError, match="cell 'k3'.*model.kwargz"):
        ablate.cell_config(BASE, [], ablate.Cell("k3", "", "", ["model.kwargz=1"]))

    grid = tmp_path / "grid.yaml"
    grid.write_text("cells:\n  - {name: small_lr, group: Optim, label: lr / 10, "
                    "set: [optim.lr=1e-4]}\n  - {name: t2, set: [eval.keep_ratio=0.5]}\n")
    loaded = ablate.load_grid(grid)
    assert names(loaded) == ["base", "small_lr", "t2"]
    assert loaded[1].overrides == ["optim.lr=1e-4"] and loaded[2].test_only
    sweep = ablate.load_grid("ablation/keep_ratios")
    assert sweep[0].name == "base" and sweep[0].group == "Objects detected"
    assert all(c.test_only for c in sweep[1:]) and len(sweep) == 8
    grid.write_text("- {name: a, sett: []}\n")
    with pytest.raises(ablate.AblationError, match=r"grid.yaml: cells\[0\].*sett"):
        ablate.load_grid(grid)


# --------------------------------------------------------------------------- a run
TINY = ["dataset.scene=tiny", "dataset.image_size=32", "dataset.pixel_stats=imagenet",
        "epochs=1", "batch_size=4", "val_every=0", "progress=false", "eval.plot=false",
        "eval.batch_size=12", "device=cpu", "model.kwargs.backbone=resnet18",
        "model.kwargs.conv_channels=16", "model.kwargs.image_channels=16",
        "model.org.channels=[8,8,8,8]", "model.org.fuse_channels=16",
        "model.org.out_channels=16", "model.kwargs.hidden_channels=16"]


def table(path):
    """Rows of the Markdown table: {cell label: (cell, [4 numbers])}."""
    rows = {}
    for line in path.read_text().splitlines():
        m = re.match(r"\| ([^|]*) \| ([^|]+) \| `([^`]+)` \|(.*)\|$", line)
        if m:
            rows[m.group(2).strip()] = (m.group(3), [float(v) for v in m.group(4).split("|")])
    return rows


def events(run_dir):
    return [json.loads(line)["event"] for line in (run_dir / "metrics.jsonl").open()]


@pytest.mark.slow
def test_ablate_two_cells_table_and_resume(tmp_path, capsys):
    out = tmp_path / "abl"
    argv = ["ablate", "--config", BASE, "--out", str(out), "--cells", "base,keep0.6",
            "--quiet"] + [a for s in TINY + [f"dataset.root={tmp_path / 'scene'}"]
                          for a in ("--set", s)]
    assert main(argv) == 0
    assert "ran 2 cell(s)" in capsys.readouterr().out
    cells = out / "cells"
    base_run = cells / "base" / "run"
    assert events(base_run).count("start") == 1
    assert not (cells / "keep0.6" / "run").exists()  # evaluated base's checkpoint

    rows = table(out / "ablation.md")
    assert set(rows) == {"4 (base)", "keep ratio = 0.6", "keep ratio = 1 (base)"}
    header = (out / "ablation.md").read_text()
    assert "| Group | Configuration | Cell | median t (m) | median r (°) | mean t (m) | " \
           "mean r (°) |" in header
    assert "`keep0.6` (test-time only" in header and "`eval.keep_ratio=0.6`" in header
    assert "`k3` (not run): `model.org.k=3`" in header
    keys = ["median_translation", "median_rotation", "mean_translation", "mean_rotation"]
    results = {}
    for name in ("base", "keep0.6"):
        r = json.loads((cells / name / "result.json").read_text())
        results[name] = r
        assert r["seed"] == 0 and r["fingerprint"]
        ov = r["metrics"]["overall"]
        row = rows["4 (base)" if name == "base" else "keep ratio = 0.6"]
        assert row[0] == name
        for value, key, digits in zip(row[1], keys, (3, 2, 3, 2)):
            assert value == pytest.approx(round(ov[key], digits), abs=10 ** -digits)
        eval_metrics = json.loads((cells / name / "eval" / "metrics.json").read_text())
        assert eval_metrics["overall"] == ov
    assert results["keep0.6"]["metrics"]["keep_ratio"] == 0.6
    assert results["keep0.6"]["training"]["from"] == "base"
    assert rows["keep ratio = 1 (base)"] == rows["4 (base)"]
    summary = json.loads((out / "ablation.json").read_text())
    assert [c["name"] for c in summary["cells"]] == ["base", "keep0.6"]
    assert summary["cells"][1]["overrides"] == ["eval.keep_ratio=0.6"]

    # rerun: nothing trains or evaluates again
    watched = [cells / "base" / "result.json", cells / "keep0.6" / "result.json",
               base_run / "metrics.jsonl", base_run / "checkpoints" / "last.pt"]
    mtimes = [p.stat().st_mtime_ns for p in watched]
    done = ablate.run_ablation(BASE, out, TINY + [f"dataset.root={tmp_path / 'scene'}"],
                               ["keep0.6"], quiet=True)
    assert done["ran"] == [] and done["skipped"] == ["base", "keep0.6"]
    assert [p.stat().st_mtime_ns for p in watched] == mtimes
    assert table(out / "ablation.md") == rows
    # a folder written before a setting existed (its stored fingerprint hashed
    # without it) is reused: the missing setting counts as its default
    for name in ("base", "keep0.6"):
        spec_path, result_path = cells / name / "cell.json", cells / name / "result.json"
        spec, result = json.loads(spec_path.read_text()), json.loads(result_path.read_text())
        del spec["config"]["augment"]["false_score"]
        spec_path.write_text(json.dumps({**spec, "fingerprint": "f" * 64}))
        result_path.write_text(json.dumps({**result, "fingerprint": "f" * 64}))
    mtimes = [p.stat().st_mtime_ns for p in watched]
    done = ablate.run_ablation(BASE, out, TINY + [f"dataset.root={tmp_path / 'scene'}"],
                               ["keep0.6"], quiet=True)
    assert done["ran"] == [] and done["skipped"] == ["base", "keep0.6"]
    assert [p.stat().st_mtime_ns for p in watched] == mtimes
    # a cell that other code trained is still reused, and said so
    from org_pyg._source import source_digest

    assert json.loads((cells / "base" / "result.json").read_text())["code"] == source_digest()
    stale = cells / "keep0.6" / "result.json"
    stale.write_text(json.dumps({**json.loads(stale.read_text()), "code": "0" * 12}))
    capsys.readouterr()
    ablate.run_ablation(BASE, out, TINY + [f"dataset.root={tmp_path / 'scene'}"], ["keep0.6"])
    log = capsys.readouterr().err
    assert "keep0.6: finished, skipped" in log and "trained by other code (source 000000000000" in log
    assert "base: finished, skipped" in log and log.count("trained by other code") == 1

    # a half-finished cell (trained, not evaluated) is resumed from its checkpoint
    steps = events(base_run).count("step")
    (cells / "base" / "result.json").unlink()
    (cells / "base" / "trained.json").unlink()
    again = ablate.run_ablation(BASE, out, TINY + [f"dataset.root={tmp_path / 'scene'}"],
                                ["keep0.6"], quiet=True)
    assert again["ran"] == ["base"] and again["skipped"] == ["keep0.6"]
    assert events(base_run).count("resume") == 1 and events(base_run).count("step") == steps
    assert table(out / "ablation.md") == rows  # same weights, same numbers

    # another configuration in the same folder is refused, naming the key
    assert main(argv + ["--set", "epochs=2"]) == 1
    err = capsys.readouterr().err
    assert "cell 'base'" in err and "epochs: 1 -> 2" in err
    assert table(out / "ablation.md") == rows


@pytest.mark.slow
def test_ablate_trains_the_encoding_and_box_cells(tmp_path):
    out = tmp_path / "abl"
    sets = TINY + [f"dataset.root={tmp_path / 'scene'}"]
    res = ablate.run_ablation(BASE, out, sets, ["class_embedding", "pixel_boxes"], quiet=True)
    assert res["ran"] == ["base", "class_embedding", "pixel_boxes"]
    from org_pyg.data.datasets.synthetic import CLASS_NAMES
    from org_pyg.train.checkpoint import load_checkpoint

    emb = json.loads((out / "cells" / "class_embedding" / "result.json").read_text())
    assert emb["num_classes"] == len(CLASS_NAMES)  # auto: the build's class names
    state = load_checkpoint(out / "cells" / "class_embedding" / "run" / "checkpoints"
                            / "last.pt")
    emb_w = [v for k, v in state["model"].items() if k.endswith("encoder.embedding.weight")]
    assert len(emb_w) == 1 and emb_w[0].shape[0] == len(CLASS_NAMES)
    rows = table(out / "ablation.md")
    assert rows["scalar → embedding"][0] == "class_embedding"
    assert rows["normalised → raw pixels"][0] == "pixel_boxes"
    assert "`class_embedding` (trained; 12 classes)" in (out / "ablation.md").read_text()

    # `org-pyg eval` alone rebuilds each cell's model and inputs from its config.yaml
    for name in ("class_embedding", "pixel_boxes"):
        cell = out / "cells" / name
        ev_out = tmp_path / f"eval-{name}"
        assert main(["eval", "--config", str(cell / "run" / "config.yaml"), "--checkpoint",
                     str(cell / "run"), "--out", str(ev_out), "--no-progress"]) == 0
        again = json.loads((ev_out / "metrics.json").read_text())
        before = json.loads((cell / "eval" / "metrics.json").read_text())
        assert again["overall"] == pytest.approx(before["overall"])
        assert again["dcre"]["frames_with_depth"] == 12  # the synthetic scene has depth
        assert again["dcre"]["overall"] == pytest.approx(before["dcre"]["overall"])
    pix = json.loads((out / "cells" / "pixel_boxes" / "cell.json").read_text())
    assert pix["config"]["dataset"]["box_units"] == "pixels"


@pytest.mark.slow
def test_ablate_jobs_trains_cells_in_worker_processes(tmp_path):
    """--jobs 2: the trained cells run in two 1-thread worker processes, the
    test-time cell afterwards on the base's checkpoint; the numbers equal a
    sequential 1-thread run of the same cells."""
    sets = TINY + [f"dataset.root={tmp_path / 'scene'}"]
    cells = ["k3", "keep0.6"]
    par = ablate.run_ablation(BASE, tmp_path / "par", sets, cells, quiet=True, jobs=2)
    assert sorted(par["ran"]) == ["base", "k3", "keep0.6"] and par["ran"][-1] == "keep0.6"
    seq = ablate.run_ablation(BASE, tmp_path / "seq", sets, cells, quiet=True)
    assert table(tmp_path / "par" / "ablation.md") == table(tmp_path / "seq" / "ablation.md")
    assert set(table(tmp_path / "par" / "ablation.md")) >= {"4 (base)", "keep ratio = 0.6"}
    with pytest.raises(ablate.AblationError, match="jobs must be >= 1"):
        ablate.run_ablation(BASE, tmp_path / "bad", sets, cells, quiet=True, jobs=0)
