r"""A run folder and the checkpoints in it: never start a second run on top of a
first one, and never pair a checkpoint with a configuration of another network.

* :func:`prepare_new_run`: a folder that already holds a run (checkpoints or
  ``metrics.jsonl``) is refused unless the caller asks to overwrite it, in which
  case the old run's checkpoints, log and ``config.yaml`` are removed first, so two
  runs' metrics are never mixed.
* :func:`architecture`: the part of a configuration that fixes the network's
  weights (``model.name``, ``model.kwargs`` but ``backbone_weights``, ``model.org``
  with ``num_classes: auto`` resolved), as stored in every checkpoint.
* :func:`config_for_checkpoint` (evaluation): the configuration with the
  checkpoint's architecture wherever the file and ``--set`` did not give a value;
  one they gave that differs is an error naming both values.
* :func:`check_resume` (``--resume``): any change of the architecture is refused;
  other changes (batch size, learning rate, epochs, ...) are allowed and returned,
  so the engine can print and record them.
"""
from __future__ import annotations

import copy
import dataclasses
import re
import shutil
import sys
from pathlib import Path
from typing import Any, Dict, List, Mapping, Optional

from .._io import atomic_write
from ..pose.models import model_kind
from .builders import org_config
from .checkpoint import LAST, PREV
from .config import (AUTO, ConfigError, TrainConfig, config_from_dict, config_to_dict, is_set,
                     set_keys)

__all__ = ["RunExistsError", "prepare_new_run", "remove_stray_temporaries",
           "changed_settings", "record_resume_changes", "architecture", "architecture_of_checkpoint",
           "config_for_checkpoint", "check_resume", "flat_differences"]

#: Constructor arguments that do not change the weights' shapes or meaning.
NOT_ARCHITECTURE = frozenset({"backbone_weights"})
#: Settings that differ between two invocations of one run without changing it.
NOT_COMPARED = frozenset({"progress", "log_every"})


class RunExistsError(ConfigError):
    """The output folder already holds a run."""


def _run_files(run_dir: Path) -> List[Path]:
    ckpt = run_dir / "checkpoints"
    return [p for p in (ckpt / LAST, ckpt / PREV, run_dir / "metrics.jsonl") if p.exists()]


def prepare_new_run(run_dir, overwrite: bool = False) -> None:
    """Makes ``run_dir`` ready for a run started from scratch.

    Raises:
        RunExistsError: when it already holds a run and ``overwrite`` is false.
    """
    run_dir = Path(run_dir)
    found = _run_files(run_dir)
    if not found:
        return
    if not overwrite:
        raise RunExistsError(
            f"output {run_dir} already holds a run ({', '.join(p.name for p in found)}); "
            f"continue it with --resume, start over in it with --overwrite (its checkpoints "
            f"and metrics are deleted), or set another output")
    shutil.rmtree(run_dir / "checkpoints", ignore_errors=True)
    shutil.rmtree(run_dir / "tb", ignore_errors=True)
    for name in ("metrics.jsonl", "config.yaml"):
        (run_dir / name).unlink(missing_ok=True)
    for extra in run_dir.glob("config.resume-*.yaml"):
        extra.unlink()


#: The temporary files of :func:`org_pyg._io.atomic_open` (``.<name>.<8 hex>.tmp``) and
#: of the checkpoint rotation (``.prev.pt.link.tmp``): what a kill inside a write leaves.
_STRAY = re.compile(r"^\..+\.([0-9a-f]{8}|link)\.tmp$")


def remove_stray_temporaries(run_dir) -> List[Path]:
    """Removes the temporary files that a kill inside a write left in ``run_dir`` and
    its ``checkpoints/`` folder (no reader looks at them); returns those removed.
    Called by the one process that writes the run, when it starts or resumes."""
    removed = []
    for folder in (Path(run_dir), Path(run_dir) / "checkpoints"):
        if not folder.is_dir():
            continue
        for p in folder.iterdir():
            if _STRAY.match(p.name) and p.is_file():
                p.unlink(missing_ok=True)
                removed.append(p)
    return removed


def architecture(cfg: TrainConfig, resolve: bool = False) -> Dict[str, Any]:
    """``{"name", "kwargs", "org"}`` of the network a configuration builds (``org``
    is ``None`` for a model that takes no graphs); with ``resolve``,
    ``num_classes: auto`` is counted from the dataset, as training stores it."""
    org = None
    if model_kind(cfg.model.name).takes_graphs:
        org = dataclasses.asdict(org_config(cfg) if resolve else cfg.model.org)
    return {"name": cfg.model.name.lower(),
            "kwargs": {k: v for k, v in cfg.model.kwargs.items() if k not in NOT_ARCHITECTURE},
            "org": org}


def architecture_of_checkpoint(state: Mapping[str, Any]) -> Optional[Dict[str, Any]]:
    """The architecture a checkpoint was trained with (``None`` for a file without
    one, e.g. written by an older version)."""
    stored = state.get("architecture")
    if stored is not None:
        return stored
    config = state.get("config")
    if not isinstance(config, Mapping) or "model" not in config:
        return None
    model = config["model"]
    return {"name": str(model.get("name", "")).lower(),
            "kwargs": {k: v for k, v in (model.get("kwargs") or {}).items()
                       if k not in NOT_ARCHITECTURE},
            "org": model.get("org")}


