r"""Training checkpoints that survive crashes and run no code: atomic, verified,
rotated, loaded with PyTorch's weights-only unpickler.

A checkpoint file is one header line and a payload::

    org_pyg-checkpoint {"version": 2, "size": <bytes>, "sha256": "<hex>"}\n
    <payload: the torch.save serialisation of the state dict>

The state holds model, optimiser, criterion, schedule, epoch, RNG states and the
configuration, as tensors and plain containers only (dicts, lists, tuples, str,
int, float, bool, None): no class of this package or of NumPy is pickled, so no
class has to be registered with ``torch.serialization.add_safe_globals``.
:func:`load_checkpoint` checks the size and the SHA-256 of the payload (against
truncation and corruption), then reads it with ``torch.load(weights_only=True)``,
which refuses every other object *before* constructing it, so a crafted file
cannot run code: it is refused with a :class:`CheckpointError` naming the file.

Version 1 files (written before the payload was restricted) pickled NumPy's RNG
state and are refused the same way; ``org-pyg checkpoint upgrade FILE --trust``
(:func:`upgrade_checkpoint`) converts a file one trusts, once.
:func:`check_training_state` turns a well-formed file of the wrong content into
one line naming the file and the key.

:func:`save_checkpoint` writes a temporary ``.<name>.*.tmp`` in the same folder
(through :func:`org_pyg._io.atomic_open`), flushes and ``fsync`` s it, reads it
back and verifies it, then makes ``prev.pt`` a hard link to (or a copy of) the
existing file, which stays in place, and renames the new one onto it
(``os.replace`` is atomic on POSIX), and ``fsync`` s the folder. So ``last.pt``
exists at every moment: a crash while writing leaves the old ``last.pt`` intact,
plus at most a stray temporary file.
"""
from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
from collections import OrderedDict
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Union

import numpy as np

import torch

from .._errors import InputError
from .._io import atomic_open

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "find_checkpoint",
           "upgrade_checkpoint", "check_training_state", "load_weights", "to_plain",
           "load_resume_state",
           "LAST", "PREV"]

MAGIC = b"org_pyg-checkpoint "
#: 2: the payload holds tensors and plain containers only; 1: it may hold NumPy objects.
VERSION = 2
READABLE_VERSIONS = (1, 2)
LAST = "last.pt"
PREV = "prev.pt"

PathLike = Union[str, os.PathLike]


class CheckpointError(InputError, RuntimeError):
    """A checkpoint file is missing, truncated, corrupted or not one of ours."""


def _serialise(state: Dict[str, Any]) -> bytes:
    buf = io.BytesIO()
    torch.save(state, buf)
    return buf.getvalue()


def _verified_payload(path: Path) -> bytes:
    """The payload of ``path`` after checking its header, size and digest."""
    if not path.is_file():
        raise CheckpointError(f"checkpoint not found: {path}")
    data = path.read_bytes()
    if not data.startswith(MAGIC):
        raise CheckpointError(f"{path} is not an org_pyg training checkpoint (expected a file "
                              f"starting with {MAGIC.decode().strip()!r}; read it with "
                              f"org_pyg.train.load_checkpoint)")
    end = data.find(b"\n")
    try:
        header = json.loads(data[len(MAGIC):end].decode())
        size, digest = int(header["size"]), str(header["sha256"])
        version = header.get("version")
    except (ValueError, KeyError, TypeError, OverflowError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted: its header "
                              f"cannot be read ({e})") from None
    if version not in READABLE_VERSIONS:
        raise CheckpointError(f"{path}: unsupported checkpoint version {version!r} "
                              f"(expected one of {', '.join(map(str, READABLE_VERSIONS))})")
    payload = data[end + 1:]
    if len(payload) != size:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted: it holds "
                              f"{len(payload)} payload bytes, its header records {size}")
    got = hashlib.sha256(payload).hexdigest()
    if got != digest:
        raise CheckpointError(f"checkpoint {path} is corrupted: the SHA-256 of its payload is "
                              f"{got[:16]}..., its header records {digest[:16]}...")
    return payload


