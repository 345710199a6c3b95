"""Fault tests: `org-pyg train` killed at random moments (SIGKILL, SIGTERM, and
SIGKILL inside a checkpoint write), and one worker of a two-process `torchrun` run
killed, then resumed with --resume each time, ends with the weights, optimiser
state and generator states of an uninterrupted run, bit for bit (CPU,
num_workers 0). The kill delays come from a seeded generator; where a kill lands
in the step sequence still depends on the machine's speed, the result must not.

Checkpoints are written every epoch (checkpoint_every is counted in epochs), so
each run has many short epochs; a kill loses at most the steps since the last
checkpoint, which the resumed run takes again.
"""
import json
import os
import random
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.train.config import dump_config
from org_pyg.train.engine import Trainer, TrainingAborted, train
from tests.train.helpers import RANDOM, assert_same_state, tiny_config

ENV = dict(os.environ, OMP_NUM_THREADS="1")
#: Seconds one launch may take before the test gives up on it.
TIMEOUT = 240

#: Runs `org-pyg train` (argv[3:]) with os.replace patched so that the process
#: SIGKILLs itself inside its argv[2]-th checkpoint write: "rotate" just before
#: prev.pt becomes a copy of the old last.pt (the new file is complete in its
#: temporary name), "publish" after that, before the new file replaces last.pt.
KILL_IN_WRITE = r"""
import os, signal, sys
from pathlib import Path
mode, nth = sys.argv[1], int(sys.argv[2])
real_replace, seen = os.replace, [0]
def replace(src, dst, *args, **kwargs):
    name = Path(dst).name
    if (mode, name) in (("rotate", "prev.pt"), ("publish", "last.pt")):
        seen[0] += 1
        if seen[0] == nth:
            os.kill(os.getpid(), signal.SIGKILL)
    return real_replace(src, dst, *args, **kwargs)
os.replace = replace
from org_pyg.cli import main
sys.exit(main(sys.argv[3:]))
"""


# --------------------------------------------------------------------------- helpers
def read_log(run: Path):
    """Every record of ``metrics.jsonl``; each line must parse and the file must
    end with a newline (no record cut by a kill)."""
    text = (run / "metrics.jsonl").read_text()
    assert text.endswith("\n"), f"metrics.jsonl ends inside a record: {text[-200:]!r}"
    return [json.loads(line) for line in text.splitlines()]


def _complete_records(log: Path):
    """The complete lines of a log another process may be appending to."""
    try:
        text = log.read_text()
    except FileNotFoundError:
        return []
    return [json.loads(line) for line in text[: text.rfind("\n") + 1].splitlines()]


class Launch:
    """One training command started in the background, logging into ``run``; its
    own records are those after the ``before`` lines the log held at its start."""

    def __init__(self, cmd, run: Path, errfile: Path):
        self.log = run / "metrics.jsonl"
        self.before = len(_complete_records(self.log))
        self.errfile = errfile
        with open(errfile, "w") as err:
            self.proc = subprocess.Popen(cmd, env=ENV, stdout=err, stderr=subprocess.STDOUT)

    def records(self):
        return _complete_records(self.log)[self.before:]

    def output(self) -> str:
        return self.errfile.read_text()[-3000:]

    def wait_for_checkpoint(self):
        """Waits for this launch's first checkpoint; returns the seconds from its
        ``start`` record to it (about one epoch)."""
        deadline = time.monotonic() + TIMEOUT
        while time.monotonic() < deadline:
            recs = self.records()
            ckpt = next((r for r in recs if r["event"] == "checkpoint"), None)
            if ckpt is not None:
                start = next(r for r in recs if r["event"] == "start")
                return max(ckpt["time"] - start["time"], 0.01)
            if self.proc.poll() is not None:
                raise AssertionError(f"exited with {self.proc.returncode} before its first "
                                     f"checkpoint:\n{self.output()}")
            time.sleep(0.01)
        self.stop()
        raise AssertionError(f"no checkpoint after {TIMEOUT} s:\n{self.output()}")

    def wait(self) -> int:
        try:
            return self.proc.wait(timeout=TIMEOUT)
        except subprocess.TimeoutExpired:
            self.stop()
            raise

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()

    def finished(self) -> bool:
        return any(r["event"] == "end" for r in self.records())

    def where(self) -> str:
        """Where the kill landed: steps logged after this launch's last checkpoint."""
        recs = self.records()
        ckpts = [i for i, r in enumerate(recs) if r["event"] == "checkpoint"]
        steps = [r["step"] for r in recs[ckpts[-1]:] if r["event"] == "step"]
        return f"checkpoint at step {recs[ckpts[-1]]['step']} + {len(steps)} steps"


