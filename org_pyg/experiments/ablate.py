r"""The paper's ablation grid (Table IV of "Objects Matter") from one base config.

``org-pyg ablate --config BASE.yaml --out DIR [--set KEY=VALUE ...] [--cells a,b]``
derives a grid of *cells* from the base configuration. Each cell is a named list
of overrides in ``--set`` syntax, applied after the command line's own ``--set``
overrides; the cell is trained (unless it only changes test-time settings),
evaluated on ``dataset.test_split``, and the median / mean errors of all cells go
into ``DIR/ablation.md`` (a Markdown table laid out like Table IV) and
``DIR/ablation.json``.

The default grid, for a base with ``L`` relation layers, ``k`` neighbours, ``max``
aggregation and dynamic graphs (the paper's ORGPoseNet / ORGMapNet):

* ``base``: no overrides (the reference row; always run);
* ``layers0``: the image-only network (``model.name=posenet`` / ``mapnet`` with the
  ``model.kwargs`` that network accepts, and ``model.org={}`` if the base changes
  the ORG settings), the paper's "0 (MapNet)" row; for an ``orgonly`` base
  ``model.org.layers=0``;
* ``layers1`` ... ``layers4``: ``model.org.layers=n`` (every ``n`` in 1–4 but ``L``);
* ``k3``: ``model.org.k=3`` (``k5`` if the base already has ``k = 3``);
* ``aggr_sum``: ``model.org.aggr=sum`` (``aggr_max`` if the base sums);
* ``static``: ``model.org.dynamic=false`` (``dynamic`` if the base is static);
* ``keep0.2``, ``keep0.6``, ``keep0.8``: ``eval.keep_ratio=r``, detections dropped at
  test time only;
* ``class_embedding``: ``model.org.class_encoding=embedding`` and
  ``model.org.num_classes=auto`` (counted from the dataset by
  :func:`org_pyg.train.builders.count_classes`), a learned class embedding instead
  of the class id as a number (``class_scalar`` if the base already embeds or
  one-hot encodes the classes);
* ``pixel_boxes``: ``dataset.box_units=pixels``, boxes in pixels of the detection
  image (``cx, cy, w, h`` times its width / height, clipped to it; close to, not
  the same as, the authors' unclipped ``[cy, cx, h, w]`` in pixels of a frame
  stretched to 341 px wide, RIO10 455 px tall) instead of normalised, for every
  split (``normalized_boxes`` if the base uses pixels).

The base row stands for ``L`` layers and for keep ratio 1.0 (as in the paper). The
ORG settings all live in the base's ``model.org`` block
(:class:`~org_pyg.nn.ORGConfig`), the one place a cell overrides them.

Every cell is a plain configuration: its ``cell.json`` and its run's
``config.yaml`` hold everything the run was trained with, so ``org-pyg eval
--config <cell>/run/config.yaml`` rebuilds the same model and inputs. (The former
``ablate.boxes`` / ``ablate.class_encoding`` / ``ablate.num_classes`` keys are
refused with the name of the config field that replaced them.)

A cell whose overrides all lie under ``eval.`` (the keep ratios) is not trained: it
evaluates the base cell's checkpoint. Every cell keeps the base's ``seed`` (and
``eval.keep_ratio_seed``), so cells differ only by their overrides.

Layout of ``DIR``::

    ablation.md, ablation.json   the table and all results (rewritten after each cell)
    cells/<name>/cell.json       the cell: overrides and resolved config (written first)
    cells/<name>/run/            the training run (checkpoints/, metrics.jsonl, ...)
    cells/<name>/trained.json    written when its training has finished
    cells/<name>/eval/           the evaluation report (metrics.json, errors.json, ...)
    cells/<name>/result.json     written atomically when the cell is finished

Resuming: a cell with ``result.json`` is skipped; one with ``trained.json`` is only
evaluated; one with a checkpoint resumes training from it (see
:mod:`org_pyg.train.engine`); the others start afresh. A cell folder whose
``cell.json`` records a different configuration is an error (use another ``--out``
or delete the folder), so a result is never reused for other settings. Settings
that do not change the results (``output``, ``device``, ``progress``,
``num_workers``, ``log_every``, ``checkpoint_every``, ``eval.plot``,
``eval.batch_size`` and the DCRE settings ``eval.dcre*``, which the table does not
show) are not compared.

A custom grid: ``--grid FILE.yaml`` with a list of cells, each
``{name: ..., group: ..., label: ..., set: [KEY=VALUE, ...]}``; the ``base`` cell
(no overrides) is added when missing.
"""
from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

