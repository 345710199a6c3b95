"""Mixed precision in training and evaluation: the ``amp`` field, autocast in the
Trainer and in ``predict``, the GradScaler in checkpoints, exact resumption."""
from pathlib import Path

import pytest
import torch
import yaml

from org_pyg.eval.prediction import predict
from org_pyg.train.builders import build_dataset
from org_pyg.train.checkpoint import load_checkpoint
from org_pyg.train.config import ConfigError, TrainConfig, config_to_dict, load_config
from org_pyg.train.engine import Trainer, TrainingInterrupted, autocast, train
from tests.train.helpers import RANDOM, assert_same_state, tiny_config

BF16 = ["amp=bf16", "val_every=0"]


# --------------------------------------------------------------------------- config
def test_amp_defaults_to_off_and_is_in_the_config_dict():
    cfg = TrainConfig()
    assert cfg.amp == "off"
    assert config_to_dict(load_config(None, ["amp=bf16"]))["amp"] == "bf16"


def test_amp_rejects_unknown_values_naming_the_field():
    with pytest.raises(ConfigError, match=r"amp: expected one of \['off', 'auto', 'bf16', 'fp16'\]"):
        load_config(None, ["amp=fp8"])


def test_fp16_on_the_cpu_is_a_config_error_naming_the_field():
    with pytest.raises(ConfigError, match=r"amp: .*fp16.*CUDA only"):
        load_config(None, ["device=cpu", "amp=fp16"])
    if not torch.cuda.is_available():
        with pytest.raises(ConfigError, match=r"amp: "):
            load_config(None, ["amp=fp16"])  # device: auto resolves to the CPU here


def test_autocast_helper():
    cpu = torch.device("cpu")
    with autocast(cpu, "bf16"):
        assert torch.is_autocast_enabled("cpu")
        assert torch.get_autocast_dtype("cpu") == torch.bfloat16
        assert (torch.ones(2, 2) @ torch.ones(2, 2)).dtype == torch.bfloat16
    with autocast(cpu, "off"):
        assert not torch.is_autocast_enabled("cpu")
    with pytest.raises(ValueError, match="amp"):
        autocast(cpu, "half")


# --------------------------------------------------------------------------- auto
def _cpu_bf16(monkeypatch, native: bool):
    """Makes the CPU look as if it had (or lacked) AMX / AVX-512 BF16."""
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: native)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)


@pytest.mark.parametrize("native, expected", [(True, "bf16"), (False, "off")])
def test_auto_picks_bf16_only_where_the_cpu_computes_it(monkeypatch, native, expected):
    from org_pyg._amp import native_bf16, resolve_amp

    _cpu_bf16(monkeypatch, native)
    assert native_bf16("cpu") is native
    assert resolve_amp("auto", "cpu") == expected
    for amp in ("off", "bf16"):  # explicit values are kept whatever the machine
        assert resolve_amp(amp, torch.device("cpu")) == amp
    with autocast(torch.device("cpu"), "auto"):
        assert torch.is_autocast_enabled("cpu") is native
    with pytest.raises(ValueError, match="amp: expected one of"):
        resolve_amp("half", "cpu")


def test_the_config_accepts_exactly_the_modes_autocast_knows():
    from org_pyg._amp import AMP_DTYPES
    from org_pyg.train.config import AMP_MODES  # kept apart: the config imports no torch

    assert set(AMP_MODES) == {"auto", *AMP_DTYPES}


def test_this_machine_is_read_from_its_cpu_flags():
    from org_pyg._amp import native_bf16

    info = Path("/proc/cpuinfo")
    if not info.exists():
        pytest.skip("no /proc/cpuinfo to compare with (not Linux)")
    flags = info.read_text().split()
    assert native_bf16("cpu") == ("amx_tile" in flags or "avx512_bf16" in flags)


@pytest.mark.parametrize("native, expected", [(True, "bf16"), (False, "off")])
def test_an_auto_run_records_the_precision_it_trained_in(scene, tmp_path, monkeypatch,
                                                         native, expected):
    _cpu_bf16(monkeypatch, native)
    cfg = tiny_config(scene, tmp_path / "run", "orgonly", ["amp=auto", "val_every=0",
                                                           "epochs=1"])
    trainer = Trainer(cfg)
    assert trainer.cfg.amp == expected and cfg.amp == "auto"  # the caller's config is kept
    result = trainer.fit()
    assert load_checkpoint(result["checkpoint"])["config"]["amp"] == expected
    assert yaml.safe_load((tmp_path / "run" / "config.yaml").read_text())["amp"] == expected
    # resuming with amp: auto on the same machine changes nothing
    more = tiny_config(scene, tmp_path / "run", "orgonly", ["amp=auto", "val_every=0",
                                                            "epochs=2"])
    resumed = Trainer(more, resume=True)
    assert resumed.changes.get("amp") is None and "epochs" in resumed.changes


# --------------------------------------------------------------------------- training
@pytest.mark.parametrize("model", ["orgonly", "orgposenet"])
def test_bf16_training_runs_under_autocast_and_keeps_float32_state(scene, tmp_path, model,
                                                                   monkeypatch):
    cfg = tiny_config(scene, tmp_path / "run", model, BF16 + ["epochs=1"])
    trainer = Trainer(cfg)
    seen = []
    original = trainer.criterion.forward

    def spy(pred, target):  # the loss is computed under autocast, on low-precision output
        seen.append((torch.is_autocast_enabled("cpu"), pred.dtype))
        return original(pred, target)

    monkeypatch.setattr(trainer.criterion, "forward", spy)
    result = trainer.fit()
    assert seen and all(on and dtype == torch.bfloat16 for on, dtype in seen)
    assert all(torch.isfinite(torch.tensor(v)) for v in result["train"].values())
    state = load_checkpoint(result["checkpoint"])
    assert state["config"]["amp"] == "bf16"
    assert "scaler" in state and state["scaler"] == {}  # bf16 needs no loss scaling
    for k, v in state["model"].items():
        if v.is_floating_point():
            assert v.dtype == torch.float32, k
    for s in state["optimizer"]["state"].values():
        for name, v in s.items():
            if torch.is_tensor(v) and v.is_floating_point() and v.dim():
                assert v.dtype == torch.float32, name


