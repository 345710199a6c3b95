"""A stand-in for one task of the demo's scheduler (``demo._train_all``), in a module
of its own so that the worker processes it runs in import nothing heavy."""
import os
import resource
import time


def allocation_faults() -> int:
    """The page faults of allocating and freeing eight 64 MiB blocks in this process:
    about 130 000 where each block is a fresh mapping, a few where it is reused."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(8):
        block = bytearray(64 << 20)
        del block
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def scheduled(name, what, common, threads, quiet, warm, solo_threads, alone, flag):
    """The task named in ``common["slow"]`` runs until the scheduler says it is
    alone (10 s at most), the others return at once."""
    deadline = time.monotonic() + 10
    while name == common["slow"] and not os.path.exists(flag) and time.monotonic() < deadline:
        time.sleep(0.02)
    return {"alone": alone, "told_alone": flag is not None and os.path.exists(flag),
            "warm": warm is not None,
            "what": what, "faults": allocation_faults() if common.get("probe") else None}