from .._errors import InputError
from .._io import atomic_write, atomic_write_json

__all__ = ["Cell", "AblationError", "default_grid", "load_grid", "select_cells",
           "cell_config", "run_ablation", "format_table", "add_arguments", "run",
           "BASE_CELL"]

PathLike = Union[str, os.PathLike]

#: Name of the reference cell (no overrides).
BASE_CELL = "base"
#: The former ``ablate.`` switches and the config fields that replaced them.
REPLACED_KEYS: Dict[str, str] = {
    "ablate.boxes": "dataset.box_units",
    "ablate.class_encoding": "model.org.class_encoding",
    "ablate.num_classes": "model.org.num_classes",
}
#: Keep ratios of the paper's "Objects Detected" rows.
KEEP_RATIOS = (0.2, 0.6, 0.8, 1.0)
#: Relation-layer counts of the paper's "GNN Layers" rows.
LAYER_COUNTS = (0, 1, 2, 3, 4)
#: Config keys left out of a cell's fingerprint: they do not change its results.
COSMETIC_KEYS = ("output", "device", "progress", "num_workers", "log_every",
                 "checkpoint_every", "eval.plot", "eval.batch_size", "eval.dcre",
                 "eval.dcre_stride", "eval.dcre_intrinsics")
GRAPH_MODELS = ("orgposenet", "orgmapnet", "orgonly")
#: Where the graph models' ObjectRelationGraph settings live in a config.
ORG_KEY = "model.org"
_IMAGE_ONLY = {"orgposenet": ("posenet", "PoseNet"), "orgmapnet": ("mapnet", "MapNet")}


class AblationError(InputError, ValueError):
    """The grid, a cell or the output folder is inconsistent; the message names the
    cell, key or file."""


# --------------------------------------------------------------------------- cells
@dataclasses.dataclass
class Cell:
    """One configuration of the grid.

    Attributes:
        name: identifier (folder name under ``DIR/cells``, ``--cells`` selector).
        group: row group of the table (e.g. ``"GNN layers"``).
        label: row label within the group (e.g. ``"k = 5 → 3"``).
        overrides: ``KEY=VALUE`` strings applied to the base config.
        extra_rows: further ``(group, label)`` rows this cell's result stands for
            (the base cell is also "4 layers" and "keep ratio 1.0").
    """

    name: str
    group: str
    label: str
    overrides: List[str] = dataclasses.field(default_factory=list)
    extra_rows: List[Tuple[str, str]] = dataclasses.field(default_factory=list)

    @property
    def test_only(self) -> bool:
        """Whether every override is a test-time (``eval.``) setting, so the base
        cell's checkpoint is evaluated instead of training."""
        return bool(self.overrides) and all(_key(o).startswith("eval.") for o in self.overrides)

    def to_dict(self) -> Dict[str, Any]:
        return {"name": self.name, "group": self.group, "label": self.label,
                "overrides": list(self.overrides), "test_only": self.test_only,
                "extra_rows": [list(r) for r in self.extra_rows]}


def _key(override: str) -> str:
    if "=" not in override:
        raise AblationError(f"override {override!r}: expected KEY=VALUE")
    return override.split("=", 1)[0].strip()


def _yaml_flow(value: Any) -> str:
    import yaml

    text = yaml.safe_dump(value, default_flow_style=True, width=10_000).strip()
    return text[:-3].strip() if text.endswith("...") else text


def _defaults(cls) -> Dict[str, Any]:
    return {n: p.default for n, p in inspect.signature(cls.__init__).parameters.items()
            if p.default is not inspect.Parameter.empty}


def _org_setting(cfg, name: str) -> Tuple[Any, str]:
    """The base model's ORG setting ``name`` and the dotted key a cell overrides it with."""
    return getattr(cfg.model.org, name), f"{ORG_KEY}.{name}"


