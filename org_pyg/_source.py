"""Which code produced a result: a digest of the package's source."""
from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Optional, Union


def source_digest(root: Optional[Union[str, Path]] = None) -> str:
    """The first 12 hex digits of a SHA-256 over the ``.py`` and ``.yaml`` files under
    ``root`` (default: the installed ``org_pyg``) with their relative paths: which
    code trained a run, where there is no git checkout. ``__pycache__`` is left out."""
    root = Path(__file__).parent if root is None else Path(root)
    digest = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.suffix in (".py", ".yaml")
                       and "__pycache__" not in p.parts):
        digest.update(path.relative_to(root).as_posix().encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()[:12]
