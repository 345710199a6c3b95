"""Running the ablation: each cell resolved against the base and checked against
its folder, trained (or resumed, or skipped), evaluated, in this process or in
worker processes, and the report rewritten after each cell."""
from __future__ import annotations

import dataclasses
import json
import multiprocessing as mp
import os
import sys
import time
from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait
from pathlib import Path
from typing import Any, Dict, Optional, Sequence

import torch

from ..._source import source_digest
from ...eval.prediction import to_json
from ...train.builders import org_config
from ...train.checkpoint import LAST
from ...train.config import config_to_dict
from ...train.engine import train
from ...train.workers import run_in_worker, worker_initializer
from ..evaluate import evaluate
from .grid import (BASE_CELL, COSMETIC_KEYS, AblationError, Cell, PathLike, _flatten,
                   cell_config, default_grid, fingerprint, load_grid, select_cells)
from .table import format_value, write_json_atomic, write_outputs


def _read_json(path: Path) -> Optional[Dict[str, Any]]:
    if not path.is_file():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise AblationError(f"{path}: not valid JSON ({e}); delete it to redo that step") \
            from None


def _log(msg: str, quiet: bool) -> None:
    if not quiet:
        print(f"[ablate] {msg}", file=sys.stderr, flush=True)


def _summary(evaluation) -> Dict[str, Any]:
    """The part of an :class:`~org_pyg.eval.prediction.Evaluation` a cell's result keeps."""
    keys = ("overall", "sequences", "frames", "split", "epoch", "checkpoint", "keep_ratio",
            "ms_per_frame", "dcre")
    metrics = to_json(evaluation.metrics())
    return {k: metrics[k] for k in keys if k in metrics}


def _num_classes(cfg) -> Optional[int]:
    """The class count of a non-scalar class encoding (``auto`` resolved), else ``None``."""
    org = org_config(cfg)
    if org.class_encoding == "scalar":
        return None
    return org.num_classes


def _train_cell(cfg, cell_dir: Path, quiet: bool) -> Dict[str, Any]:
    """Trains (or resumes, or skips when ``trained.json`` exists) the cell's run."""
    marker = cell_dir / "trained.json"
    done = _read_json(marker)
    if done is not None:
        return {**done, "trained_now": False}
    ckpt = Path(cfg.output) / "checkpoints" / LAST
    resume = ckpt.is_file()
    _log(f"{cell_dir.name}: {'resuming training from ' + str(ckpt) if resume else 'training'}"
         f" ({cfg.epochs} epochs)", quiet)
    t0 = time.perf_counter()
    # the cell's folder holds this cell's configuration (checked before), so a run
    # that stopped before its first checkpoint is started over
    result = train(cfg, resume=True if resume else None, overwrite=not resume)
    info = {"epochs": result["epochs"], "steps": result["steps"],
            "checkpoint": str(result["checkpoint"]), "resumed": resume,
            "seconds": time.perf_counter() - t0, "val": result.get("val")}
    write_json_atomic(marker, info)
    return {**info, "trained_now": True}


@dataclasses.dataclass
class _Prepared:
    """A cell resolved against the base: its config, fingerprint and folders."""

    cell: Cell
    cfg: Any
    fingerprint: str
    cell_dir: Path
    train_dir: Path

    @property
    def result_path(self) -> Path:
        return self.cell_dir / "result.json"

    @property
    def spec_path(self) -> Path:
        return self.cell_dir / "cell.json"


def _prepare(cell: Cell, base_config, overrides, out: Path) -> _Prepared:
    cell_dir = out / "cells" / cell.name
    cfg = cell_config(base_config, overrides, cell)
    train_dir = out / "cells" / (BASE_CELL if cell.test_only else cell.name) / "run"
    cfg.output = str(train_dir)
    return _Prepared(cell, cfg, fingerprint(config_to_dict(cfg)), cell_dir, train_dir)


def _spec_is_current(p: _Prepared, spec: Optional[Dict[str, Any]]) -> bool:
    """Whether the cell's stored ``cell.json`` is this configuration's: its fingerprint
    as written, or as its config gives it now (a folder written before a setting
    existed stores a fingerprint without it; the setting counts as its default)."""
    return spec is not None and (spec.get("fingerprint") == p.fingerprint
                                 or fingerprint(spec.get("config") or {}) == p.fingerprint)


