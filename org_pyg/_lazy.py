"""Lazy package facades (PEP 562): a package lists its public names and the
submodule each lives in; a name's submodule is imported on first access, so
importing the package itself stays cheap (no torch for the command line's
``--help``, no torchvision for ``org_pyg.data``)."""
from __future__ import annotations

import importlib
from typing import Callable, Dict, Iterable, List, Tuple


def attach(package: str, submodules: Iterable[str] = (),
           names: Dict[str, str] | None = None,
           base: str | None = None) -> Tuple[Callable, Callable, List[str]]:
    """``(__getattr__, __dir__, __all__)`` for the package (or module) ``package``.

    Args:
        package: the package's ``__name__``.
        submodules: submodules reachable as attributes (``org_pyg.nn``).
        names: public name → the submodule (relative to ``base``) defining it,
            or ``"submodule:attribute"`` for a name the submodule defines under
            another name. A name may not also be a submodule: the attribute would be
            the name's object at first access and the submodule once imported.
        base: the package the submodules are relative to (default: ``package``; a
            module re-exporting a sibling package's names gives its parent).
    """
    submodules = tuple(submodules)
    names = dict(names or {})
    clash = sorted(set(names) & set(submodules))
    if clash:
        raise ValueError(f"{package}: {clash} would be both a submodule and a name")
    base = base or package
    public = [*names, *submodules]

    def __getattr__(name: str):
        if name in names:
            module, _, attr = names[name].partition(":")
            return getattr(importlib.import_module(f"{base}.{module}"), attr or name)
        if name in submodules:
            return importlib.import_module(f"{base}.{name}")
        raise AttributeError(f"module {package!r} has no attribute {name!r}")

    def __dir__() -> List[str]:
        return sorted(public)

    return __getattr__, __dir__, public