def _header_version(path: Path) -> Any:
    with open(path, "rb") as f:
        line = f.readline(4096)
    try:
        return json.loads(line[len(MAGIC):].decode()).get("version")
    except (ValueError, AttributeError, UnicodeDecodeError):
        return None


def _first_line(e: BaseException) -> str:
    return next((ln.strip() for ln in str(e).splitlines() if ln.strip()), type(e).__name__)


def _refused(path: Path, e: pickle.UnpicklingError) -> CheckpointError:
    """The error for a payload that the weights-only unpickler refuses."""
    found = re.search(r"GLOBAL ([\w.]+)", str(e))
    what = f" ({found.group(1)})" if found else ""
    msg = (f"{path} holds objects that are not allowed in a checkpoint{what}; nothing in it "
           f"was run (a checkpoint holds tensors and plain containers only)")
    if _header_version(path) == 1:
        msg += ("; it was written by an older org_pyg (checkpoint version 1), which stored "
                "NumPy objects: if you trust where it came from, convert it once with "
                "`org-pyg checkpoint upgrade FILE --trust`")
    return CheckpointError(msg)


def _deserialise(payload: bytes, path: Path, trusted: bool) -> Any:
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=not trusted)
    except pickle.UnpicklingError as e:
        if trusted:
            raise CheckpointError(f"checkpoint {path}: payload cannot be read "
                                  f"({_first_line(e)})") from None
        raise _refused(path, e) from None
    except Exception as e:  # a corrupt archive inside a valid container, and worse
        raise CheckpointError(f"checkpoint {path}: payload cannot be read "
                              f"({type(e).__name__}: {_first_line(e)})") from None


def _read(path: Path, trusted: bool = False) -> Any:
    """Reads and verifies ``path``; returns the unpickled payload."""
    state = _deserialise(_verified_payload(path), path, trusted)
    return to_plain(state) if trusted else state


def load_checkpoint(path: PathLike, trusted: bool = False) -> Dict[str, Any]:
    """Loads a checkpoint written by :func:`save_checkpoint` onto the CPU.

    The payload is read with ``torch.load(weights_only=True)``: tensors and plain
    containers only, and nothing in the file is run.

    Args:
        path: the checkpoint file.
        trusted: **unsafe**: unpickle the payload with ``weights_only=False``, which
            runs any code the file holds, then convert it to plain containers
            (:func:`to_plain`). Only for a file you wrote yourself with an older
            version (checkpoint version 1); :func:`upgrade_checkpoint` converts it
            once, so that this is never needed again.

    Returns:
        the state dict.

    Raises:
        CheckpointError: naming the file when it is missing, unreadable, truncated,
            its digest does not match, it holds objects other than tensors and plain
            containers, or it is not a dict (``prev.pt`` beside it, if any, is
            untouched).
    """
    path = Path(path)
    state = _read(path, trusted)
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a training checkpoint: its payload is a "
                              f"{type(state).__name__}, not a dict of named entries")
    return state