def _base_layers(cfg) -> int:
    return len(cfg.model.org.relation_channels())


def _image_only_overrides(cfg) -> Tuple[List[str], str]:
    """Overrides turning the base graph model into its image-only counterpart (the
    paper's "0 (MapNet)" row) and the row label."""
    from org_pyg.pose.models import PoseNet

    name = cfg.model.name.lower()
    if name not in _IMAGE_ONLY:  # orgonly has no image network: no relation layers
        return [f"{ORG_KEY}.layers=0"], "0"
    target, title = _IMAGE_ONLY[name]
    accepted = set(_defaults(PoseNet))
    kwargs = {k: v for k, v in cfg.model.kwargs.items() if k in accepted}
    reset = [] if cfg.model.org.is_default() else [f"{ORG_KEY}={{}}"]
    return [f"model.name={target}", f"model.kwargs={_yaml_flow(kwargs)}", *reset], \
        f"0 ({title})"


def default_grid(cfg) -> List[Cell]:
    """The paper's grid (plus class encoding and box normalisation) for the resolved
    base configuration ``cfg``; see the module docstring.

    Raises:
        AblationError: when the base is not a graph model (``orgposenet``,
            ``orgmapnet``, ``orgonly``).
    """
    name = cfg.model.name.lower()
    if name not in GRAPH_MODELS:
        raise AblationError(f"model.name: the ablation grid varies the object relation graph; "
                            f"expected one of {list(GRAPH_MODELS)}, got {cfg.model.name!r}")
    layers = _base_layers(cfg)
    base_keep = float(cfg.eval.keep_ratio)
    base = Cell(BASE_CELL, "GNN layers", f"{layers} (base)", [],
                [("Objects detected", f"keep ratio = {base_keep:g} (base)")])
    cells: List[Cell] = [base]
    layer_rows: List[Tuple[int, Cell]] = [(layers, base)]
    for n in LAYER_COUNTS:
        if n == layers:
            continue
        if n == 0:
            overrides, label = _image_only_overrides(cfg)
        else:
            overrides, label = [f"{ORG_KEY}.layers={n}"], str(n)
        layer_rows.append((n, Cell(f"layers{n}", "GNN layers", label, overrides)))
    layer_rows.sort(key=lambda r: r[0])
    ordered = [c for _, c in layer_rows if c is not base]

    k, k_key = _org_setting(cfg, "k")
    k_alt = 3 if int(k) != 3 else 5
    ordered.append(Cell(f"k{k_alt}", "KNN neighbours", f"k = {k} → {k_alt}",
                        [f"{k_key}={k_alt}"]))
    aggr, aggr_key = _org_setting(cfg, "aggr")
    aggr_alt = "sum" if aggr != "sum" else "max"
    ordered.append(Cell(f"aggr_{aggr_alt}", "Aggregate mode", f"{aggr} → {aggr_alt}",
                        [f"{aggr_key}={aggr_alt}"]))
    dynamic, dyn_key = _org_setting(cfg, "dynamic")
    dynamic = bool(dynamic)
    ordered.append(Cell("static" if dynamic else "dynamic", "Update mode",
                        "dynamic → static" if dynamic else "static → dynamic",
                        [f"{dyn_key}={'false' if dynamic else 'true'}"]))
    for r in KEEP_RATIOS:
        if math.isclose(r, base_keep):
            continue
        ordered.append(Cell(f"keep{r:g}", "Objects detected", f"keep ratio = {r:g}",
                            [f"eval.keep_ratio={r:g}"]))
    encoding = cfg.model.org.class_encoding
    if encoding == "scalar":
        enc_sets = [f"{ORG_KEY}.class_encoding=embedding"]
        if cfg.model.org.num_classes is None:
            enc_sets.append(f"{ORG_KEY}.num_classes=auto")
        ordered.append(Cell("class_embedding", "Class encoding", "scalar → embedding",
                            enc_sets))
    else:
        ordered.append(Cell("class_scalar", "Class encoding", f"{encoding} → scalar",
                            [f"{ORG_KEY}.class_encoding=scalar"]))
    if cfg.dataset.box_units == "normalized":
        ordered.append(Cell("pixel_boxes", "Box normalisation", "normalised → raw pixels",
                            ["dataset.box_units=pixels"]))
    else:
        ordered.append(Cell("normalized_boxes", "Box normalisation",
                            "raw pixels → normalised", ["dataset.box_units=normalized"]))
    cells.extend(ordered)
    return cells


