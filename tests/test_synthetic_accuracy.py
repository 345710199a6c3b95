"""The synthetic-accuracy benchmark: its configs are the demo's, its ablation table
compares each cell with the base beside the paper's direction, and at its smallest
size every model trains and is evaluated on both test splits, the tables match the
runs' results, a graph cell trains its own ORGOnly first, and a rerun reuses the
finished runs (no timing checked)."""
import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- synthetic_accuracy:begin -->", "<!-- synthetic_accuracy:end -->"


@pytest.fixture
def accuracy(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    import synthetic_accuracy

    yield synthetic_accuracy
    for name in ("synthetic_accuracy", "common"):
        sys.modules.pop(name, None)


@pytest.mark.parametrize("model", ["posenet", "orgposenet", "orgonly"])
def test_runs_use_the_demo_config(accuracy, tmp_path, model):
    """The benchmark's run of a demo model is the demo's config (cosmetic settings
    such as the run folder and the checkpoint frequency aside)."""
    from org_pyg.experiments.demo import EPOCHS, WARM_START, demo_config
    from org_pyg.experiments.ablate import fingerprint
    from org_pyg.train.config import config_to_dict, load_config

    warm = ({key: str(tmp_path / donor) for key, donor in WARM_START.items()}
            if model == "orgposenet" else None)
    ours = load_config(None, accuracy.run_overrides(
        model, preset="small", seed=2, epochs=accuracy.epochs_of(model), image_size=64,
        backbone="resnet18", out=str(tmp_path / model), warm=warm))
    demo = demo_config(model, preset="small", data_root="", out=tmp_path, epochs=EPOCHS[model],
                       image_size=64, batch_size=16, backbone="resnet18", backbone_weights=None,
                       seed=2, progress=False, warm=warm)
    assert fingerprint(config_to_dict(ours)) == fingerprint(config_to_dict(demo))


def test_a_setting_added_since_a_run_counts_as_its_default(tmp_path):
    """A run stored before a setting existed keeps its fingerprint, so finished
    runs are reused; the setting's other value is another configuration."""
    from org_pyg.experiments.ablate import fingerprint
    from org_pyg.train.config import config_to_dict, load_config

    cfg = config_to_dict(load_config(None, ["model.name=posenet"]))
    older = dict(cfg, model={k: v for k, v in cfg["model"].items() if k != "freeze_trunk"})
    assert fingerprint(older) == fingerprint(cfg)
    frozen = dict(cfg, model=dict(cfg["model"], freeze_trunk=True))
    assert fingerprint(frozen) != fingerprint(cfg)


def test_a_detector_setting_added_since_keeps_the_cached_detectors():
    """The demo detector's cache folder is named by its settings' fingerprint: a
    setting added later (``augment.color_cast``) at the value that trains as before
    leaves it unchanged, so detectors cached earlier are found; another value is
    another detector."""
    import hashlib
    import json

    from org_pyg.experiments.demo_detector import NOT_FINGERPRINTED, RECIPE, fingerprint
    from org_pyg.train.config import config_to_dict
    from org_pyg.train.detector_config import load_detector_config

    cfg = load_detector_config(None, [])
    d = {k: v for k, v in config_to_dict(cfg).items() if k not in NOT_FINGERPRINTED}
    del d["augment"]["color_cast"]  # the settings before augment.color_cast existed
    d["recipe"] = RECIPE
    before = hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:12]
    assert fingerprint(cfg) == before
    cast = load_detector_config(None, ["augment.color_cast=0.2"])
    assert fingerprint(cast) != before


def test_keeping_frames_in_memory_is_the_same_configuration():
    """``dataset.in_memory`` (the demo's) does not change results: runs made
    without it are reused."""
    from org_pyg.experiments.ablate import fingerprint
    from org_pyg.train.config import config_to_dict, load_config

    cfg = config_to_dict(load_config(None, ["model.name=posenet"]))
    kept = config_to_dict(load_config(None, ["model.name=posenet", "dataset.in_memory=true"]))
    assert kept["dataset"]["in_memory"] and not cfg["dataset"]["in_memory"]
    assert fingerprint(kept) == fingerprint(cfg)


