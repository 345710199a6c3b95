"""A stand-in for one task of the demo's scheduler (``demo._train_all``), in a module
of its own so that the worker processes it runs in import nothing heavy."""
import os
import time


def scheduled(name, what, common, threads, quiet, warm, solo_threads, alone, flag):
    """The task named in ``common["slow"]`` runs until the scheduler says it is
    alone (10 s at most), the others return at once."""
    deadline = time.monotonic() + 10
    while name == common["slow"] and not os.path.exists(flag) and time.monotonic() < deadline:
        time.sleep(0.02)
    return {"alone": alone, "told_alone": flag is not None and os.path.exists(flag),
            "warm": warm is not None,
            "what": what}