def load_grid(path: PathLike) -> List[Cell]:
    """Cells from a YAML file: a list (or ``{cells: [...]}``) of mappings with
    ``name``, optional ``group`` / ``label`` and ``set`` (a list of ``KEY=VALUE``).
    A ``base`` cell without overrides is put first when the file has none. ``path``
    is a file or a built-in name (``ablation/keep_ratios``).

    Raises:
        FileNotFoundError, AblationError: naming the file and the entry.
    """
    import yaml

    from org_pyg._configs import find_config

    path = find_config(path, "grid")  # a file, else a built-in name (ablation/keep_ratios)
    data = yaml.safe_load(path.read_text())
    if isinstance(data, dict):
        data = data.get("cells")
    if not isinstance(data, list):
        raise AblationError(f"{path}: expected a list of cells (or a mapping with 'cells')")
    cells, seen = [], set()
    for i, entry in enumerate(data):
        where = f"{path}: cells[{i}]"
        if not isinstance(entry, dict) or "name" not in entry:
            raise AblationError(f"{where}: expected a mapping with a 'name'")
        unknown = sorted(set(entry) - {"name", "group", "label", "set"})
        if unknown:
            raise AblationError(f"{where}: unknown key(s) {unknown}; expected name, group, "
                                f"label, set")
        name = str(entry["name"])
        _check_name(name, where)
        if name in seen:
            raise AblationError(f"{where}: duplicate cell name {name!r}")
        seen.add(name)
        overrides = entry.get("set") or []
        if isinstance(overrides, str):
            overrides = [overrides]
        if not isinstance(overrides, list) or not all(isinstance(o, str) for o in overrides):
            raise AblationError(f"{where}.set: expected a list of KEY=VALUE strings")
        for o in overrides:
            _key(o)
        if name == BASE_CELL and overrides:
            raise AblationError(f"{where}: the {BASE_CELL!r} cell is the reference and takes "
                                f"no overrides; put them in --set or the base config")
        cells.append(Cell(name, str(entry.get("group", "")), str(entry.get("label", name)),
                          list(overrides)))
    if BASE_CELL not in seen:
        cells.insert(0, Cell(BASE_CELL, "Base", "base"))
    return cells


def _check_name(name: str, where: str) -> None:
    ok = name and all(ch.isalnum() or ch in "._-" for ch in name) and name not in (".", "..")
    if not ok:
        raise AblationError(f"{where}: cell name {name!r} must be letters, digits, '.', '_' "
                            f"or '-' (it names a folder)")


def select_cells(cells: Sequence[Cell], names: Optional[Sequence[str]]) -> List[Cell]:
    """The cells named in ``names`` (in grid order), always with the base cell.

    Raises:
        AblationError: for a name not in the grid (listing the grid's names).
    """
    if not names:
        return list(cells)
    by_name = {c.name: c for c in cells}
    unknown = [n for n in names if n not in by_name]
    if unknown:
        raise AblationError(f"--cells: unknown cell(s) {unknown}; the grid has "
                            f"{list(by_name)}")
    wanted = set(names) | {BASE_CELL}
    return [c for c in cells if c.name in wanted]


def _refuse_replaced(overrides: Sequence[str]) -> None:
    """The former ``ablate.*`` switches are config fields now; say which."""
    for o in overrides:
        key = _key(o)
        if key.startswith("ablate."):
            field = REPLACED_KEYS.get(key)
            hint = (f"set {field} instead" if field else
                    f"the ablate.* keys were replaced by {sorted(REPLACED_KEYS.values())}")
            raise AblationError(f"{o!r}: unknown key {key!r}; {hint}")


