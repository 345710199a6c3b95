"""Helpers shared by the benchmark scripts: timing, a description of the machine and
the Markdown section each script keeps in ``docs/benchmarks.md``."""
from __future__ import annotations

import datetime
import platform
import statistics
import time
from pathlib import Path
from typing import Callable, Optional, Sequence

import torch

from org_pyg import _optional
from org_pyg._io import atomic_write


def _cpu():
    """CPU model name and flag set from /proc/cpuinfo (empty flags where unreadable)."""
    cpu = platform.processor() or "unknown CPU"
    flags: set = set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and cpu == (platform.processor() or "unknown CPU"):
                cpu = line.split(":", 1)[1].strip()
            elif line.startswith("flags") and not flags:
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return cpu, flags


def bf16_hardware() -> str:
    """Which bf16 matmul hardware this CPU has, in words."""
    flags = _cpu()[1]
    if "amx_bf16" in flags or "amx_tile" in flags:
        return "this CPU has AMX"
    if "avx512_bf16" in flags:
        return "this CPU has AVX-512 BF16, no AMX"
    return "this CPU has neither, so bf16 matmuls are emulated and the target does not apply"


def machine() -> str:
    """CPU model, torch thread count, Python / torch versions and optional accelerators."""
    cpu, flags = _cpu()
    if flags:  # what decides the precision `auto` picks and the kernels' speed
        found = [name for flag, name in (("amx_tile", "AMX"), ("avx512_bf16", "AVX-512 BF16"),
                                         ("avx512f", "AVX-512"), ("avx2", "AVX2"))
                 if flag in flags]
        cpu += f" ({', '.join(found) if found else 'no AVX2'}; no AMX)" \
            if "amx_tile" not in flags else f" ({', '.join(found)})"
    return (f"{cpu}, {torch.get_num_threads()} torch threads, Python "
            f"{platform.python_version()}, torch {torch.__version__}, "
            f"accelerators {_optional.available()}")


def median_ms(fn: Callable[[], object], reps: int, warmup: int = 2,
              sync: Optional[Callable[[], None]] = None) -> float:
    """Median wall time of ``fn()`` in milliseconds over ``reps`` calls after
    ``warmup`` untimed ones; ``sync`` (e.g. ``torch.cuda.synchronize``) is called
    before each clock read so asynchronous device work is counted."""
    sync = sync or (lambda: None)
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def mean_std(values: Sequence[Optional[float]], digits: int) -> str:
    """``"mean ± std"`` of the values that are not ``None`` (one value: itself;
    none: ``"n/a"``), with ``digits`` decimals."""
    vals = [v for v in values if v is not None]
    if not vals:
        return "n/a"
    if len(vals) == 1:
        return f"{vals[0]:.{digits}f}"
    return f"{statistics.mean(vals):.{digits}f} ± {statistics.stdev(vals):.{digits}f}"


def markers(name: str):
    """The begin / end comments delimiting benchmark ``name``'s section."""
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def write_section(path: Path, body: str, name: str) -> None:
    """Replace the section of benchmark ``name`` in ``path`` (or append it), atomically."""
    begin, end = markers(name)
    path = Path(path)
    text = path.read_text() if path.exists() else "# Benchmarks\n"
    section = f"{begin}\n{body}\n{end}"
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        text = head + section + rest.split(end, 1)[1]
    else:
        text = text.rstrip("\n") + "\n\n" + section + "\n"
    atomic_write(path, text)


def header(title: str, script: str, argv_text: str, machine_text: Optional[str] = None) -> str:
    """The title, command, date and machine lines that open a section."""
    cmd = f"python benchmarks/{script}" + (f" {argv_text}" if argv_text else "")
    return (f"## {title}\n\nCommand: `{cmd}` (also `make bench`)  \n"
            f"Date: {datetime.date.today().isoformat()}  \n"
            f"Machine: {machine_text or machine()}")
