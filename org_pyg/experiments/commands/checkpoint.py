"""``org-pyg checkpoint upgrade``: rewrite a checkpoint of an older version, which
the safe loader refuses, in the current format
(:func:`org_pyg.train.checkpoint.upgrade_checkpoint`)."""
from __future__ import annotations

import argparse

HELP = "convert a checkpoint written by an older org_pyg (UNSAFE: only for files you trust)"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.description = (
        "upgrade FILE: UNSAFE: reads FILE with the unpickler that runs any code the file "
        "holds, then writes it back as tensors and plain containers, which every later "
        "load reads safely. Use it only on a file you wrote yourself or otherwise trust; "
        "--trust says that you do.")
    p.add_argument("action", choices=("upgrade",),
                   help="upgrade: rewrite a version-1 checkpoint in the current format")
    p.add_argument("file", help="the old checkpoint file")
    p.add_argument("--trust", action="store_true",
                   help="required: you trust FILE (loading it may run code it holds)")
    p.add_argument("--out", default=None,
                   help="write here instead (default: FILE itself, the original kept as "
                        "<stem>.v1<suffix> beside it)")


def run(args: argparse.Namespace) -> int:
    from org_pyg.train.checkpoint import upgrade_checkpoint

    written = upgrade_checkpoint(args.file, trust=args.trust, out=args.out)
    if written is None:
        print(f"{args.file} already loads safely; nothing to do")
    else:
        print(f"wrote {written}")
    return 0
