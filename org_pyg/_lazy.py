"""Lazy package facades (PEP 562): a package lists its public names and the
submodule each lives in; a name's submodule is imported on first access, so
importing the package itself stays cheap (no torch for the command line's
``--help``, no torchvision for ``org_pyg.data``)."""
from __future__ import annotations

import importlib
from typing import Callable, Dict, Iterable, List, Tuple


def attach(package: str, submodules: Iterable[str] = (),
           names: Dict[str, str] | None = None) -> Tuple[Callable, Callable, List[str]]:
    """``(__getattr__, __dir__, __all__)`` for the package ``package``.

    Args:
        package: the package's ``__name__``.
        submodules: submodules reachable as attributes (``org_pyg.nn``).
        names: public name → the submodule (relative to ``package``) defining it,
            or ``"submodule:attribute"`` for a name the submodule defines under
            another name.
    """
    submodules = tuple(submodules)
    names = dict(names or {})
    public = [*names, *(m for m in submodules if m not in names)]

    def __getattr__(name: str):
        if name in names:
            module, _, attr = names[name].partition(":")
            return getattr(importlib.import_module(f"{package}.{module}"), attr or name)
        if name in submodules:
            return importlib.import_module(f"{package}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> List[str]:
        return sorted(public)

    return __getattr__, __dir__, public