def test_mapnets_see_the_frames_of_their_twin(accuracy, tmp_path):
    from org_pyg.train.config import load_config

    sets = accuracy.run_overrides("orgmapnet", preset="small", seed=0,
                                  epochs=accuracy.epochs_of("orgmapnet"), image_size=64,
                                  backbone="resnet18", out=str(tmp_path),
                                  warm={"model.graph_weights": str(tmp_path / "only"),
                                        "model.image_weights": str(tmp_path / "mapnet")})
    cfg = load_config(None, sets)
    assert (cfg.epochs, cfg.batch_size, cfg.tuples.steps) == (10, 5, 3)
    assert cfg.model.graph_weights == str(tmp_path / "only")
    assert cfg.model.image_weights == str(tmp_path / "mapnet")
    assert cfg.model.kwargs["image_dropout"] == 0.25
    assert (cfg.loss.gamma, cfg.loss.rel_gamma) == (-1.0, -1.0)
    assert cfg.model.org.class_encoding == "onehot"
    mapnet = load_config(None, accuracy.run_overrides(
        "mapnet", preset="small", seed=0, epochs=10, image_size=64, backbone="resnet18",
        out=str(tmp_path)))
    assert "org" not in mapnet.model.kwargs and mapnet.model.name == "mapnet"


def _run(splits):
    keys = ("median_translation", "median_rotation")
    return {"splits": {s: dict(zip(keys, v)) for s, v in splits.items()}}


def test_ablation_table_directions(accuracy):
    from org_pyg.experiments.ablate import Cell

    cells = [Cell("base", "GNN layers", "4 (base)"),
             Cell("k3", "KNN neighbours", "k = 5 → 3", ["model.org.k=3"]),
             Cell("class_scalar", "Class encoding", "onehot → scalar", ["x=1"]),
             Cell("static", "Update mode", "dynamic → static", ["y=1"])]
    results = {"base": _run({"in_distribution": (1.0, 10.0), "shifted": (2.0, 20.0)}),
               "k3": _run({"in_distribution": (1.5, 11.0), "shifted": (1.0, 25.0)}),
               "class_scalar": _run({"in_distribution": (0.5, 1.0), "shifted": (4.0, 2.0)})}
    rows = {line.split("|")[3].strip(): [c.strip() for c in line.split("|")[1:-1]]
            for line in accuracy.ablation_table(cells, results, {}).splitlines()
            if line.startswith("| ") and "`" in line}
    assert rows["`k3`"][3:] == ["1.500 / 11.0", "1.000 / 25.0", "+50 % / -50 %", "higher",
                                "higher / lower", "yes / no"]
    assert rows["`class_scalar`"][5:] == ["-50 % / +100 %", "not ablated", "lower / higher",
                                          "–"]
    assert rows["`static`"][3:5] == ["not run", "not run"]
    assert rows["`base`"][3:] == ["1.000 / 10.0", "2.000 / 20.0", "–", "not ablated", "–", "–"]


def _table(section: str, title: str):
    """Rows of the first Markdown table after ``title`` (first column → cells)."""
    rows, started = {}, False
    for line in section.split(title, 1)[1].splitlines():
        if line.startswith("| "):
            started = True
            cells = [c.strip() for c in line.split("|")[1:-1]]
            rows[cells[0] if cells[0] and "`" not in cells[2] else cells[2]] = cells
        elif started and not line.startswith("|"):
            break
    return rows