def to_plain(obj: Any) -> Any:
    """``obj`` with NumPy arrays as tensors and NumPy scalars as Python numbers, in
    containers of the same shape: what the weights-only unpickler accepts."""
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind == "u" and obj.dtype.itemsize > 1:  # portable torch dtypes
            obj = obj.astype(np.int64)
        return torch.from_numpy(np.array(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, dict):
        out = {k: to_plain(v) for k, v in obj.items()}
        if isinstance(obj, OrderedDict):  # a module's state dict, with its versions
            out = OrderedDict(out)
            if hasattr(obj, "_metadata"):
                out._metadata = obj._metadata
        return out
    if isinstance(obj, (list, tuple)) and type(obj) in (list, tuple):
        return type(obj)(to_plain(v) for v in obj)
    return obj


def upgrade_checkpoint(path: PathLike, trust: bool = False,
                       out: Optional[PathLike] = None) -> Optional[Path]:
    """Rewrites a checkpoint of an older version, which the safe loader refuses, in
    the current format. **Unsafe**: reading the old file runs any code it holds, so
    ``trust=True`` must say that you trust it.

    Args:
        path: the old file.
        trust: required; the caller's statement that the file is trusted.
        out: where to write (default: ``path`` itself, after the original is kept as
            ``<stem>.v1<suffix>`` beside it).

    Returns:
        the file written, or ``None`` when ``path`` already loads safely.
    """
    path = Path(path)
    if not trust:
        raise CheckpointError(f"{path}: upgrading reads the file with the unsafe loader, "
                              f"which runs any code it holds; pass --trust (trust=True) "
                              f"only for a file you trust")
    try:
        load_checkpoint(path)
        return None
    except CheckpointError as e:
        if "not allowed" not in str(e):
            raise
    state = load_checkpoint(path, trusted=True)
    target = Path(out) if out is not None else path
    if out is None:
        backup = path.with_name(f"{path.stem}.v1{path.suffix}")
        if backup.exists():
            raise CheckpointError(f"{path}: {backup} exists already; move it away or "
                                  f"give --out")
        _keep_as(path, backup)
    save_checkpoint(state, target, keep_previous=False)
    return target


def check_training_state(state: Any, path: PathLike,
                         keys: Mapping[str, type] = None) -> Dict[str, Any]:
    """``state`` when it is a training state of the expected shape, else a
    :class:`CheckpointError` naming ``path`` and the key.

    Args:
        state: a loaded checkpoint.
        path: its file, for the message.
        keys: required entries and their types (default: ``model``, a dict of
            tensors, which is what evaluation needs; see :data:`RESUME_KEYS`).
    """
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: not a training checkpoint: its payload is a "
                              f"{type(state).__name__}, not a dict")
    for key, kind in (keys or EVAL_KEYS).items():
        if key not in state:
            raise CheckpointError(f"{path}: not a training checkpoint: key {key!r} is "
                                  f"missing")
        value = state[key]
        if kind is int and isinstance(value, bool) or not isinstance(value, kind):
            raise CheckpointError(f"{path}: key {key!r} is a {type(value).__name__}, "
                                  f"expected a {kind.__name__}")
    weights = state.get("model")
    if isinstance(weights, dict):
        bad = next((k for k, v in weights.items()
                    if not isinstance(k, str) or not isinstance(v, torch.Tensor)), None)
        if bad is not None:
            raise CheckpointError(f"{path}: key 'model' must map parameter names to "
                                  f"tensors; entry {bad!r} holds a "
                                  f"{type(weights[bad]).__name__}")
    for key in ("config", "architecture", "pose_stats"):
        if state.get(key) is not None and not isinstance(state[key], dict):
            raise CheckpointError(f"{path}: key {key!r} is a {type(state[key]).__name__}, "
                                  f"expected a dict")
    return state


#: What evaluation reads: the weights.
EVAL_KEYS: Dict[str, type] = {"model": dict}
#: What ``--resume`` reads.
RESUME_KEYS: Dict[str, type] = {
    "model": dict, "criterion": dict, "optimizer": dict, "schedule": dict, "epoch": int,
    "step_in_epoch": int, "global_step": int, "rng": list}


def load_weights(module: torch.nn.Module, weights: Mapping[str, Any], path: PathLike,
                 key: str = "model", what: Optional[str] = None) -> None:
    """``module.load_state_dict(weights)`` with one line naming ``path`` and
    ``key`` (and the first mismatching entries) when the weights do not fit.

    Works for modules, optimisers and anything with ``load_state_dict``."""
    what = what or type(module).__name__
    if isinstance(module, torch.nn.Module):
        own = module.state_dict()
        missing = [k for k in own if k not in weights]
        unexpected = [k for k in weights if k not in own]
        shapes = [f"{k}: file {tuple(weights[k].shape)} vs model {tuple(own[k].shape)}"
                  for k in weights if k in own and isinstance(weights[k], torch.Tensor)
                  and weights[k].shape != own[k].shape]
        parts = [f"{len(v)} {label} ({', '.join(v[:3])}{' ...' if len(v) > 3 else ''})"
                 for label, v in (("missing", missing), ("unexpected", unexpected),
                                  ("with other shapes", shapes)) if v]
        if parts:
            raise CheckpointError(f"{path}: key {key!r} does not fit {what}: "
                                  + "; ".join(parts))
    try:
        module.load_state_dict(weights)
    except (RuntimeError, ValueError, KeyError, TypeError, IndexError) as e:
        raise CheckpointError(f"{path}: key {key!r} does not fit {what}: "
                              f"{_first_line(e)}") from None


