"""Command line: ``org-pyg <command> ...``.

Each command is a module of :mod:`org_pyg.experiments` (or its ``commands``
subpackage) with ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``,
importing nothing heavy at module level, so ``org-pyg --help`` and
``org-pyg CMD --help`` import neither torch nor torch_geometric. Errors about what
the user gave (:data:`org_pyg._errors.INPUT_ERRORS`) are printed here, once, as
``org-pyg CMD: error: ...``; anything else is a bug and keeps its traceback.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
import warnings
from typing import Optional, Sequence

from ._errors import INPUT_ERRORS
from .train.malloc import keep_freed_memory

#: Command name → the module that defines it, in ``--help`` order.
COMMANDS = {
    "stats": "org_pyg.experiments.commands.stats",
    "prepare": "org_pyg.experiments.commands.prepare",
    "detect": "org_pyg.experiments.commands.detect",
    "synth": "org_pyg.experiments.commands.synth",
    "configs": "org_pyg.experiments.commands.configs",
    "train": "org_pyg.experiments.commands.train",
    "eval": "org_pyg.experiments.commands.evaluate",
    "plot": "org_pyg.experiments.commands.plot",
    "demo": "org_pyg.experiments.demo",
    "ablate": "org_pyg.experiments.ablate",
    "predict": "org_pyg.experiments.commands.predict",
    "checkpoint": "org_pyg.experiments.commands.checkpoint",
    "train-detector": "org_pyg.experiments.commands.train_detector",
    "eval-detector": "org_pyg.experiments.commands.eval_detector",
}


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="org-pyg", description="Object Relation Graph camera relocalization: data, "
        "detection, training, evaluation and the synthetic benchmark.")
    parser.add_argument("--version", action="version", version=f"org-pyg {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, module_name in COMMANDS.items():
        module = importlib.import_module(module_name)
        p = sub.add_parser(name, help=module.HELP, description=module.HELP)
        module.add_arguments(p)
        p.set_defaults(_run=module.run)
    return parser


#: The last line of a traceback: ``package.module.SomeError: the message``.
_EXCEPTION_LINE = re.compile(r"^[A-Za-z_][\w.]*(Error|Exception|Interrupt)\w*: (.*)$")


def error_message(e: BaseException) -> str:
    """The message of ``e``; for an error raised in a DataLoader worker, which
    PyTorch re-raises with the worker's traceback folded into the message, the
    original message alone."""
    text = str(e)
    if "DataLoader worker" not in text or "Original Traceback" not in text:
        return text
    lines = text.rstrip().splitlines()
    for i in range(len(lines) - 1, -1, -1):
        found = _EXCEPTION_LINE.match(lines[i])
        if found:
            return "\n".join([found.group(2)] + lines[i + 1:])
    return text


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "_run", None) is None:
        parser.print_help()
        return 2
    def show(message, category, filename, lineno, file=None, line=None):
        # a warning is one line that names what it is about, not the code that warned
        print(f"org-pyg {args.command}: warning: {message}", file=sys.stderr)

    shown = warnings.showwarning
    warnings.showwarning = show
    try:
        keep_freed_memory()  # this process; spawned worker pools apply it as their initializer
        return int(args._run(args) or 0)
    except INPUT_ERRORS as e:
        # bad input (a config, a data file, a checkpoint), named by the message
        print(f"org-pyg {args.command}: error: {error_message(e)}", file=sys.stderr)
        return 1
    finally:
        warnings.showwarning = shown


if __name__ == "__main__":
    sys.exit(main())
