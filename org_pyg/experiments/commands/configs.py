"""``org-pyg configs``: list the built-in configurations, or print one.

``org-pyg configs`` prints one line per configuration, sorted by name: the name
(what ``--config`` takes) and the title (the first comment line of the file);
``--path`` adds the file between them. ``org-pyg configs NAME --path`` prints the
file of one, and
``org-pyg configs synthetic/orgonly > my.yaml`` copies one to customise.
"""
from __future__ import annotations

import argparse
import os
import sys

HELP = "list the built-in configurations (--config NAME), or print one to copy"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("name", nargs="?", default=None,
                   help="a configuration to print (e.g. synthetic/orgonly); "
                        "without it, the list")
    p.add_argument("--path", action="store_true",
                   help="also print the file of each configuration (with NAME: only its path)")


def run(args: argparse.Namespace) -> int:
    try:
        return _run(args)
    except BrokenPipeError:  # `org-pyg configs | head`: the reader is gone, not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no error at exit
        return 0


def _run(args: argparse.Namespace) -> int:
    from org_pyg._configs import config_names, config_path, config_title, find_config

    if args.name is not None:
        try:
            path = find_config(args.name)
        except FileNotFoundError as e:
            print(f"org-pyg configs: error: {e}", file=sys.stderr)
            return 1
        if args.path:
            print(path)
        else:
            sys.stdout.write(path.read_text(encoding="utf-8"))
        return 0
    names = config_names()
    if not names:
        print("org-pyg configs: error: no built-in configurations found (the package "
              "was installed without its data files)", file=sys.stderr)
        return 1
    paths = {name: config_path(name) for name in names}
    width = max(len(n) for n in names)
    path_width = max(len(str(p)) for p in paths.values())
    for name, path in paths.items():
        where = f"{str(path):<{path_width}}  " if args.path else ""
        print(f"{name:<{width}}  {where}{config_title(path)}".rstrip())
    return 0
