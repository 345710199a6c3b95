"""What the two training commands (``train``, ``train-detector``) share: the
``--resume`` / ``--overwrite`` conflict and the messages of an interrupted run."""
from __future__ import annotations

import sys
from typing import Callable, Optional


def resume_conflict(command: str, args) -> Optional[int]:
    """Exit status 2, with the message, when both ``--resume`` and ``--overwrite``
    are given; ``None`` when they are not."""
    if args.resume and args.overwrite:
        print(f"org-pyg {command}: error: --resume continues a run and --overwrite starts "
              f"it over; give one of them", file=sys.stderr)
        return 2
    return None


def run_interruptible(command: str, fit: Callable[[], dict]):
    """``(fit(), None)``, or ``(None, 130)`` after Ctrl-C, having said how to resume
    (one Ctrl-C saved a checkpoint; a second one aborted without saving)."""
    from org_pyg.train.engine import TrainingAborted, TrainingInterrupted

    try:
        return fit(), None
    except TrainingInterrupted as e:
        print(f"org-pyg {command}: interrupted; resume with --resume (checkpoint "
              f"{e.checkpoint})", file=sys.stderr)
    except TrainingAborted as e:
        where = (f"resume from the last checkpoint with --resume ({e.checkpoint})"
                 if e.checkpoint else "no checkpoint was written yet")
        print(f"org-pyg {command}: aborted by a second Ctrl-C, nothing saved; {where}",
              file=sys.stderr)
    return None, 130