@pytest.mark.slow
def test_synthetic_accuracy_smoke(tmp_path, accuracy):
    from org_pyg.eval.metrics import constant_pose_errors, summarize
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    doc = tmp_path / "benchmarks.md"
    doc.write_text("# Benchmarks\n\nkept text\n")
    argv = ["--quick", "--jobs", "1", "--models", "posenet,orgposenet", "--cells", "k3,keep0.6",
            "--detections", "oracle", "--out", str(tmp_path / "acc"), "--write", str(doc),
            "--set", "orgposenet:model.freeze_trunk=layer3"]
    assert accuracy.main(argv) == 0
    out = tmp_path / "acc" / "oracle"  # each graph source keeps its runs apart
    text = doc.read_text()
    assert "kept text" in text and text.count(BEGIN) == 1 and END in text
    section = text.split(BEGIN, 1)[1].split(END, 1)[0]
    assert "## Accuracy on the synthetic benchmark\n" in section  # the oracle's: no suffix
    assert "Command: `python benchmarks/synthetic_accuracy.py --quick" in section
    assert "Graphs: oracle: the renderer's" in section
    # posenet, orgonly, orgposenet; k3: its ORGOnly and ORGPoseNet; keep0.6: two evaluations
    assert "7 of 7 runs finished" in section

    main = _table(section, "Machine:")
    runs = out / "runs"
    for model in ("posenet", "orgposenet", "orgonly"):  # orgonly: orgposenet starts from it
        result = json.loads((runs / f"{model}-seed0" / "result.json").read_text())
        assert result["frames"] == {"in_distribution": 12, "shifted": 12, "train": 24}
        row = main[model]
        assert row[1] == "1"
        for i, split in enumerate(("in_distribution", "shifted")):
            assert row[2 + 2 * i] == f"{result['splits'][split]['median_translation']:.3f}"
            assert row[3 + 2 * i] == f"{result['splits'][split]['median_rotation']:.1f}"
            assert (runs / f"{model}-seed0" / f"eval-{split}" / "metrics.json").is_file()
        assert row[6] == f"{result['splits']['train']['median_translation']:.3f}"
    warm = json.loads((runs / "orgposenet-seed0" / "result.json").read_text())["config"]
    assert warm["model"]["graph_weights"] == str(runs / "orgonly-seed0")
    assert warm["model"]["image_weights"] == str(runs / "posenet-seed0")
    # --set reaches the listed model's runs only
    assert warm["model"]["freeze_trunk"] == "layer3"
    plain = json.loads((runs / "posenet-seed0" / "result.json").read_text())["config"]
    assert plain["model"]["freeze_trunk"] is False

    cfg = load_config(None, accuracy.run_overrides(
        "posenet", preset="tiny", seed=0, epochs=1, image_size=32, backbone="resnet18",
        out=str(tmp_path / "x")))
    train = build_dataset(cfg, "train").poses
    for i, split in enumerate(("in_distribution", "shifted")):
        const = summarize(constant_pose_errors(train, build_dataset(cfg, split).poses))
        assert main[accuracy.CONSTANT][2 + 2 * i] == f"{const.median_translation:.3f}"
        assert main[accuracy.CONSTANT][3 + 2 * i] == f"{const.median_rotation:.1f}"
        assert float(main[accuracy.NEAREST][2 + 2 * i]) >= 0

    abl = _table(section, "### Ablation grid on ORGPoseNet (seed 0)")
    keep = json.loads((out / "ablation" / "keep0.6" / "result.json").read_text())
    assert keep["config"]["eval"]["keep_ratio"] == 0.6 and keep["train_seconds"] == 0.0
    base = json.loads((runs / "orgposenet-seed0" / "result.json").read_text())
    dirs = ["higher" if keep["splits"][s]["median_translation"]
            > base["splits"][s]["median_translation"] else "lower"
            for s in ("in_distribution", "shifted")]
    assert abl["`keep0.6`"][1] == "keep ratio = 0.6"
    assert abl["`keep0.6`"][6:] == ["higher", " / ".join(dirs), " / ".join(
        "yes" if d == "higher" else "no" for d in dirs)]
    k3 = json.loads((out / "ablation" / "k3" / "orgposenet" / "result.json").read_text())
    only = json.loads((out / "ablation" / "k3" / "orgonly" / "result.json").read_text())
    assert k3["config"]["model"]["org"]["k"] == 3 == only["config"]["model"]["org"]["k"]
    assert k3["config"]["model"]["graph_weights"] == str(out / "ablation" / "k3" / "orgonly")
    assert k3["config"]["model"]["image_weights"] == str(runs / "posenet-seed0")
    assert abl["`k3`"][3] == (f"{k3['splits']['in_distribution']['median_translation']:.3f} / "
                              f"{k3['splits']['in_distribution']['median_rotation']:.1f}")
    assert "`layers1`" not in abl and str(ROOT) not in section
    graph = _table(section, "### The same cells on ORGOnly (seed 0)")
    assert graph["`k3`"][3] == (f"{only['splits']['in_distribution']['median_translation']:.3f}"
                                f" / {only['splits']['in_distribution']['median_rotation']:.1f}")
    keep_only = json.loads((out / "ablation" / "keep0.6" / "orgonly" / "result.json").read_text())
    assert keep_only["config"]["model"]["name"] == "orgonly"
    assert graph["`keep0.6`"][4].startswith(
        f"{keep_only['splits']['shifted']['median_translation']:.3f} / ")
    assert "`layers0`" not in graph

    # a rerun reuses every finished run and cell
    watched = [runs / "posenet-seed0" / "result.json", out / "ablation" / "keep0.6" / "result.json",
               out / "ablation" / "k3" / "orgposenet" / "result.json"]
    before = [p.stat().st_mtime_ns for p in watched]
    assert accuracy.main(argv) == 0
    assert [p.stat().st_mtime_ns for p in watched] == before
    assert doc.read_text().count(BEGIN) == 1

    # --report-only trains nothing and writes the same tables, saying so
    (runs / "posenet-seed0" / "result.json").unlink()
    assert accuracy.main(argv + ["--report-only"]) == 0
    assert not (runs / "posenet-seed0" / "result.json").exists()
    again = doc.read_text().split(BEGIN, 1)[1].split(END, 1)[0]
    command = next(line for line in again.splitlines() if line.startswith("Command:"))
    assert "Written with `--report-only`" in again and "--report-only" not in command
    assert "6 of 7 runs finished" in again and _table(again, "Machine:")["posenet"][1] == "0"
    assert _table(again, "### Ablation grid")["`k3`"] == abl["`k3`"]

    # which code trained the runs: this invocation's source digest, and a reused run
    # that other code trained is named
    digest = accuracy.source_digest()
    assert f"source digest {digest}" in again and "every run listed was trained by it" in again
    assert json.loads((runs / "orgonly-seed0" / "result.json").read_text())["code"] == digest
    stale = runs / "orgposenet-seed0" / "result.json"
    stale.write_text(json.dumps({**json.loads(stale.read_text()), "code": "0" * 12}))
    assert accuracy.main(argv + ["--report-only"]) == 0
    marked = doc.read_text().split(BEGIN, 1)[1].split(END, 1)[0]
    assert "1 of the 6 runs were trained by other or unrecorded code" in marked
    assert "`orgposenet-seed0`" in marked.split("Code:", 1)[1].split("\n", 1)[0]