def _flat(d: Any, prefix: str) -> Dict[str, Any]:
    if isinstance(d, Mapping):
        out: Dict[str, Any] = {}
        for k, v in d.items():
            out.update(_flat(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(d, tuple):
        d = list(d)
    return {prefix: d}


def flat_differences(a: Mapping[str, Any], b: Mapping[str, Any]) -> Dict[str, tuple]:
    """Dotted key → ``(a's value, b's value)`` where two nested mappings differ."""
    fa, fb = _flat(a, ""), _flat(b, "")
    return {k: (fa.get(k), fb.get(k)) for k in sorted(set(fa) | set(fb))
            if fa.get(k) != fb.get(k)}


def _describe(key: str, saved, given) -> str:
    if key == "model.name":
        return f"checkpoint trained as {saved}; the config says {given}"
    return f"checkpoint trained with {key} = {saved!r}; the config says {given!r}"


def _architecture_differences(saved: Dict[str, Any], cfg: TrainConfig) -> Dict[str, tuple]:
    diff = flat_differences({"model": saved}, {"model": architecture(cfg)})
    # num_classes: auto matches the number training counted (and is replaced by it)
    return {k: v for k, v in diff.items()
            if not (k == "model.org.num_classes" and v[1] == AUTO and isinstance(v[0], int))}


def config_for_checkpoint(cfg: TrainConfig, state: Mapping[str, Any],
                          checkpoint: Path) -> TrainConfig:
    """The configuration to evaluate ``checkpoint`` with: ``cfg`` with the
    checkpoint's architecture where ``cfg``'s file and overrides set nothing, and
    ``num_classes`` as resolved in training.

    Raises:
        ConfigError: naming the checkpoint, the key and both values where the
            configuration sets an architecture value the checkpoint was not trained
            with (``checkpoint trained as orgonly; the config says posenet``).
    """
    saved = architecture_of_checkpoint(state)
    if saved is None:
        return cfg
    diff = _architecture_differences(saved, cfg)
    conflicts = [k for k in diff if is_set(cfg, k)]
    if conflicts:
        k = "model.name" if "model.name" in conflicts else conflicts[0]
        more = f" (and {len(conflicts) - 1} more)" if len(conflicts) > 1 and k != "model.name" \
            else ""
        raise ConfigError(f"{checkpoint}: {_describe(k, *diff[k])}{more}; drop the setting "
                          f"to take the checkpoint's, or evaluate with the run's config.yaml")
    num_classes = (saved.get("org") or {}).get("num_classes")
    auto = cfg.model.org.num_classes == AUTO and isinstance(num_classes, int)
    if not diff and not auto:
        return cfg
    data = config_to_dict(cfg)
    model = data["model"]
    model["name"] = saved["name"]
    model["kwargs"] = {**{k: v for k, v in model["kwargs"].items() if k in NOT_ARCHITECTURE},
                       **copy.deepcopy(saved["kwargs"])}
    if saved.get("org") is not None:
        model["org"] = copy.deepcopy(saved["org"])  # num_classes as counted in training
    out = config_from_dict(data, f"{checkpoint} (architecture) + the config")
    out.given = set_keys(cfg)
    return out


def changed_settings(saved: Any, now: Mapping[str, Any]) -> Dict[str, tuple]:
    """The settings (dotted key → ``(the run's value, the new value)``) that a resumed
    run changes against the configuration its checkpoint stored (``saved``; nothing
    when it stored none), leaving out the cosmetic ones and the architecture
    (``model.*``, checked separately)."""
    if not isinstance(saved, Mapping):
        return {}
    return {k: v for k, v in flat_differences(saved, now).items()
            if k.split(".")[0] not in NOT_COMPARED and not k.startswith("model.")}


def record_resume_changes(run_dir, changes: Mapping[str, tuple], step: int,
                          config_text: str) -> None:
    """Writes ``config.resume-<step>.yaml`` (``config.yaml`` keeps the run's first
    settings) and prints the changed settings in one line; nothing when none changed."""
    if not changes:
        return
    name = f"config.resume-{step}.yaml"
    atomic_write(Path(run_dir) / name, config_text)
    listed = ", ".join(f"{k} {old!r} -> {new!r}" for k, (old, new) in changes.items())
    print(f"resuming with changed settings: {listed} (recorded in {name})", file=sys.stderr)


def check_resume(cfg: TrainConfig, state: Mapping[str, Any],
                 checkpoint: Path) -> Dict[str, tuple]:
    """The settings ``cfg`` changes against the run ``checkpoint`` belongs to:
    dotted key → ``(the run's value, the new value)``.

    Raises:
        ConfigError: when the architecture differs (a network of other weights
            cannot continue the run).
    """
    saved = architecture_of_checkpoint(state)
    if saved is not None:
        diff = _architecture_differences(saved, cfg)
        if diff:
            k = "model.name" if "model.name" in diff else next(iter(diff))
            raise ConfigError(f"cannot resume {checkpoint}: {_describe(k, *diff[k])}; the "
                              f"architecture of a run cannot change (start a new run in "
                              f"another output, or resume with the run's config.yaml)")
    return changed_settings(state.get("config"), config_to_dict(cfg))