# --------------------------------------------------------------------------- configs
def _flatten(d: Dict[str, Any], prefix: str = "") -> Dict[str, Any]:
    out = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict) and key in ("model", "dataset", "tuples", "optim", "loss",
                                           "augment", "eval"):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def fingerprint(config: Dict[str, Any]) -> str:
    """SHA-256 of a resolved config, less :data:`COSMETIC_KEYS`."""
    flat = {k: v for k, v in _flatten(config).items() if k not in COSMETIC_KEYS}
    payload = json.dumps({"config": flat}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


def cell_config(base_config: Optional[PathLike], base_overrides: Sequence[str], cell: Cell):
    """The :class:`~org_pyg.train.config.TrainConfig` of ``cell``: the base config
    with ``base_overrides`` and then the cell's overrides.

    Raises:
        ConfigError, AblationError: naming the cell and the key.
    """
    from org_pyg.train.config import ConfigError, load_config

    try:
        _refuse_replaced(list(base_overrides) + list(cell.overrides))
        cfg = load_config(base_config, list(base_overrides) + list(cell.overrides))
    except (ConfigError, AblationError) as e:
        raise type(e)(f"cell {cell.name!r}: {e}") from None
    if cfg.model.org.class_encoding != "scalar" and \
            cfg.model.name.lower() not in GRAPH_MODELS:
        raise AblationError(f"cell {cell.name!r}: {ORG_KEY}.class_encoding needs a graph "
                            f"model, got model.name={cfg.model.name!r}")
    return cfg


# --------------------------------------------------------------------------- running
def _write_json_atomic(path: Path, data: Any) -> None:
    atomic_write_json(path, data, indent=2, default=str)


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


def _summary(metrics: Dict[str, Any]) -> Dict[str, Any]:
    keys = ("overall", "sequences", "frames", "split", "epoch", "checkpoint", "keep_ratio",
            "ms_per_frame", "dcre")
    return {k: metrics.get(k) for k in keys if k in metrics}


def _num_classes(cfg) -> Optional[int]:
    """The class count of a non-scalar class encoding (``auto`` resolved), else ``None``."""
    from org_pyg.train.builders import org_config

    org = org_config(cfg)
    if org.class_encoding == "scalar":
        return None
    return org.num_classes


def _train_cell(cfg, cell_dir: Path, quiet: bool) -> Dict[str, Any]:
    """Trains (or resumes, or skips when ``trained.json`` exists) the cell's run."""
    from org_pyg.train.checkpoint import LAST
    from org_pyg.train.engine import train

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
    _write_json_atomic(marker, info)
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
    from org_pyg.train.config import config_to_dict

    cell_dir = out / "cells" / cell.name
    cfg = cell_config(base_config, overrides, cell)
    train_dir = out / "cells" / (BASE_CELL if cell.test_only else cell.name) / "run"
    cfg.output = str(train_dir)
    return _Prepared(cell, cfg, fingerprint(config_to_dict(cfg)), cell_dir, train_dir)


def _finished(p: _Prepared) -> Optional[Dict[str, Any]]:
    done = _read_json(p.result_path)
    return done if done is not None and done.get("fingerprint") == p.fingerprint else None


def _check_folder(p: _Prepared) -> None:
    from org_pyg.train.config import config_to_dict

    spec = _read_json(p.spec_path)
    if spec is None or spec.get("fingerprint") == p.fingerprint:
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
    for c in chosen:
        if c.name in results:
            _log(f"{c.name}: finished, skipped ({prepared[c.name].result_path})", quiet)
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
            _write_outputs(out, header, grid_cells, results)
        todo = [c for c in todo if c.test_only]
    for c in todo:
        results[c.name] = _run_cell(prepared[c.name], results, quiet)
        ran.append(c.name)
        _write_outputs(out, header, grid_cells, results)
    if not ran:
        _write_outputs(out, header, grid_cells, results)
    return {"cells": [results[c.name] for c in chosen], "ran": ran, "skipped": skipped,
            "table": out / "ablation.md", "json": out / "ablation.json"}


def _run_cell_in_worker(p: _Prepared, threads: int, quiet: bool) -> Dict[str, Any]:
    import torch

    torch.set_num_threads(threads)
    return _run_cell(p, {}, quiet)


def _run_parallel(cells: Sequence[_Prepared], jobs: int, threads: int, quiet: bool):
    """Yields ``(name, result)`` of each trained cell as its worker finishes; the
    first failure stops the pool (cells finished so far keep their results)."""
    if not cells:
        return
    import multiprocessing as mp
    from concurrent.futures import FIRST_EXCEPTION, ProcessPoolExecutor, wait

    _log(f"training {len(cells)} cell(s) in {min(jobs, len(cells))} processes, "
         f"{threads} thread(s) each", quiet)
    with ProcessPoolExecutor(max_workers=min(jobs, len(cells)),
                             mp_context=mp.get_context("spawn")) as pool:
        pending = {pool.submit(_run_cell_in_worker, p, threads, quiet): p.cell.name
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
    from org_pyg.experiments.evaluate import evaluate
    from org_pyg.train.checkpoint import LAST
    from org_pyg.train.config import config_to_dict

    cell, cfg = p.cell, p.cfg
    spec = {**cell.to_dict(), "fingerprint": p.fingerprint, "seed": cfg.seed,
            "config": config_to_dict(cfg)}
    _write_json_atomic(p.spec_path, spec)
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
    metrics = evaluate(cfg, p.train_dir / "checkpoints" / LAST, out_dir=p.cell_dir / "eval",
                       progress=False, title=f"ablation {cell.name}")
    result = {**cell.to_dict(), "fingerprint": p.fingerprint, "seed": cfg.seed,
              "num_classes": _num_classes(cfg),
              "keep_ratio_seed": cfg.eval.keep_ratio_seed, "train_dir": str(p.train_dir),
              "training": training, "metrics": _summary(metrics),
              "eval_dir": str(p.cell_dir / "eval"),
              "seconds": {"train": train_seconds, "eval": time.perf_counter() - t1},
              "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    _write_json_atomic(p.result_path, result)
    ov = result["metrics"].get("overall") or {}
    _log(f"{cell.name}: median {_fmt(ov.get('median_translation'), 3)} m, "
         f"{_fmt(ov.get('median_rotation'), 2)}°", quiet)
    return result


# --------------------------------------------------------------------------- table
def _fmt(value: Optional[float], digits: int) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{float(value):.{digits}f}"


#: Columns of the table: title, summary key, decimals.
COLUMNS = (("median t (m)", "median_translation", 3), ("median r (°)", "median_rotation", 2),
           ("mean t (m)", "mean_translation", 3), ("mean r (°)", "mean_rotation", 2))


def table_rows(cells: Sequence[Cell], results: Dict[str, Dict[str, Any]]) -> List[Dict[str, Any]]:
    """The table's rows in grid order, grouped: ``{"group", "label", "cell", "values"}``
    (``values`` keyed by summary key); a cell standing for several rows (the base)
    appears in each; cells without a result are left out."""
    groups: Dict[str, List[Dict[str, Any]]] = {}
    for c in cells:
        if c.name not in results:
            continue
        overall = (results[c.name].get("metrics") or {}).get("overall") or {}
        values = {key: overall.get(key) for _, key, _ in COLUMNS}
        for group, label in [(c.group, c.label)] + [tuple(r) for r in c.extra_rows]:
            groups.setdefault(group, []).append({"group": group, "label": label,
                                                 "cell": c.name, "values": values})
    order = {name: i for i, name in enumerate(["Base", "GNN layers", "KNN neighbours",
                                               "Aggregate mode", "Update mode",
                                               "Objects detected"])}
    rows: List[Dict[str, Any]] = []
    for group in sorted(groups, key=lambda g: order.get(g, len(order))):
        members = groups[group]
        if group == "Objects detected":
            members.sort(key=lambda r: _keep_of(r["label"]))
        rows.extend(members)
    return rows


def _keep_of(label: str) -> float:
    try:
        return float(label.split("=", 1)[1].split()[0])
    except (IndexError, ValueError):
        return float("inf")


def format_table(cells: Sequence[Cell], results: Dict[str, Dict[str, Any]],
                 title: str = "", note: str = "") -> str:
    """The Markdown report: the table like Table IV (one row per configuration,
    median and mean errors) and the list of cells with their overrides."""
    lines = [f"# {title or 'Ablation study'}", ""]
    if note:
        lines += [note, ""]
    lines.append("| Group | Configuration | Cell | " + " | ".join(c[0] for c in COLUMNS) + " |")
    lines.append("|---|---|---|" + "---:|" * len(COLUMNS))
    previous = None
    for row in table_rows(cells, results):
        group = row["group"] if row["group"] != previous else ""
        previous = row["group"]
        vals = " | ".join(_fmt(row["values"][key], d) for _, key, d in COLUMNS)
        lines.append(f"| {group} | {row['label']} | `{row['cell']}` | {vals} |")
    lines += ["", "## Cells", ""]
    for c in cells:
        r = results.get(c.name)
        state = "not run" if r is None else (
            f"test-time only, evaluates `{BASE_CELL}`'s checkpoint" if c.test_only
            else "trained")
        sets = ", ".join(f"`{o}`" for o in c.overrides) or "no overrides (the base config)"
        extra = ""
        if r is not None and r.get("num_classes"):
            extra = f"; {r['num_classes']} classes"
        lines.append(f"- `{c.name}` ({state}{extra}): {sets}")
    return "\n".join(lines) + "\n"


def _write_outputs(out: Path, header: Dict[str, Any], cells: Sequence[Cell],
                   results: Dict[str, Dict[str, Any]]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    metrics = (results.get(BASE_CELL) or {}).get("metrics") or {}
    title = (f"Ablation study: {header.get('model')} on {header.get('dataset')} / "
             f"{header.get('scene')}")
    sets = ", ".join(f"`{o}`" for o in header.get("overrides") or [])
    source = f"Base config `{header['base_config']}`" if header.get("base_config") \
        else "The default config"
    lines = [source + (f", with (every cell): {sets}." if sets else ".")]
    split = f"the `{metrics['split']}` split ({metrics.get('frames')} frames)" \
        if metrics.get("split") else "the test split"
    lines.append(f"Median and mean translation (m) and rotation (°) errors on {split}; every "
                 f"cell uses seed {header.get('seed')}.")
    text = format_table(cells, results, title, "\n\n".join(lines))
    atomic_write(out / "ablation.md", text)
    _write_json_atomic(out / "ablation.json",
                       {**header, "cells": [results[c.name] for c in cells
                                            if c.name in results],
                        "grid_cells": [c.to_dict() for c in cells],
                        "rows": table_rows(cells, results)})


# --------------------------------------------------------------------------- command line
HELP = ("run the paper's ablation grid (GNN layers, k, aggregation, dynamic graph, keep ratio, "
        "class encoding, box normalisation) from one config; writes a Table IV-like Markdown "
        "table")


def add_arguments(p) -> None:
    p.add_argument("--config", default=None, help="base YAML configuration")
    p.add_argument("--out", required=True, help="output folder (ablation.md, ablation.json, "
                                                "cells/<name>/)")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="KEY=VALUE", help="override a field of every cell (repeatable)")
    p.add_argument("--cells", default=None,
                   help="comma-separated cell names to run (the base cell is always run)")
    p.add_argument("--grid", default=None, help="YAML grid file instead of the paper's grid")
    p.add_argument("--list", action="store_true", help="print the grid's cells and exit")
    p.add_argument("--jobs", type=int, default=1,
                   help="cells trained at the same time, one process each (default: 1)")
    p.add_argument("--threads", type=int, default=None,
                   help="torch threads per process with --jobs > 1 (default: 1)")
    p.add_argument("--quiet", action="store_true", help="no progress lines")


def run(args) -> int:
    names = [n.strip() for n in args.cells.split(",") if n.strip()] if args.cells else None
    if args.list:
        cfg = cell_config(args.config, args.overrides, Cell(BASE_CELL, "", ""))
        grid = load_grid(args.grid) if args.grid else default_grid(cfg)
        for c in select_cells(grid, names):
            kind = " [test-time]" if c.test_only else ""
            print(f"{c.name:<18} {c.group + ': ' + c.label:<44}{kind} "
                  f"{' '.join(c.overrides) or '(no overrides)'}")
        return 0
    result = run_ablation(args.config, args.out, args.overrides, names, args.grid,
                          quiet=args.quiet, jobs=args.jobs, threads=args.threads)
    print(Path(result["table"]).read_text(), end="")
    print(f"ran {len(result['ran'])} cell(s), skipped {len(result['skipped'])} finished; "
          f"wrote {result['table']} and {result['json']}")
    return 0