@pytest.mark.slow
def test_synthetic_accuracy_on_detector_graphs(tmp_path, accuracy):
    """The default source: a detector trained on the scene's training frames, its
    detections the graph models' input, its AP50 in a section of its own."""
    from org_pyg.train.builders import build_dataset
    from org_pyg.train.config import load_config

    from tests.experiments.test_demo import TINY_DETECTOR

    doc = tmp_path / "benchmarks.md"
    argv = ["--quick", "--jobs", "1", "--models", "orgonly", "--no-ablation",
            "--data-root", str(tmp_path / "scene"), "--out", str(tmp_path / "acc"),
            "--write", str(doc)]
    for setting in TINY_DETECTOR:
        argv += ["--detector-set", setting]
    assert accuracy.main(argv) == 0
    begin, end = "<!-- synthetic_accuracy_detector:begin -->", "<!-- synthetic_accuracy_detector:end -->"
    text = doc.read_text()
    assert BEGIN not in text  # the oracle's section is another one
    section = text.split(begin, 1)[1].split(end, 1)[0]
    assert "## Accuracy on the synthetic benchmark, detector graphs\n" in section
    assert "Graphs: detector: FCOS trained on each scene's training frames" in section
    row = _table(section, "AP from pycocotools at score 0.05.")["0"]
    run = tmp_path / "acc" / "detector" / "runs" / "orgonly-seed0"
    result = json.loads((run / "result.json").read_text())
    root = result["config"]["dataset"]["kwargs"]["detections_root"]
    summary = json.loads((Path(root).parent / "detections.json").read_text())
    assert row[1] == f"{summary['score_threshold']['value']:.3f}"
    ap50 = summary["splits"]["shifted"]["ap50"]
    assert row[3] == ("n/a" if ap50 is None else f"{ap50:.3f}")
    # the runs read the detector's files, not the renderer's
    cfg = load_config(run / "config.yaml")
    paths = build_dataset(cfg, "shifted").detection_paths
    assert paths and all(Path(p).is_relative_to(root) for p in paths)