def _finished(p: _Prepared) -> Optional[Dict[str, Any]]:
    done = _read_json(p.result_path)
    if done is None:
        return None
    if done.get("fingerprint") == p.fingerprint:
        return done
    spec = _read_json(p.spec_path)  # the result of the cell.json written with it
    if (spec is not None and spec.get("fingerprint") == done.get("fingerprint")
            and _spec_is_current(p, spec)):
        return done
    return None


def _check_folder(p: _Prepared) -> None:
    spec = _read_json(p.spec_path)
    if spec is None or _spec_is_current(p, spec):
        return
    then = _flatten(spec.get("config") or {})
    now = _flatten(config_to_dict(p.cfg))
    changed = [f"{k}: {then.get(k)!r} -> {now.get(k)!r}" for k in sorted(set(then) | set(now))
               if k not in COSMETIC_KEYS and then.get(k) != now.get(k)]
    raise AblationError(
        f"cell {p.cell.name!r}: {p.spec_path} was written for another configuration "
        f"({'; '.join(changed[:6]) or 'fingerprint ' + str(spec.get('fingerprint'))}"
        f"{' ...' if len(changed) > 6 else ''}); use another --out or delete {p.cell_dir}")


def run_ablation(base_config: Optional[PathLike], out: PathLike,
                 overrides: Sequence[str] = (), cells: Optional[Sequence[str]] = None,
                 grid: Optional[PathLike] = None, quiet: bool = False, jobs: int = 1,
                 threads: Optional[int] = None) -> Dict[str, Any]:
    """Runs the grid and writes ``DIR/ablation.md`` and ``DIR/ablation.json``.

    Every cell of the grid is resolved first: a selected cell whose folder holds
    another configuration is an error before anything runs. The table lists every
    finished cell of the grid (selected this time or not) and is rewritten after
    each cell, so an interrupted run leaves the table of what is done.

    Args:
        base_config: the base YAML (``None``: the defaults).
        out: the output folder ``DIR``.
        overrides: ``KEY=VALUE`` applied to every cell.
        cells: names of the cells to run (the base cell is always run); default all.
        grid: a YAML grid file instead of :func:`default_grid`.
        quiet: no progress lines on stderr.
        jobs: cells trained at the same time, each in its own (spawned) process;
            the test-time cells are evaluated afterwards in this process. On a
            CPU, several 1-thread processes use the cores better than one
            multi-threaded run of small networks.
        threads: torch threads of each worker process (default: 1 when
            ``jobs > 1``); ignored when ``jobs == 1``.

    Returns:
        ``{"cells": [result per selected cell], "ran": [names], "skipped": [names],
        "table": path, "json": path}``.

    Raises:
        AblationError, ConfigError: for a bad grid or override, or a selected cell
            whose folder holds another configuration.
    """
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise AblationError("org-pyg ablate runs in one process; launch it without torchrun")
    out = Path(out)
    base_cfg = cell_config(base_config, overrides, Cell(BASE_CELL, "", ""))
    grid_cells = load_grid(grid) if grid is not None else default_grid(base_cfg)
    chosen = select_cells(grid_cells, cells)
    selected = {c.name for c in chosen}
    # cells not selected this time only matter when they hold a result for the table
    prepared = {c.name: _prepare(c, base_config, overrides, out) for c in grid_cells
                if c.name in selected or (out / "cells" / c.name / "result.json").is_file()}
    for c in chosen:
        _check_folder(prepared[c.name])

    results: Dict[str, Dict[str, Any]] = {}
    for c in grid_cells:
        if c.name not in prepared:
            continue
        done = _finished(prepared[c.name])
        if done is not None:
            results[c.name] = done
    header = {"base_config": None if base_config is None else str(base_config),
              "overrides": list(overrides), "grid": None if grid is None else str(grid),
              "model": base_cfg.model.name, "dataset": base_cfg.dataset.name,
              "scene": base_cfg.dataset.scene, "seed": base_cfg.seed}
    if jobs < 1:
        raise AblationError(f"jobs must be >= 1, got {jobs}")
    ran, skipped, todo = [], [], []
    code = source_digest()
    for c in chosen:
        if c.name in results:
            trained_by = results[c.name].get("code")
            note = ("" if trained_by == code else f"; trained by other code (source "
                    f"{trained_by or 'not recorded'}, now {code}): a new --out runs it again")
            _log(f"{c.name}: finished, skipped ({prepared[c.name].result_path}){note}", quiet)
            skipped.append(c.name)
        else:
            todo.append(c)
    if jobs > 1:
        # trained cells do not depend on each other; the test-time ones need the base
        parallel = [c for c in todo if not c.test_only]
        for name, result in _run_parallel([prepared[c.name] for c in parallel], jobs,
                                          threads or 1, quiet):
            results[name] = result
            ran.append(name)
            write_outputs(out, header, grid_cells, results)
        todo = [c for c in todo if c.test_only]
    for c in todo:
        results[c.name] = _run_cell(prepared[c.name], results, quiet)
        ran.append(c.name)
        write_outputs(out, header, grid_cells, results)
    if not ran:
        write_outputs(out, header, grid_cells, results)
    return {"cells": [results[c.name] for c in chosen], "ran": ran, "skipped": skipped,
            "table": out / "ablation.md", "json": out / "ablation.json"}