def kill_at_random(launch: Launch, rng: random.Random, sig=signal.SIGKILL, pid=None):
    """Sends ``sig`` to ``pid`` (default: the launched process) after a random
    delay of 0-2.5 epochs after its first checkpoint. Returns True when the kill
    interrupted training (the attempt does not count if training had ended)."""
    epoch_s = launch.wait_for_checkpoint()
    time.sleep(rng.uniform(0.0, 2.5) * epoch_s)
    if launch.proc.poll() is None:
        os.kill(pid or launch.proc.pid, sig)
    launch.wait()
    return not launch.finished()


def assert_same_optimizer(a, b) -> None:
    assert a["param_groups"] == b["param_groups"]
    assert a["state"].keys() == b["state"].keys()
    for k, s in a["state"].items():
        assert s.keys() == b["state"][k].keys()
        for name, v in s.items():
            assert torch.equal(torch.as_tensor(v), torch.as_tensor(b["state"][k][name])), \
                (k, name)


def assert_same_rng(a, b) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert x["python"] == y["python"]
        assert x["numpy"][0] == y["numpy"][0] and np.array_equal(x["numpy"][1], y["numpy"][1])
        assert x["numpy"][2:] == y["numpy"][2:]
        assert torch.equal(x["torch"], y["torch"])


def assert_same_run(got, ref) -> None:
    """Two final checkpoints hold the same training state, bit for bit."""
    assert (got["epoch"], got["step_in_epoch"], got["global_step"]) == \
        (ref["epoch"], ref["step_in_epoch"], ref["global_step"])
    assert_same_state(got["model"], ref["model"])
    assert_same_state(got["criterion"], ref["criterion"])
    assert_same_optimizer(got["optimizer"], ref["optimizer"])
    assert got["schedule"] == ref["schedule"]
    assert_same_rng(got["rng"], ref["rng"])
    assert got["val"] == ref["val"]


def strays(ckpt_dir: Path):
    return sorted(p.name for p in ckpt_dir.glob("*.tmp")) + \
        sorted(p.name for p in ckpt_dir.glob(".*.tmp"))