def test_a_detector_to_train_is_a_task_that_only_the_graph_runs_wait_for(tmp_path, accuracy,
                                                                        monkeypatch):
    from tests.experiments.test_demo import TINY_DETECTOR

    seen = []
    monkeypatch.setattr(accuracy, "run_all", lambda tasks, jobs, on_done=None:
                        seen.extend(tasks) or {})
    argv = ["--quick", "--models", "posenet,orgposenet", "--no-ablation",
            "--data-root", str(tmp_path / "scene"), "--out", str(tmp_path / "acc")]
    for setting in TINY_DETECTOR:
        argv += ["--detector-set", setting]
    accuracy.main(argv)
    tasks = {t["name"]: t for t in seen}
    assert seen[0]["name"] == "detector-seed0" and seen[0]["kind"] == accuracy.DETECTOR_TASK
    assert "detector-seed0" in tasks["orgonly-seed0"]["after"]
    assert "detector-seed0" in tasks["orgposenet-seed0"]["after"]
    assert "detector-seed0" not in tasks["posenet-seed0"]["after"]
    # the graph runs read the detections folder the task will write
    from org_pyg.experiments.demo_detector import detector_run

    root, cached = detector_run(tmp_path / "scene", TINY_DETECTOR)
    assert not cached
    assert f"dataset.kwargs.detections_root={root}" in tasks["orgonly-seed0"]["sets"]


def test_runs_of_another_training_seed_pair_by_scene(accuracy):
    """With ``--set seed=N`` (another training seed for every scene) the runs keep
    their scene seeds: the checks pair ORGPoseNet and PoseNet scene by scene, not
    all under the one training seed."""
    def run(model, scene, t):
        return accuracy.with_scene_seed({
            "model": model, "seed": 100, "config": {"seed": 100,
                                                    "dataset": {"kwargs": {"seed": scene}}},
            "splits": {sp: {"median_translation": t, "median_rotation": 1.0}
                       for sp in accuracy.SPLITS}})

    results = {"posenet": [run("posenet", 0, 1.0), run("posenet", 1, 2.0)],
               "orgposenet": [run("orgposenet", 0, 0.5), run("orgposenet", 1, 1.5)]}
    assert [r["seed"] for r in results["posenet"]] == [0, 1]
    assert {r["train_seed"] for rs in results.values() for r in rs} == {100}
    lines = accuracy.check_lines(results, {})
    assert any("0.50, 0.75 (seeds 0, 1; below 1 on 2 of 2)" in line for line in lines)
    # a result written before train_seed existed: its seed was the training seed
    old = {"seed": 3, "config": {"seed": 3, "dataset": {"kwargs": {"seed": 3}}}}
    assert accuracy.with_scene_seed(old)["seed"] == 3


def test_model_sets_name_their_models(accuracy):
    errors = []
    sets = accuracy.parse_model_sets(["orgonly,orgposenet:augment.keep_ratio=0.6",
                                      "orgposenet:epochs=20"], errors.append)
    assert sets == {"orgonly": ["augment.keep_ratio=0.6"],
                    "orgposenet": ["augment.keep_ratio=0.6", "epochs=20"]} and not errors
    for bad in ("augment.keep_ratio=0.6", "resnet:epochs=2", "orgonly:epochs"):
        errors.clear()
        accuracy.parse_model_sets([bad], errors.append)
        assert len(errors) == 1 and f"--set {bad!r}: expected MODELS:KEY=VALUE" in errors[0]
        assert ("(unknown ['resnet'])" in errors[0]) == bad.startswith("resnet")
    with pytest.raises(SystemExit):  # through the command line
        accuracy.main(["--quick", "--set", "resnet:epochs=2"])


def _result(accuracy, model, scene, train_seed, t):
    return accuracy.with_scene_seed({
        "model": model, "seed": train_seed,
        "config": {"seed": train_seed, "dataset": {"kwargs": {"seed": scene}}},
        "splits": {sp: {"median_translation": t, "median_rotation": 1.0}
                   for sp in accuracy.SPLITS}})


