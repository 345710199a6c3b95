"""The loop of epochs that the pose and the detector trainers share: validation and
checkpoint cadence, the records it logs, Ctrl-C (save, then stop) and a second
Ctrl-C (stop, save nothing)."""
from types import SimpleNamespace

import pytest

from org_pyg.train.detector import DetectorTrainer
from org_pyg.train.engine import Trainer
from org_pyg.train.loop import EpochLoop, TrainingAborted, TrainingInterrupted


class Log:
    def __init__(self):
        self.records = []

    def write(self, event, step=None, **values):
        self.records.append((event, values.get("epoch")))


class Toy(EpochLoop):
    def __init__(self, tmp_path, epochs=4, val_every=2, checkpoint_every=3, fail=None):
        self.cfg = SimpleNamespace(epochs=epochs, val_every=val_every,
                                   checkpoint_every=checkpoint_every, progress=True)
        self.log, self.ckpt_dir = Log(), tmp_path
        self.epoch = self.step_in_epoch = self.global_step = 0
        self.last_val, self.saved, self.fail = {}, [], fail

    def _train_epoch(self, stop):
        self.global_step += 1
        self.step_in_epoch = 1
        if self.fail and self.epoch == self.fail[0]:
            stop.aborted = self.fail[1] == "abort"
            raise KeyboardInterrupt
        return {"loss": 1.0 / self.global_step}

    def validate(self):
        return {"score": self.epoch}

    def save(self, reason):
        self.saved.append((reason, self.epoch))
        path = self.ckpt_dir / "last.pt"
        path.write_text(str(self.epoch))
        return path

    def _progress_line(self, last, with_val):
        return f"epoch {self.epoch} val {with_val}"


def test_cadence_and_records(tmp_path, capsys):
    toy = Toy(tmp_path)
    last, ckpt = toy._run_epochs()
    assert toy.epoch == 4 and last == {"loss": 0.25} and ckpt == tmp_path / "last.pt"
    assert toy.saved == [("epoch", 3), ("epoch", 4)]  # every 3rd epoch and the last
    vals = [e for ev, e in toy.log.records if ev == "val"]
    assert vals == [2, 4] and toy.last_val == {"score": 4}
    lines = capsys.readouterr().err.splitlines()
    assert lines == ["epoch 1 val False", "epoch 2 val True", "epoch 3 val False",
                     "epoch 4 val True"]


def test_ctrl_c_saves_then_stops_and_a_second_saves_nothing(tmp_path):
    toy = Toy(tmp_path, fail=(1, "interrupt"))
    with pytest.raises(TrainingInterrupted) as e:
        toy._run_epochs()
    assert toy.saved == [("interrupted", 1)] and e.value.checkpoint == tmp_path / "last.pt"
    assert ("interrupted", 1) in toy.log.records
    toy = Toy(tmp_path / "x", fail=(2, "abort"))
    (tmp_path / "x").mkdir()
    with pytest.raises(TrainingAborted) as e:
        toy._run_epochs()
    assert toy.saved == [] and e.value.checkpoint is None
    assert ("aborted", 2) in toy.log.records


def test_both_trainers_run_the_shared_loop():
    assert issubclass(Trainer, EpochLoop) and issubclass(DetectorTrainer, EpochLoop)
    assert "_run_epochs" not in vars(Trainer) and "_run_epochs" not in vars(DetectorTrainer)