# --------------------------------------------------------------------------- one process
@pytest.mark.slow
def test_sigkill_at_random_moments_resumes_bit_for_bit(scene, tmp_path):
    """Three SIGKILLs and a SIGTERM at random moments, and two SIGKILLs inside a
    checkpoint write, each followed by --resume: the final checkpoint equals that
    of an uninterrupted run. Stray temporary files do not disturb a start, and
    metrics.jsonl stays readable line by line."""
    overrides = RANDOM + ["epochs=40", "val_every=10", "checkpoint_every=1"]
    ref_cfg = tiny_config(scene, tmp_path / "ref", "orgonly", overrides)
    train(ref_cfg)  # uninterrupted, in this process (the same numbers as the command)
    ref = load_checkpoint(tmp_path / "ref" / "checkpoints" / "last.pt")

    run = tmp_path / "run"
    cfg = tiny_config(scene, run, "orgonly", overrides)
    config = tmp_path / "faults.yaml"
    config.write_text(dump_config(cfg))
    ckpts = run / "checkpoints"
    rng = random.Random(20240914)
    args = ["train", "--config", str(config)]
    # SIGKILL / SIGTERM: at a random moment; rotate / publish: inside the 2nd write
    plan = ["kill", "kill", "rotate", "term", "publish", "kill"]
    resume: list = []
    landed, n = [], 0
    for n, kind in enumerate(plan):
        if n == 2:  # what a kill inside a write leaves (older writers: last.pt.tmp)
            half = (ckpts / "last.pt").read_bytes()[:4096]
            (ckpts / ".last.pt.0badc0de.tmp").write_bytes(half)
            (ckpts / "last.pt.tmp").write_bytes(half)
        before = load_checkpoint(find_resumable(ckpts, resume))["global_step"] if resume else 0
        old_strays = strays(ckpts) if resume else []
        if kind in ("rotate", "publish"):
            launch = Launch([sys.executable, "-c", KILL_IN_WRITE, kind, "2", *args, *resume],
                            run, tmp_path / f"launch{n}.log")
            rc = launch.wait()
            assert rc == -signal.SIGKILL, f"{kind}: exited with {rc}\n{launch.output()}"
            assert not launch.finished()
            first = [r for r in launch.records() if r["event"] == "checkpoint"]
            assert len(first) == 1  # the first write completed, the second was killed
            assert set(strays(ckpts)) - set(old_strays), "the killed write leaves its .tmp"
            if kind == "rotate":  # the old last.pt is still in place
                assert load_checkpoint(ckpts / "last.pt")["global_step"] == first[0]["step"]
                resume = ["--resume"]
            else:  # prev.pt already holds the old file, which is still last.pt too
                assert load_checkpoint(ckpts / "last.pt")["global_step"] == first[0]["step"]
                assert load_checkpoint(ckpts / "prev.pt")["global_step"] == first[0]["step"]
                resume = ["--resume"]
            landed.append(f"{kind}: in the write after step {first[0]['step']}")
        else:
            sig = signal.SIGKILL if kind == "kill" else signal.SIGTERM
            launch = Launch([sys.executable, "-m", "org_pyg.cli", *args, *resume], run,
                            tmp_path / f"launch{n}.log")
            if not kill_at_random(launch, rng, sig):
                pytest.fail(f"the run ended before kill {n + 1} of {len(plan)}; raise epochs")
            assert launch.proc.returncode == -sig, launch.output()  # SIGTERM: no handler
            assert not any(r["event"] == "interrupted" for r in launch.records())
            landed.append(f"{sig.name}: {launch.where()}")
            resume = ["--resume"]
        state = load_checkpoint(find_resumable(ckpts, resume))
        assert state["global_step"] > before  # every launch got past a checkpoint
    print("\n".join(landed))

    final = Launch([sys.executable, "-m", "org_pyg.cli", *args, *resume], run,
                   tmp_path / "final.log")
    assert final.wait() == 0, final.output()
    assert_same_run(load_checkpoint(ckpts / "last.pt"), ref)

    recs = read_log(run)  # every line parses
    assert sum(r["event"] == "resume" for r in recs) == len(plan)
    assert [r["event"] for r in recs].count("end") == 1 and recs[-1]["event"] == "end"
    assert {r["step"] for r in recs if r["event"] == "step"} == set(range(1, 161))
    # the final start removed what killed writes left; a file of another name is kept
    assert strays(ckpts) == ["last.pt.tmp"]


def find_resumable(ckpts: Path, resume) -> Path:
    return Path(resume[1]) if len(resume) > 1 else ckpts / "last.pt"


def test_second_ctrl_c_aborts_and_keeps_the_last_checkpoint(scene, tmp_path):
    """docs/training.md: a second Ctrl-C aborts at once and the last checkpoint
    stays valid. Here both arrive after step 6's optimiser update, before the step
    is counted: the run must end without writing over the epoch-1 checkpoint."""
    cfg = tiny_config(scene, tmp_path, "orgonly", ["val_every=0"])  # 2 epochs of 4 steps
    trainer = Trainer(cfg)
    real, calls = trainer.scaler.update, [0]

    def update(*args, **kwargs):
        real(*args, **kwargs)
        calls[0] += 1
        if calls[0] == 6:
            for _ in range(2):  # the handler runs while sleep waits (PEP 475)
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)

    trainer.scaler.update = update
    with pytest.raises(TrainingAborted) as info:
        trainer.fit()
    assert info.value.checkpoint == tmp_path / "checkpoints" / "last.pt"
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["global_step"] == 4
    events = [json.loads(line)["event"] for line in (tmp_path / "metrics.jsonl").open()]
    assert events[-1] == "aborted" and "interrupted" not in events


