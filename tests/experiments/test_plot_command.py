"""`org-pyg plot RUN` draws a run's training curves into RUN/curves.png, and
`org-pyg train` writes the same figure when it ends."""
import json

import pytest

from org_pyg.cli import main
from org_pyg.train.config import dump_config
from tests.train.helpers import make_scene, tiny_config


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A 2-epoch run trained through `org-pyg train`, validating every epoch."""
    root = tmp_path_factory.mktemp("scene")
    make_scene(root, frames=4)
    run = tmp_path_factory.mktemp("runs") / "orgonly"
    cfg = tiny_config(root, run, "orgonly", ["epochs=2", "val_every=1"])
    path = run.parent / "orgonly.yaml"
    path.write_text(dump_config(cfg))
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        assert main(["train", "--config", str(path)]) == 0
    finally:
        torch.set_num_threads(threads)
    return run


def test_train_writes_the_curves(trained):
    png = trained / "curves.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_plot_draws_loss_and_validation_from_metrics_jsonl(trained, tmp_path, capsys):
    out = tmp_path / "c.svg"
    assert main(["plot", str(trained), "--out", str(out)]) == 0
    assert capsys.readouterr().out.strip() == f"wrote {out}"
    assert out.read_text().lstrip().startswith("<?xml")  # the extension picks the format
    # what the figure shows is what metrics.jsonl holds
    from org_pyg.eval.plots import plot_training_curves

    records = [json.loads(line) for line in (trained / "metrics.jsonl").read_text().splitlines()]
    fig = plot_training_curves(trained)
    loss_ax, val_ax, _ = fig.axes
    epoch_line = {ln.get_label(): ln for ln in loss_ax.get_lines()}["epoch mean"]
    assert list(epoch_line.get_ydata()) == [r["loss"] for r in records if r["event"] == "epoch"]
    (val_line,) = val_ax.get_lines()
    vals = [r for r in records if r["event"] == "val"]
    assert len(vals) == 2
    assert list(val_line.get_xdata()) == [r["step"] for r in vals]
    assert list(val_line.get_ydata()) == [r["median_translation"] for r in vals]
    # the default output is RUN/curves.png
    (trained / "curves.png").unlink()
    assert main(["plot", str(trained)]) == 0
    assert (trained / "curves.png").is_file()


def test_plot_of_a_folder_without_a_run_is_an_error(tmp_path, capsys):
    assert main(["plot", str(tmp_path)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg plot: error: ") and "metrics.jsonl: no such file" in err
    (tmp_path / "metrics.jsonl").write_text('{"event": "start", "step": 0}\n')
    assert main(["plot", str(tmp_path)]) == 1
    assert "no step, epoch or val records" in capsys.readouterr().err