def _run_cell_in_worker(p: _Prepared, threads: int, quiet: bool) -> Dict[str, Any]:
    torch.set_num_threads(threads)
    return _run_cell(p, {}, quiet)


def _run_parallel(cells: Sequence[_Prepared], jobs: int, threads: int, quiet: bool):
    """Yields ``(name, result)`` of each trained cell as its worker finishes; the
    first failure stops the pool (cells finished so far keep their results)."""
    if not cells:
        return
    _log(f"training {len(cells)} cell(s) in {min(jobs, len(cells))} processes, "
         f"{threads} thread(s) each", quiet)
    with ProcessPoolExecutor(max_workers=min(jobs, len(cells)),
                             mp_context=mp.get_context("spawn"),
                             initializer=worker_initializer,
                             initargs=(os.getpid(),)) as pool:
        pending = {pool.submit(run_in_worker, _run_cell_in_worker, p, threads,
                               quiet): p.cell.name
                   for p in cells}
        while pending:
            done, _ = wait(pending, return_when=FIRST_EXCEPTION)
            for future in done:
                name = pending.pop(future)
                try:
                    result = future.result()
                except BaseException:
                    for other in pending:
                        other.cancel()
                    raise
                yield name, result


def _run_cell(p: _Prepared, results: Dict[str, Dict[str, Any]],
              quiet: bool) -> Dict[str, Any]:
    """Trains (unless test-time only) and evaluates one cell; writes its
    ``result.json`` atomically at the end."""
    cell, cfg = p.cell, p.cfg
    spec = {**cell.to_dict(), "fingerprint": p.fingerprint, "seed": cfg.seed,
            "config": config_to_dict(cfg)}
    write_json_atomic(p.spec_path, spec)
    t0 = time.perf_counter()
    if cell.test_only:
        if BASE_CELL not in results:
            raise AblationError(f"cell {cell.name!r} evaluates the {BASE_CELL!r} cell's "
                                f"checkpoint, which has not been trained")
        training: Dict[str, Any] = {"from": BASE_CELL, "trained_now": False}
    else:
        training = _train_cell(cfg, p.cell_dir, quiet)
    train_seconds = time.perf_counter() - t0
    _log(f"{cell.name}: evaluating on {cfg.dataset.test_split}", quiet)
    t1 = time.perf_counter()
    evaluation = evaluate(cfg, p.train_dir / "checkpoints" / LAST,
                          out_dir=p.cell_dir / "eval", progress=False,
                          title=f"ablation {cell.name}")
    result = {**cell.to_dict(), "fingerprint": p.fingerprint, "seed": cfg.seed,
              "num_classes": _num_classes(cfg),
              "keep_ratio_seed": cfg.eval.keep_ratio_seed, "train_dir": str(p.train_dir),
              "training": training, "metrics": _summary(evaluation),
              "eval_dir": str(p.cell_dir / "eval"),
              "seconds": {"train": train_seconds, "eval": time.perf_counter() - t1},
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "code": source_digest()}
    write_json_atomic(p.result_path, result)
    ov = result["metrics"].get("overall") or {}
    _log(f"{cell.name}: median {format_value(ov.get('median_translation'), 3)} m, "
         f"{format_value(ov.get('median_rotation'), 2)}°", quiet)
    return result
