"""The configurations shipped with the package: every one loads by name, the
spellings of a name resolve, a file on disk wins over a name, an unknown name says
what is close, ``org-pyg configs`` lists and prints them, and a wheel carries them."""
import argparse
import importlib.metadata
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
import yaml

from org_pyg._configs import CONFIG_DIR, config_names, config_title, find_config
from org_pyg.experiments.commands import configs as configs_command
from org_pyg.train.config import ConfigError, load_config

ROOT = Path(__file__).resolve().parents[1]
MODELS = ("posenet", "mapnet", "orgposenet", "orgmapnet", "orgonly")
DATASETS = ("7scenes", "rio10", "robotcar", "synthetic")
#: One training configuration per model and dataset (<dataset>/<model>).
TRAINING = [f"{d}/{m}" for d in DATASETS for m in MODELS]


@pytest.fixture
def elsewhere(tmp_path, monkeypatch):
    """The working directory is a folder without a ``configs/`` (an installed
    package, outside a clone)."""
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_the_configs_live_in_the_package():
    assert CONFIG_DIR == ROOT / "org_pyg" / "configs"
    assert not (ROOT / "configs").exists(), "the old top-level configs/ folder is back"


def test_names_match_the_files():
    files = sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix()
                   for p in CONFIG_DIR.rglob("*.yaml"))
    assert len(files) == 21
    assert config_names() == files
    assert config_names() == sorted(TRAINING + ["ablation/keep_ratios"])


@pytest.mark.parametrize("name", TRAINING)
def test_every_training_config_loads_by_name(name, elsewhere):
    cfg = load_config(name)
    dataset, model = name.split("/")
    assert (cfg.dataset.name, cfg.model.name) == (dataset, model)
    assert cfg.output == f"runs/{name}"
    text = find_config(name).read_text()
    # the header's commands use the name form, which is what the file is found by
    assert f"--config {name}\n" in text and "configs/" not in text


def test_the_ablation_grid_loads_by_name(elsewhere):
    from org_pyg.experiments import ablate

    cells = ablate.load_grid("ablation/keep_ratios")
    assert cells[0].name == "base" and len(cells) == 8
    assert ablate.load_grid("configs/ablation/keep_ratios.yaml") == cells
    with pytest.raises(FileNotFoundError, match=r"grid file not found: ablation/keep_ratio\b"
                                                r".*did you mean ablation/keep_ratios\?"):
        ablate.load_grid("ablation/keep_ratio")
    assert "configs/" not in find_config("ablation/keep_ratios").read_text()


@pytest.mark.parametrize("spelling", [
    "synthetic/orgonly", "synthetic/orgonly.yaml", "configs/synthetic/orgonly.yaml",
    "./configs/synthetic/orgonly.yaml", "configs/synthetic/orgonly",
    "org_pyg/configs/synthetic/orgonly.yaml", Path("synthetic/orgonly"),
    Path("configs/synthetic/orgonly.yaml")])
def test_the_spellings_of_a_name_resolve(spelling, elsewhere):
    assert not Path(spelling).exists()
    assert find_config(spelling) == CONFIG_DIR / "synthetic" / "orgonly.yaml"
    assert load_config(spelling).model.name == "orgonly"


def test_an_existing_file_wins_over_a_name(elsewhere):
    mine = elsewhere / "synthetic" / "orgonly.yaml"
    mine.parent.mkdir()
    mine.write_text("epochs: 3\nmodel:\n  name: posenet\n")
    assert find_config("synthetic/orgonly.yaml") == Path("synthetic/orgonly.yaml")
    assert find_config(mine) == mine
    cfg = load_config("synthetic/orgonly.yaml")
    assert (cfg.epochs, cfg.model.name) == (3, "posenet")
    # without the suffix it is not that file's path, so the built-in one is read
    builtin = load_config("synthetic/orgonly")
    assert (builtin.epochs, builtin.model.name) == (600, "orgonly")
    old = elsewhere / "configs" / "synthetic" / "orgonly.yaml"  # a clone's old layout
    old.parent.mkdir(parents=True)
    old.write_text("epochs: 4\n")
    assert load_config("configs/synthetic/orgonly.yaml").epochs == 4


def test_errors_name_the_resolved_file_or_the_override(elsewhere):
    with pytest.raises(ConfigError) as e:  # a bad override is the override's fault
        load_config("synthetic/orgonly", ["epochs=-1"])
    assert str(e.value).startswith("--set epochs=-1: epochs:")
    assert str(CONFIG_DIR) not in str(e.value)
    with pytest.raises(ConfigError) as e:  # a bad key is reported against the file
        load_config("synthetic/orgonly", ["model.org.kk=3"])
    assert "model.org.kk" in str(e.value)


@pytest.mark.parametrize("given,suggested", [
    ("synthetic/orgnly", ["synthetic/orgonly"]),
    ("synthetic/orgonly.yml", ["synthetic/orgonly"]),
    ("configs/7scenes/orgposnet.yaml", ["7scenes/orgposenet"]),
    ("orgonly", [f"{d}/orgonly" for d in DATASETS]),
    ("keep_ratios", ["ablation/keep_ratios"]),
])
def test_an_unknown_name_suggests_close_ones(given, suggested, elsewhere):
    with pytest.raises(FileNotFoundError) as e:
        find_config(given)
    message = str(e.value)
    assert message.startswith(f"config file not found: {given} is neither a file nor a "
                              f"built-in config; did you mean ")
    named = message.split("did you mean ", 1)[1].split("?", 1)[0].split(", ")
    assert set(suggested) <= set(named) and set(named) <= set(config_names())
    assert "`org-pyg configs` lists the built-in ones" in message
    with pytest.raises(FileNotFoundError, match="did you mean"):
        load_config(given)


