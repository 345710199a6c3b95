"""Fuzz every reader of user files with many more cases than the tests do.

For each reader of ``tests/fuzz/readers.py`` (detection ``.npz``, pose, split,
intrinsics, instance, timestamp, INS, stats, YAML config, ``--set`` and grid files,
colour / depth / instance / Bayer PNGs), hypothesis draws ``--examples`` mutated
files (the strategies of ``tests/fuzz/strategies.py``) and each is read once. A case
ends in a correct load, in one of the package's errors naming the file (and the
field), or in anything else: another exception, a wrong load or a message that does
not name the file. The table counts them; the script exits with status 1 when the
"other" column is not all zeros, and prints the first case of each kind of other
outcome (exception type and where it was raised).

Usage::

    python benchmarks/fuzz_readers.py --examples 2000
    python benchmarks/fuzz_readers.py --examples 50 --readers "pose .txt (read_pose_file)"
"""
from __future__ import annotations

import argparse
import collections
import datetime
import os
import platform
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Dict, Optional, Sequence

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # the strategies live with the tests: tests/fuzz/

from hypothesis import HealthCheck, given, seed, settings  # noqa: E402

from tests.fuzz.readers import READERS, Reader, good_file, run_case, strategy  # noqa: E402


def fuzz(reader: Reader, examples: int, rng_seed: int) -> Dict[str, object]:
    """Counts of ``load`` / ``error`` / ``other`` over ``examples`` cases of
    ``reader``, the first case of each kind of ``other`` outcome and the slowest
    case's seconds."""
    counts = collections.Counter()
    others: Dict[str, str] = {}  # a signature (type, where raised) → its first case
    slowest = [0.0]
    with tempfile.TemporaryDirectory(prefix="fuzz-") as tmp:
        folder = Path(tmp)
        # the valid file loads, and the imports it needs are not timed as a case
        assert run_case(reader, folder, good_file(reader)) == "load", reader.name

        @seed(rng_seed)
        @settings(max_examples=examples, deadline=None, database=None,
                  suppress_health_check=list(HealthCheck))
        @given(strategy(reader, folder))
        def one(case):
            data, field = case
            t0 = time.perf_counter()
            try:
                counts[run_case(reader, folder, data, field)] += 1
            except Exception as e:  # noqa: BLE001  (counted and shown, never raised)
                counts["other"] += 1
                frame = traceback.extract_tb(e.__traceback__)[-1]
                key = f"{type(e).__name__} at {Path(frame.filename).name}:{frame.lineno}"
                others.setdefault(key, f"{str(e)[:300]}\n    file bytes: {data[:120]!r}")
            slowest[0] = max(slowest[0], time.perf_counter() - t0)

        one()
    return {"cases": sum(counts.values()), "load": counts["load"], "error": counts["error"],
            "other": counts["other"], "others": others, "slowest": slowest[0]}


def machine() -> str:
    """CPU model, whether it has AMX / AVX512-BF16, core count and versions."""
    model, flags = platform.processor() or "unknown CPU", set()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
            elif line.startswith("flags"):
                flags = set(line.split(":", 1)[1].split())
    except OSError:
        pass
    amx = "AMX" if any(f.startswith("amx") for f in flags) else "no AMX"
    bf16 = "AVX512-BF16" if "avx512_bf16" in flags else "no AVX512-BF16"
    import hypothesis

    return (f"{model} ({amx}, {bf16}), {os.cpu_count()} cores, Python "
            f"{platform.python_version()}, hypothesis {hypothesis.__version__}")


def table(rows: Sequence[Dict[str, object]]) -> str:
    lines = ["| reader | cases | correct loads | project errors | other exceptions | "
             "slowest case (s) |", "|---|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['reader']} | {r['cases']} | {r['load']} | {r['error']} | "
                     f"{r['other']} | {r['slowest']:.2f} |")
    total = {k: sum(r[k] for r in rows) for k in ("cases", "load", "error", "other")}
    lines.append(f"| **all** | {total['cases']} | {total['load']} | {total['error']} | "
                 f"{total['other']} | {max((r['slowest'] for r in rows), default=0):.2f} |")
    return "\n".join(lines)


def main(argv: Optional[Sequence[str]] = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--examples", type=int, default=2000, help="cases per reader")
    parser.add_argument("--seed", type=int, default=0, help="hypothesis seed")
    parser.add_argument("--readers", nargs="*", default=None,
                        help="only these readers (names as in the table)")
    args = parser.parse_args(argv)
    names = {r.name for r in READERS}
    unknown = sorted(set(args.readers or ()) - names)
    if unknown:
        parser.error(f"unknown reader(s) {unknown}; known: {sorted(names)}")
    chosen = [r for r in READERS if args.readers is None or r.name in args.readers]
    t0 = time.perf_counter()
    rows = []
    for reader in chosen:
        rows.append({"reader": reader.name, **fuzz(reader, args.examples, args.seed)})
        print(f"{reader.name}: {rows[-1]['cases']} cases", file=sys.stderr, flush=True)
    print(f"Fuzzed readers, {args.examples} examples each, seed {args.seed}, "
          f"{datetime.date.today().isoformat()}, {time.perf_counter() - t0:.0f} s on "
          f"{machine()}\n")
    print(table(rows))
    bad = [r for r in rows if r["other"]]
    for r in bad:
        print(f"\n{r['reader']}: other outcomes (the first case of each kind):")
        for key, case in r["others"].items():
            print(f"  {key}: {case}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