def test_bf16_training_differs_from_float32_but_stays_close(scene, tmp_path):
    full = train(tiny_config(scene, tmp_path / "fp32", "orgonly", ["val_every=0", "epochs=1"]))
    half = train(tiny_config(scene, tmp_path / "bf16", "orgonly", BF16 + ["epochs=1"]))
    a = load_checkpoint(full["checkpoint"])["model"]
    b = load_checkpoint(half["checkpoint"])["model"]
    w = "head.fc_t.weight"
    assert not torch.equal(a[w], b[w])  # autocast really changed the arithmetic
    assert (a[w] - b[w]).abs().max() < 0.05 * a[w].abs().max()
    assert abs(full["train"]["loss"] - half["train"]["loss"]) < 0.1 * abs(full["train"]["loss"])


@pytest.fixture(scope="module")
def reference(scene, tmp_path_factory):
    """An uninterrupted 2-epoch bf16 run."""
    out = tmp_path_factory.mktemp("full")
    train(tiny_config(scene, out, "orgonly", RANDOM + BF16))
    return load_checkpoint(out / "checkpoints" / "last.pt")


def test_bf16_resume_after_an_epoch_is_exact(scene, reference, tmp_path):
    train(tiny_config(scene, tmp_path, "orgonly", RANDOM + BF16 + ["epochs=1"]))
    first = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert first["global_step"] == 4
    assert not torch.equal(first["model"]["head.fc_t.weight"],
                           reference["model"]["head.fc_t.weight"])
    result = train(tiny_config(scene, tmp_path, "orgonly", RANDOM + BF16), resume=True)
    assert result["steps"] == 8
    got = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert_same_state(got["model"], reference["model"])
    assert_same_state(got["criterion"], reference["criterion"])


def test_bf16_ctrl_c_mid_epoch_resumes_exactly(scene, reference, tmp_path):
    def interrupt(epoch, step):
        if (epoch, step) == (1, 1):
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted):
        train(tiny_config(scene, tmp_path, "orgonly", RANDOM + BF16), on_step=interrupt)
    assert load_checkpoint(tmp_path / "checkpoints" / "last.pt")["global_step"] == 5
    train(tiny_config(scene, tmp_path, "orgonly", RANDOM + BF16), resume=True)
    got = load_checkpoint(tmp_path / "checkpoints" / "last.pt")
    assert_same_state(got["model"], reference["model"])


# --------------------------------------------------------------------------- evaluation
def test_predict_runs_under_the_trained_autocast_and_can_turn_it_off(scene, tmp_path,
                                                                     monkeypatch):
    cfg = tiny_config(scene, tmp_path / "run", "orgonly", BF16 + ["epochs=1"])
    trainer = Trainer(cfg)
    trainer.fit()
    model, dataset = trainer.model, build_dataset(cfg, "test", train=False)
    seen = []
    original = model.forward

    def spy(*args, **kwargs):
        out = original(*args, **kwargs)
        seen.append(out.dtype)
        return out

    monkeypatch.setattr(model, "forward", spy)
    low = predict(model, dataset, torch.device("cpu"), amp=cfg.amp)
    assert seen and set(seen) == {torch.bfloat16}
    seen.clear()
    full = predict(model, dataset, torch.device("cpu"), amp="off")
    assert seen and set(seen) == {torch.float32}
    assert low.t.dtype == full.t.dtype
    assert not (low.t == full.t).all()
    scale = abs(full.t).max() + 1e-6
    assert abs(low.t - full.t).max() < 0.05 * scale
    with pytest.raises(ValueError, match="amp: fp16 runs on CUDA only"):
        predict(model, dataset, torch.device("cpu"), amp="fp16")


# --------------------------------------------------------------------------- CUDA
@pytest.mark.cuda
@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device on this machine")
@pytest.mark.parametrize("amp", ["fp16", "bf16"])
def test_cuda_amp_training_and_resume(scene, tmp_path, amp):
    over = [f"amp={amp}", "device=cuda", "val_every=0"]
    ref = train(tiny_config(scene, tmp_path / "ref", "orgonly", over))
    ref_state = load_checkpoint(ref["checkpoint"])
    assert torch.isfinite(torch.tensor(ref["train"]["loss"]))
    if amp == "fp16":
        assert ref_state["scaler"] and ref_state["scaler"]["scale"] > 0
    else:
        assert ref_state["scaler"] == {}
    train(tiny_config(scene, tmp_path / "run", "orgonly", over + ["epochs=1"]))
    train(tiny_config(scene, tmp_path / "run", "orgonly", over), resume=True)
    got = load_checkpoint(tmp_path / "run" / "checkpoints" / "last.pt")
    assert got["scaler"] == ref_state["scaler"]
    for k, v in ref_state["model"].items():
        # cuDNN / atomics may differ in the last bits between runs
        assert torch.allclose(got["model"][k].float(), v.float(), rtol=1e-3, atol=1e-4), k
