"""The configurations shipped with the package (``org_pyg/configs/**/*.yaml``).

A built-in configuration is named by its path under ``org_pyg/configs`` without the
``.yaml`` suffix: ``synthetic/orgonly``, ``7scenes/orgposenet``,
``ablation/keep_ratios``. :func:`find_config` turns what a user gave ``--config`` (or
``--grid``) into a file: an existing path first, else a built-in name, with or
without ``.yaml``, also spelt as in a clone of the repository
(``configs/synthetic/orgonly.yaml``). ``org-pyg configs`` lists the names.

Standard library only: the command line imports this before torch.
"""
from __future__ import annotations

import difflib
import os
from pathlib import Path
from typing import List, Optional, Union

__all__ = ["CONFIG_DIR", "config_names", "config_path", "config_title", "find_config"]

#: The folder of the built-in configurations (inside the installed package).
CONFIG_DIR = Path(__file__).resolve().parent / "configs"
_SUFFIX = ".yaml"
#: Leading parts a name may carry: the repository's old top-level folder, or the
#: package folder itself (``org_pyg/configs/...``, as in a clone).
_PREFIXES = ("org_pyg/configs/", "configs/")


def config_names() -> List[str]:
    """The names of the built-in configurations, sorted (``synthetic/orgonly``, ...)."""
    if not CONFIG_DIR.is_dir():
        return []
    return sorted(p.relative_to(CONFIG_DIR).with_suffix("").as_posix()
                  for p in CONFIG_DIR.rglob(f"*{_SUFFIX}") if p.is_file())


def _as_name(text: str) -> str:
    """``text`` as a candidate built-in name: ``/`` separators, without ``./``, a
    ``configs/`` prefix or the ``.yaml`` suffix."""
    name = text.strip().replace("\\", "/")
    while name.startswith("./"):
        name = name[2:]
    for prefix in _PREFIXES:
        if name.startswith(prefix):
            name = name[len(prefix):]
            break
    if name.endswith(_SUFFIX):
        name = name[: -len(_SUFFIX)]
    return name


def config_path(name: str) -> Optional[Path]:
    """The file of the built-in configuration ``name`` (any spelling
    :func:`find_config` accepts), or ``None`` when there is none."""
    name = _as_name(name)
    return CONFIG_DIR / f"{name}{_SUFFIX}" if name in config_names() else None


def config_title(path: Union[str, os.PathLike]) -> str:
    """The first comment line of a configuration file, without the ``#`` (its
    title); ``""`` when the file does not start with a comment."""
    with open(path, encoding="utf-8") as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            return line.lstrip("#").strip() if line.startswith("#") else ""
    return ""


def _suggestions(name: str, names: List[str]) -> List[str]:
    """Built-in names close to ``name``: by the whole name when it has a folder
    (``synthetic/orgnly``), by the last part otherwise or when nothing is close
    (``orgonly`` suggests every ``*/orgonly``)."""
    close = difflib.get_close_matches(name, names, n=3, cutoff=0.75) if "/" in name else []
    if not close:
        stems: dict = {}
        for n in names:
            stems.setdefault(n.rsplit("/", 1)[-1], []).append(n)
        for stem in difflib.get_close_matches(name.rsplit("/", 1)[-1], list(stems), n=2):
            close.extend(stems[stem])
    return close


def find_config(name_or_path: Union[str, os.PathLike], what: str = "config") -> Path:
    """The configuration file ``name_or_path`` refers to.

    An existing file wins; otherwise the argument is read as the name of a built-in
    configuration: ``synthetic/orgonly``, ``synthetic/orgonly.yaml`` or
    ``configs/synthetic/orgonly.yaml``. ``what`` names the file in the error
    (``"grid"``: ``grid file not found: ...``).

    Raises:
        FileNotFoundError: naming the argument, the built-in names close to it and
            ``org-pyg configs``, which lists them all.
    """
    path = Path(name_or_path)
    if path.is_file():
        return path
    found = config_path(os.fspath(name_or_path))
    if found is not None:
        return found
    given = os.fspath(name_or_path)
    close = _suggestions(_as_name(given), config_names())
    hint = f"; did you mean {', '.join(close)}?" if close else ""
    raise FileNotFoundError(f"{what} file not found: {given} is neither a file nor a "
                            f"built-in config{hint} (`org-pyg configs` lists the "
                            f"built-in ones)")
