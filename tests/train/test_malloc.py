"""keep_freed_memory: freed blocks stay in the heap, in the command line's processes
and in the ones it spawns; glibc's settings stay where the user chose them."""
import os
import subprocess
import sys

import pytest

from org_pyg.train import keep_freed_memory
from org_pyg.train import malloc
from org_pyg.train.malloc import MallocSettingError

GLIBC = malloc._glibc() is not None

# 64 MiB blocks, above every threshold glibc sets by itself: each one is a fresh
# mapping, faulted in page by page, unless the freed block stays in the heap
PROBE = """
import resource, sys
from org_pyg.train.malloc import keep_freed_memory
kept = keep_freed_memory()
before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
for _ in range(8):
    block = bytearray(64 << 20)
    del block
print(kept, resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before)
"""


def _probe(**env):
    clean = {k: v for k, v in os.environ.items()
             if k not in ("ORG_PYG_MALLOC", "LD_PRELOAD", "GLIBC_TUNABLES",
                          *malloc._GLIBC_VARIABLES)}
    out = subprocess.run([sys.executable, "-c", PROBE], env={**clean, **env},
                         capture_output=True, text=True, check=True).stdout.split()
    return out[0] == "True", int(out[1])


@pytest.mark.skipif(not GLIBC, reason="the thresholds are glibc's; this C library is not glibc")
def test_freed_blocks_are_reused_instead_of_faulted_in_again():
    kept, faults = _probe()
    system, system_faults = _probe(ORG_PYG_MALLOC="system")
    assert kept and not system
    assert system_faults > 8 * (64 << 20) // 4096 // 2  # every block faulted in again
    assert faults < system_faults / 4


@pytest.mark.skipif(not GLIBC, reason="the thresholds are glibc's; this C library is not glibc")
def test_the_users_own_allocator_choice_is_left_alone():
    kept, faults = _probe(MALLOC_TRIM_THRESHOLD_="131072")
    assert not kept
    assert not _probe(GLIBC_TUNABLES="glibc.malloc.mmap_threshold=131072")[0]
    # neither an empty preload nor a tunable of something else is a choice of allocator
    assert _probe(LD_PRELOAD="", GLIBC_TUNABLES="glibc.cpu.x86_rep_movsb_threshold=4096")[0]


def test_the_setting_is_checked_and_named(monkeypatch):
    with pytest.raises(MallocSettingError, match="ORG_PYG_MALLOC.*'sometimes'"):
        keep_freed_memory("sometimes")
    monkeypatch.setenv("ORG_PYG_MALLOC", "never")
    with pytest.raises(MallocSettingError, match="'never'"):
        keep_freed_memory()
    monkeypatch.setenv("ORG_PYG_MALLOC", "system")
    assert keep_freed_memory() is False


def test_other_allocators_and_c_libraries_are_left_alone(monkeypatch):
    for name, value in (("MALLOC_MMAP_THRESHOLD_", "1"),
                        ("GLIBC_TUNABLES", "glibc.malloc.trim_threshold=1")):
        monkeypatch.setenv(name, value)
        assert keep_freed_memory("keep") is False
        monkeypatch.delenv(name)
    monkeypatch.setenv("LD_PRELOAD", "/usr/lib/x86_64-linux-gnu/libjemalloc.so.2")
    assert keep_freed_memory("keep") is False
    monkeypatch.delenv("LD_PRELOAD")
    monkeypatch.setattr(malloc.os, "confstr", lambda name: "musl 1.2")
    assert keep_freed_memory("keep") is False


def test_every_command_applies_it_and_reports_a_bad_setting(monkeypatch, capsys):
    from org_pyg import cli

    calls = []
    monkeypatch.setattr(cli, "keep_freed_memory", lambda: calls.append(1))
    assert cli.main(["configs"]) == 0
    assert calls == [1]
    monkeypatch.undo()
    monkeypatch.setenv("ORG_PYG_MALLOC", "often")
    assert cli.main(["configs"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("org-pyg configs: error: ORG_PYG_MALLOC must be one of")
    assert "Traceback" not in err
