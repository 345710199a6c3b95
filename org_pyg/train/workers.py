"""What a training worker process starts with (the ``initializer`` of the process
pools of ``org-pyg demo``, ``org-pyg ablate`` and the accuracy benchmark): the
allocator setting of :func:`~org_pyg.train.malloc.keep_freed_memory`, and a watch
on the parent process.

A pool's workers outlive a parent that is killed (``kill``, a scheduler's time
limit, an out-of-memory kill): only Ctrl-C reaches the whole process group. An
orphaned worker would go on training into its run folder, beside the run that a
``--resume`` starts there. :func:`stop_with_parent` interrupts the worker as Ctrl-C
would (the trainer saves its checkpoint and stops); :func:`run_in_worker`, the
task wrapper, then ends the worker, and the watch ends it after a grace period if
the task has not stopped."""
from __future__ import annotations

import _thread
import os
import threading
import time
from typing import Optional

from .malloc import keep_freed_memory

__all__ = ["worker_initializer", "run_in_worker", "stop_with_parent"]

#: Seconds between two looks at the parent process.
POLL_SECONDS = 1.0
#: Seconds the interrupted worker has to save and stop before it is ended.
GRACE_SECONDS = 60.0
#: Set once the worker's parent has exited.
_orphaned = threading.Event()


def stop_with_parent(poll: float = POLL_SECONDS, grace: float = GRACE_SECONDS,
                     parent: Optional[int] = None) -> None:
    """Starts a daemon thread that raises :class:`KeyboardInterrupt` in this
    process's main thread once its parent has exited, and ends the process
    (exit status 1) ``grace`` seconds later if it is still running. ``parent``: the
    pid the parent had when it started this process (default: the parent now), so
    that a parent that exits before this runs is noticed too."""
    parent = os.getppid() if parent is None else parent

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(poll)
        _orphaned.set()
        _thread.interrupt_main()
        time.sleep(grace)
        os._exit(1)

    threading.Thread(target=watch, name="stop-with-parent", daemon=True).start()


def worker_initializer(parent: Optional[int] = None) -> None:
    """The initializer of a training worker process: keeps freed memory for reuse
    and stops the worker with its parent (give the pool
    ``initargs=(os.getpid(),)``)."""
    keep_freed_memory()
    stop_with_parent(parent=parent)


def run_in_worker(fn, *args):
    """``fn(*args)``, in a worker started with :func:`worker_initializer`: a worker
    whose parent has exited ends as soon as ``fn`` has stopped (else the pool's loop
    would wait for the next task of a parent that is gone)."""
    try:
        return fn(*args)
    finally:
        if _orphaned.is_set():
            os._exit(1)