# --------------------------------------------------------------------------- torchrun
def torchrun(config: Path, *args):
    return [sys.executable, "-m", "torch.distributed.run", "--standalone",
            "--nproc_per_node=2", "--monitor-interval=0.1", "-m", "org_pyg.cli", "train",
            "--config", str(config), *args]


def worker_pid(launcher_pid: int, rank: int) -> int:
    """The pid of the worker process of ``rank`` that the launcher started."""
    psutil = pytest.importorskip("psutil")  # a dependency of torch_geometric
    for child in psutil.Process(launcher_pid).children():
        try:
            if "org_pyg.cli" in child.cmdline() and child.environ().get("RANK") == str(rank):
                return child.pid
        except psutil.NoSuchProcess:
            continue
    raise AssertionError(f"no worker of rank {rank} under {launcher_pid}")


SYNC_BN = pytest.param(
    True, id="cuda-syncbn",
    marks=[pytest.mark.cuda, pytest.mark.skipif(
        torch.cuda.device_count() < 2,
        reason="sync_batchnorm: torch's SyncBatchNorm runs on accelerators only (the engine "
               "refuses it for CPU processes); this variant needs 2 CUDA devices")])


@pytest.mark.slow
@pytest.mark.parametrize("sync_batchnorm", [pytest.param(False, id="cpu-gloo"), SYNC_BN])
def test_killed_torchrun_worker_resumes(scene, tmp_path, sync_batchnorm):
    """Two processes under torchrun: rank 1 is SIGKILLed at a random moment (the
    launcher ends rank 0), the run is resumed with a new torchrun --resume, then
    rank 0 (the checkpoint writer) is SIGKILLed and the run resumed again. The
    final weights equal those of an uninterrupted two-process run: bit for bit on
    the CPU; within a tolerance on CUDA, whose kernels are not deterministic."""
    overrides = RANDOM + ["epochs=16", "batch_size=4", "val_every=0"]  # 2 steps an epoch
    if sync_batchnorm:
        overrides += ["device=cuda", "sync_batchnorm=true"]
    configs = {}
    for name in ("ref", "run"):
        configs[name] = tmp_path / f"{name}.yaml"
        configs[name].write_text(dump_config(tiny_config(scene, tmp_path / name, "orgonly",
                                                         overrides)))
    ref = Launch(torchrun(configs["ref"]), tmp_path / "ref", tmp_path / "ref.log")
    assert ref.wait() == 0, ref.output()

    rng = random.Random(20240915)
    run, resume, landed = tmp_path / "run", [], []
    for n, rank in enumerate((1, 0)):
        launch = Launch(torchrun(configs["run"], *resume), run, tmp_path / f"launch{n}.log")
        launch.wait_for_checkpoint()
        victim = worker_pid(launch.proc.pid, rank)
        assert kill_at_random(launch, rng, pid=victim), "the run ended before the kill"
        assert launch.proc.returncode != 0
        assert str(victim) in launch.output() and "SIGKILL" in launch.output()  # its report
        landed.append(f"rank {rank}: {launch.where()}")
        resume = ["--resume"]
    print("\n".join(landed))
    final = Launch(torchrun(configs["run"], *resume), run, tmp_path / "final.log")
    assert final.wait() == 0, final.output()

    got = load_checkpoint(run / "checkpoints" / "last.pt")
    want = load_checkpoint(tmp_path / "ref" / "checkpoints" / "last.pt")
    assert got["world_size"] == 2 and len(got["rng"]) == 2
    if not sync_batchnorm:
        assert_same_run(got, want)
    else:
        assert got["global_step"] == want["global_step"]
        for part in ("model", "criterion"):
            for k, v in want[part].items():
                torch.testing.assert_close(got[part][k], v, rtol=1e-3, atol=1e-5, msg=k)
    recs = read_log(run)
    assert sum(r["event"] == "resume" for r in recs) == 2
    assert recs[-1]["event"] == "end" and recs[-1]["step"] == 32