def save_checkpoint(state: Dict[str, Any], path: PathLike, keep_previous: bool = True) -> Path:
    """Writes ``state`` to ``path`` atomically and verified (see the module doc).

    Args:
        state: a dict of tensors and plain containers (what
            ``torch.load(weights_only=True)`` reads back; NumPy arrays: see
            :func:`to_plain`). Anything else fails verification, and nothing is
            replaced.
        path: the target, e.g. ``run/checkpoints/last.pt``.
        keep_previous: move an existing ``path`` to ``prev.pt`` in the same folder
            (``<stem>.prev.pt`` when ``path`` is not called ``last.pt``).

    Returns:
        the path written.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = _serialise(state)
    header = json.dumps({"version": VERSION, "size": len(payload),
                         "sha256": hashlib.sha256(payload).hexdigest()})
    with atomic_open(path, "wb") as f:  # removes the temporary file if anything raises
        f.write(MAGIC + header.encode() + b"\n")
        f.write(payload)
        f.flush()
        os.fsync(f.fileno())  # on disk before it is verified and the old file is moved
        try:  # verify before anything is replaced, with the loader that will read it
            _deserialise(_verified_payload(Path(f.name)), Path(f.name), trusted=False)
        except CheckpointError as e:
            raise CheckpointError(f"writing {path} failed verification; the previous "
                                  f"checkpoint is kept ({e})") from e
        if keep_previous and path.exists():
            prev = path.with_name(PREV if path.name == LAST
                                  else f"{path.stem}.prev{path.suffix}")
            _keep_as(path, prev)
    return path


def _keep_as(path: Path, prev: Path) -> None:
    """Makes ``prev`` a copy of ``path`` while ``path`` stays in place, so that at
    every moment of a checkpoint write ``last.pt`` exists (the old one until the new
    one replaces it): a hard link where the file system has them, else a copy."""
    tmp = prev.with_name(f".{prev.name}.link.tmp")
    tmp.unlink(missing_ok=True)
    try:
        os.link(path, tmp)
    except OSError:
        import shutil

        shutil.copyfile(path, tmp)
    try:
        os.replace(tmp, prev)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def load_resume_state(spec, run_dir: PathLike, keys: Mapping[str, type]):
    """``(path, state)`` of the checkpoint a ``--resume`` names (see
    :func:`find_checkpoint`), checked for ``keys``.

    Raises:
        CheckpointError: ``cannot resume: ...`` naming the file, and ``prev.pt`` beside
            it when that one is there to resume from instead.
    """
    path = find_checkpoint(spec, run_dir)
    try:
        state = load_checkpoint(path)
    except CheckpointError as e:
        prev = path.with_name(PREV)
        hint = (f"; the previous checkpoint {prev} is kept: resume from it with "
                f"--resume {prev}" if prev.exists() and prev != path else "")
        raise CheckpointError(f"cannot resume: {e}{hint}") from e
    return path, check_training_state(state, path, keys)


def find_checkpoint(spec: Optional[PathLike], run_dir: PathLike) -> Path:
    """Resolves a ``--resume`` / ``--checkpoint`` argument: a file, a run folder
    (its ``checkpoints/last.pt``) or ``None`` (``run_dir``'s)."""
    if spec is None:
        return Path(run_dir) / "checkpoints" / LAST
    p = Path(spec)
    if p.is_dir():
        sub = p / "checkpoints" / LAST
        return sub if sub.exists() or not (p / LAST).exists() else p / LAST
    return p