def test_several_training_seeds_per_scene_pair_run_by_run(accuracy):
    """With ``--train-seeds`` each scene has several runs: the ratios pair the runs of
    one scene and one training seed, the per-seed table averages a scene's runs, and
    the counts are over runs."""
    run = lambda *a: _result(accuracy, *a)  # noqa: E731
    results = {"posenet": [run("posenet", 0, 0, 1.0), run("posenet", 0, 100, 2.0),
                           run("posenet", 1, 1, 4.0)],
               "orgposenet": [run("orgposenet", 0, 0, 0.5), run("orgposenet", 0, 100, 1.8),
                              run("orgposenet", 1, 1, 1.0)]}
    lines = accuracy.check_lines(results, {})
    shifted = next(line for line in lines if line.startswith("orgposenet / posenet")
                   and "on shifted" in line)
    assert ("seed 0: 0.50, 0.90 (training seeds 0, 100; mean 0.70); seed 1: 0.25 "
            "(training seeds 1; mean 0.25); below 1 on 3 of 3 runs, mean 0.55") in shifted
    table = accuracy.format_seeds(results, {}, [0, 1])
    row = {line.split("|")[1].strip(): [c.strip() for c in line.split("|")[2:-1]]
           for line in table.splitlines()[2:]}
    assert row["posenet"] == ["1.500", "1.500", "4.000", "4.000"]
    assert row["orgposenet"][0] == "1.150"
    main = accuracy.format_table({m: [{**r, "train_seconds": 1.0, "splits": {
        **r["splits"], "train": r["splits"]["shifted"]}} for r in rs]
        for m, rs in results.items()}, {})
    assert main.startswith("| model | runs |") and "| posenet | 3 |" in main
    # one run per scene: the seeds' wording, as before
    single = {m: rs[::2] for m, rs in results.items()}
    assert "| model | seeds |" in accuracy.format_table({m: [{**r, "train_seconds": 1.0,
        "splits": {**r["splits"], "train": r["splits"]["shifted"]}} for r in rs]
        for m, rs in single.items()}, {})
    assert any("0.50, 0.25 (seeds 0, 1; below 1 on 2 of 2)" in line
               for line in accuracy.check_lines(single, {}))


def test_train_seeds_make_one_run_per_scene_and_training_seed(tmp_path, accuracy,
                                                               monkeypatch):
    """``--train-seeds scene,7``: every model of every scene again with training seed
    7, in folders of its own, each warm start from the runs of its own training seed;
    the scene's own seed keeps the demo's folder names."""
    seen = []
    monkeypatch.setattr(accuracy, "run_all", lambda tasks, jobs, on_done=None:
                        seen.extend(tasks) or {})
    accuracy.main(["--quick", "--models", "posenet,orgposenet", "--no-ablation",
                   "--detections", "oracle", "--data-root", str(tmp_path / "scene"),
                   "--out", str(tmp_path / "acc"), "--train-seeds", "scene,7,0"])
    tasks = {t["name"]: t for t in seen}
    assert sorted(tasks) == sorted(f"{m}-seed0{x}" for m in ("orgonly", "posenet", "orgposenet")
                                   for x in ("", "-train7"))
    runs = tmp_path / "acc" / "oracle" / "runs"
    for suffix, seed in (("", 0), ("-train7", 7)):
        fused = tasks[f"orgposenet-seed0{suffix}"]
        assert f"seed={seed}" in fused["sets"] and "dataset.kwargs.seed=0" in fused["sets"]
        assert sorted(fused["after"]) == [f"orgonly-seed0{suffix}", f"posenet-seed0{suffix}"]
        assert f"model.graph_weights={runs / f'orgonly-seed0{suffix}'}" in fused["sets"]
        assert f"model.image_weights={runs / f'posenet-seed0{suffix}'}" in fused["sets"]
        assert fused["dir"] == str(runs / f"orgposenet-seed0{suffix}")
    errors = []
    for bad, message in (("scene,x", "'x' is neither"), ("1,1", "1 is given twice"),
                         (",", "no seed given")):
        errors.clear()
        accuracy.parse_train_seeds(bad, errors.append)
        assert errors and message in errors[0]


def test_the_ablation_grid_starts_from_the_first_training_seed(tmp_path, accuracy,
                                                                monkeypatch):
    """Without the scene's own seed among ``--train-seeds`` the grid's base is the
    first one's ORGPoseNet, and its cells train with that seed."""
    seen = []
    monkeypatch.setattr(accuracy, "run_all", lambda tasks, jobs, on_done=None:
                        seen.extend(tasks) or {})
    accuracy.main(["--quick", "--models", "posenet,orgposenet", "--cells", "k3,keep0.6",
                   "--detections", "oracle", "--data-root", str(tmp_path / "scene"),
                   "--out", str(tmp_path / "acc"), "--train-seeds", "7"])
    tasks = {t["name"]: t for t in seen}
    assert "orgposenet-seed0" not in tasks and "orgposenet-seed0-train7" in tasks
    assert tasks["ablation-keep0.6"]["after"] == ["orgposenet-seed0-train7"]
    k3 = tasks["ablation-k3"]
    assert "seed=7" in k3["sets"] and sorted(k3["after"]) == ["ablation-k3-orgonly",
                                                              "posenet-seed0-train7"]
    assert "seed=7" in tasks["ablation-k3-orgonly"]["sets"]
