"""Atomic file writes: the one place the package replaces a file on disk.

Every writer goes through :func:`atomic_open` (or its two shorthands
:func:`atomic_write` and :func:`atomic_write_json`):

1. the new content goes to a temporary file ``.<name>.<random>.tmp`` in the
   target's own folder (same file system, so the rename below is atomic);
2. the temporary file is flushed and ``fsync`` ed, then closed;
3. ``os.replace`` renames it onto the target (atomic on POSIX and on Windows);
4. the folder is ``fsync`` ed where the platform allows it (POSIX), so the
   rename itself survives a power cut.

What survives what: a crash, a kill or an exception at any moment leaves either
the old file (or no file, if there was none) or the complete new one at the
target, never a partial one. An exception is re-raised after the temporary file
is removed; a hard kill (``SIGKILL``, power loss) can leave at most one stray
``.<name>.*.tmp`` file next to the target, which no reader looks at.

The target's parent folders are created if missing (every caller did so or
wrote into an existing folder). The new file gets the permissions a plain
``open(path, "w")`` would give it (``0o666`` less the umask), not ``mkstemp``'s
``0o600``. Text is encoded (UTF-8 unless told) and written as is: no newline
translation on any platform.

Standard library only (layer 0).
"""
from __future__ import annotations

import contextlib
import json
import os
import secrets
from pathlib import Path
from typing import IO, Any, Iterator, Union

__all__ = ["atomic_open", "atomic_write", "atomic_write_json"]

PathLike = Union[str, os.PathLike]

_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0)


def _fsync_dir(folder: Path) -> None:
    """``fsync`` a folder so a rename in it is durable; a no-op where folders
    cannot be opened (Windows) or synced."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _create_temp(path: Path) -> Path:
    """Create ``.<name>.<random>.tmp`` next to ``path`` exclusively (mode 0o666
    less the umask, like ``open``) and return its path; the caller opens it."""
    while True:
        tmp = path.with_name(f".{path.name}.{secrets.token_hex(4)}.tmp")
        try:
            fd = os.open(tmp, _FLAGS, 0o666)
        except FileExistsError:  # pragma: no cover - a 32-bit name collision
            continue
        os.close(fd)
        return tmp


def _publish(tmp: Path, path: Path, overwrite: bool) -> None:
    if not overwrite:
        try:  # a hard link never replaces: exclusive even against a concurrent writer
            os.link(tmp, path)
        except FileExistsError:
            raise
        except OSError:  # a file system without hard links: check, then rename
            if path.exists():
                raise FileExistsError(f"{path} already exists") from None
        else:
            os.unlink(tmp)
            return
    os.replace(tmp, path)


@contextlib.contextmanager
def atomic_open(path: PathLike, mode: str = "wb", *, encoding: str = "utf-8",
                overwrite: bool = True) -> Iterator[IO[Any]]:
    """Open a temporary file for writing; on a clean exit it becomes ``path``.

    ``with atomic_open(p) as f: np.savez(f, ...)`` publishes ``p`` only after the
    block returns and the data is on disk; if the block raises, ``p`` is left as
    it was and the temporary file is removed (see the module doc). ``f.name`` is
    the temporary file's path (e.g. to read it back before it is published).

    Args:
        path: the target.
        mode: ``"wb"`` (bytes) or ``"w"`` (text, ``encoding``, no newline
            translation).
        encoding: for text mode.
        overwrite: replace an existing ``path`` (default). If False, an existing
            ``path`` raises :class:`FileExistsError` and is left alone; the check
            is a hard link, so it holds against a concurrent writer too (a plain
            check-then-rename where the file system has no hard links).
    """
    if mode not in ("wb", "w"):
        raise ValueError(f"atomic_open: mode must be 'wb' or 'w', got {mode!r}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _create_temp(path)
    try:
        text = mode == "w"
        with open(tmp, mode, encoding=encoding if text else None,
                  newline="" if text else None) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        _publish(tmp, path, overwrite)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    _fsync_dir(path.parent)


def atomic_write(path: PathLike, data: Union[bytes, str], *, encoding: str = "utf-8",
                 overwrite: bool = True) -> Path:
    """Write ``data`` (bytes, or text encoded with ``encoding``) to ``path``
    atomically (see the module doc and :func:`atomic_open`); returns ``path``."""
    if isinstance(data, str):
        data = data.encode(encoding)
    elif not isinstance(data, (bytes, bytearray, memoryview)):
        raise TypeError(f"atomic_write: data must be bytes or str, got {type(data).__name__}")
    path = Path(path)
    with atomic_open(path, "wb", overwrite=overwrite) as f:
        f.write(data)
    return path


def atomic_write_json(path: PathLike, obj: Any, **json_kwargs: Any) -> Path:
    """``json.dumps(obj, **json_kwargs)`` plus a final newline, written to ``path``
    atomically. The object is serialised before anything touches the disk, so an
    unserialisable one raises and leaves ``path`` alone."""
    return atomic_write(path, json.dumps(obj, **json_kwargs) + "\n")
