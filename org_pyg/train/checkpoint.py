r"""Training checkpoints that survive crashes: atomic, verified, rotated.

A checkpoint file is one header line and a payload::

    org_pyg-checkpoint {"version": 1, "size": <bytes>, "sha256": "<hex>"}\n
    <payload: the torch.save serialisation of the state dict>

The state holds model, optimiser, criterion, schedule, epoch, RNG states and the
configuration. :func:`load_checkpoint` checks the size and the SHA-256 of the
payload before unpickling it, so a truncated or corrupted file is refused with a
:class:`CheckpointError` instead of loading garbage.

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
from pathlib import Path
from typing import Any, Dict, Optional, Union

import torch

from .._errors import InputError
from .._io import atomic_open

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "find_checkpoint",
           "LAST", "PREV"]

MAGIC = b"org_pyg-checkpoint "
VERSION = 1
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
    except (ValueError, KeyError, TypeError, UnicodeDecodeError) as e:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted: its header "
                              f"cannot be read ({e})") from None
    if version != VERSION:
        raise CheckpointError(f"{path}: unsupported checkpoint version {version!r} "
                              f"(expected {VERSION})")
    payload = data[end + 1:]
    if len(payload) != size:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupted: it holds "
                              f"{len(payload)} payload bytes, its header records {size}")
    got = hashlib.sha256(payload).hexdigest()
    if got != digest:
        raise CheckpointError(f"checkpoint {path} is corrupted: the SHA-256 of its payload is "
                              f"{got[:16]}..., its header records {digest[:16]}...")
    return payload


def _read(path: Path) -> Dict[str, Any]:
    """Reads and verifies ``path``; returns the state dict."""
    payload = _verified_payload(path)
    try:
        return torch.load(io.BytesIO(payload), map_location="cpu", weights_only=False)
    except Exception as e:  # unpickling errors come in many types
        raise CheckpointError(f"checkpoint {path}: payload cannot be read ({e})") from e


def load_checkpoint(path: PathLike) -> Dict[str, Any]:
    """Loads a checkpoint written by :func:`save_checkpoint` onto the CPU.

    Raises:
        CheckpointError: naming the file when it is missing, unreadable, truncated
            or its digest does not match (``prev.pt`` beside it, if any, is untouched).
    """
    return _read(Path(path))


def save_checkpoint(state: Dict[str, Any], path: PathLike, keep_previous: bool = True) -> Path:
    """Writes ``state`` to ``path`` atomically and verified (see the module doc).

    Args:
        state: any ``torch.save``-able dict.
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
        try:
            _verified_payload(Path(f.name))  # verify before anything is replaced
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