def test_a_name_far_from_all_gets_no_suggestion(elsewhere):
    with pytest.raises(FileNotFoundError) as e:
        load_config("nosuch.yaml")
    assert "nosuch.yaml" in str(e.value) and "did you mean" not in str(e.value)
    assert "`org-pyg configs`" in str(e.value)
    with pytest.raises(FileNotFoundError):
        find_config("../configs/synthetic/orgonly.yaml")  # names stay inside the package


def _command(argv, capsys):
    parser = argparse.ArgumentParser()
    configs_command.add_arguments(parser)
    rc = configs_command.run(parser.parse_args(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def test_the_command_lists_names_and_titles(capsys):
    rc, out, err = _command([], capsys)
    assert rc == 0 and err == ""
    lines = out.splitlines()
    assert [line.split()[0] for line in lines] == config_names()
    by_name = {line.split()[0]: line.split(None, 1)[1] for line in lines}
    assert by_name["synthetic/orgonly"] == \
        "ORGOnly: pose from the detections alone (no image branch)"
    assert by_name["ablation/keep_ratios"].startswith("A finer sweep of the test-time keep")
    for name, title in by_name.items():
        assert title == config_title(find_config(name)) and title
    assert str(CONFIG_DIR) not in out

    rc, out, err = _command(["--path"], capsys)
    assert rc == 0
    lines = out.splitlines()
    assert len(lines) == len(config_names())
    for line, name in zip(lines, config_names()):
        got, path, title = line.split(None, 2)
        assert (got, Path(path)) == (name, CONFIG_DIR / f"{name}.yaml")
        assert title == config_title(path)


def test_the_command_prints_a_config_to_copy(capsys, elsewhere):
    rc, out, err = _command(["synthetic/orgonly"], capsys)
    assert rc == 0 and err == ""
    assert out == (CONFIG_DIR / "synthetic" / "orgonly.yaml").read_text()
    copy = elsewhere / "my.yaml"
    copy.write_text(out)
    assert load_config(copy) == load_config("synthetic/orgonly")
    assert yaml.safe_load(out)["model"]["name"] == "orgonly"

    rc, out, _ = _command(["configs/ablation/keep_ratios.yaml", "--path"], capsys)
    assert (rc, out) == (0, f"{CONFIG_DIR / 'ablation' / 'keep_ratios.yaml'}\n")

    rc, out, err = _command(["synthetic/orgnly"], capsys)
    assert rc == 1 and out == ""
    assert err.startswith("org-pyg configs: error: config file not found: synthetic/orgnly")
    assert "synthetic/orgonly" in err


def test_the_command_line_runs_it(capsys, elsewhere):
    from org_pyg.cli import main

    assert main(["configs"]) == 0
    assert [line.split()[0] for line in capsys.readouterr().out.splitlines()] == config_names()
    assert main(["configs", "ablation/keep_ratios"]) == 0
    assert capsys.readouterr().out == find_config("ablation/keep_ratios").read_text()


@pytest.mark.parametrize("argv", [[], ["synthetic/orgonly"]])
def test_a_closed_pipe_ends_the_output_quietly(argv, tmp_path, monkeypatch):
    """``org-pyg configs | head -1``: the reader is gone; the command stops, rc 0."""
    class Closed:  # stdout whose reader has exited
        def __init__(self, fd):
            self.fd = fd

        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            pass

        def fileno(self):
            return self.fd

    fd = os.open(tmp_path / "stdout", os.O_WRONLY | os.O_CREAT)
    try:
        monkeypatch.setattr(sys, "stdout", Closed(fd))
        parser = argparse.ArgumentParser()
        configs_command.add_arguments(parser)
        assert configs_command.run(parser.parse_args(argv)) == 0
    finally:
        os.close(fd)


def test_the_command_imports_no_torch():
    code = ("import sys, argparse\n"
            "from org_pyg.experiments.commands import configs\n"
            "p = argparse.ArgumentParser(); configs.add_arguments(p)\n"
            "assert configs.run(p.parse_args([])) == 0\n"
            "assert configs.run(p.parse_args(['synthetic/orgonly'])) == 0\n"
            "print(sorted(m for m in ('torch', 'yaml') if m in sys.modules))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout
    assert out.splitlines()[-1] == "[]"
    assert isinstance(configs_command.HELP, str) and configs_command.HELP


def test_a_wheel_carries_the_configs(tmp_path):
    for module, what in (("pip", "pip (the build front end)"),
                         ("setuptools", "setuptools (the build backend)")):
        # asked of the installed distributions, not the import system: a find_spec of
        # "pip" makes setuptools' distutils hack give up on its own distutils for the
        # rest of the process (Python < 3.12), and a later first import of setuptools
        # (torch.compile's C++ build does one) then fails
        try:
            importlib.metadata.distribution(module)
        except importlib.metadata.PackageNotFoundError:
            pytest.skip(f"{what} is not installed, so no wheel can be built")
    src = tmp_path / "src"  # a copy, so the build leaves no build/ or egg-info in the tree
    src.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy(ROOT / name, src / name)
    shutil.copytree(ROOT / "org_pyg", src / "org_pyg",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation",
                    "--no-index", "-q", "-w", str(tmp_path / "wheel"), str(src)],
                   check=True, capture_output=True, text=True)
    wheel, = (tmp_path / "wheel").glob("org_pyg-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        shipped = sorted(n[len("org_pyg/configs/"):-len(".yaml")] for n in names
                         if n.startswith("org_pyg/configs/") and n.endswith(".yaml"))
        assert shipped == config_names()
        assert "org_pyg/_configs.py" in names
        text = z.read("org_pyg/configs/synthetic/orgonly.yaml").decode()
    assert text == find_config("synthetic/orgonly").read_text()
