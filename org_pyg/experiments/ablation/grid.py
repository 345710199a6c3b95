"""The ablation grid: its cells (the paper's default grid, a YAML grid file, the
``--cells`` selection) and each cell's configuration and fingerprint."""
from __future__ import annotations

import dataclasses
import hashlib
import inspect
import json
import math
import os
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import yaml

from ... import _catalogue
from ..._configs import find_config
from ..._errors import InputError
from ...pose.models import MODELS, PoseNet
from ...train.config import ConfigError, load_config, read_yaml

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
COSMETIC_KEYS = ("output", "device", "progress", "num_workers", "dataset.in_memory",
                 "log_every", "checkpoint_every", "eval.plot", "eval.batch_size", "eval.dcre",
                 "eval.dcre_stride", "eval.dcre_intrinsics")
#: Where the graph models' ObjectRelationGraph settings live in a config.
ORG_KEY = "model.org"


def _takes_graphs(name: str) -> bool:
    """Whether the model of that name reads detection graphs (the catalogue says)."""
    return _catalogue.is_registered(name) and _catalogue.kind_of(name).takes_graphs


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
    target = _catalogue.kind_of(cfg.model.name).image_counterpart
    if target is None:  # orgonly has no image network: no relation layers
        return [f"{ORG_KEY}.layers=0"], "0"
    title = MODELS[target].__name__
    accepted = set(_defaults(PoseNet))
    kwargs = {k: v for k, v in cfg.model.kwargs.items() if k in accepted}
    reset = [] if cfg.model.org.is_default() else [f"{ORG_KEY}={{}}"]
    return [f"model.name={target}", f"model.kwargs={_yaml_flow(kwargs)}", *reset], \
        f"0 ({title})"


def default_grid(cfg) -> List[Cell]:
    """The paper's grid (plus class encoding and box normalisation) for the resolved
    base configuration ``cfg``; see :mod:`org_pyg.experiments.ablation`.

    Raises:
        AblationError: when the base is not a graph model (``orgposenet``,
            ``orgmapnet``, ``orgonly``).
    """
    if not _takes_graphs(cfg.model.name):
        graph_models = [n for n in _catalogue.model_names() if _takes_graphs(n)]
        raise AblationError(f"model.name: the ablation grid varies the object relation graph; "
                            f"expected one of {graph_models}, got {cfg.model.name!r}")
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
        FileNotFoundError, AblationError: naming the file and the entry (also for a
            file that is not UTF-8 YAML, see :func:`~org_pyg.train.config.parse_yaml`).
    """
    path = find_config(path, "grid")  # a file, else a built-in name (ablation/keep_ratios)
    data = read_yaml(path, AblationError)
    if isinstance(data, dict):
        data = data.get("cells")
    if not isinstance(data, list):
        raise AblationError(f"{path}: expected a list of cells (or a mapping with 'cells')")
    cells, seen = [], set()
    for i, entry in enumerate(data):
        where = f"{path}: cells[{i}]"
        if not isinstance(entry, dict) or "name" not in entry:
            raise AblationError(f"{where}: expected a mapping with a 'name'")
        unknown = sorted(map(str, set(entry) - {"name", "group", "label", "set"}))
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
    """SHA-256 of a resolved config, less :data:`COSMETIC_KEYS`. A setting that a
    stored config lacks (written before the setting existed) counts as its default,
    so a run made earlier keeps its fingerprint."""
    from org_pyg.train.config import ConfigError, config_from_dict, config_to_dict

    try:
        config = config_to_dict(config_from_dict(config))
    except (ConfigError, TypeError, ValueError):
        pass  # not a whole training config: hashed as it is
    flat = {k: v for k, v in _flatten(config).items() if k not in COSMETIC_KEYS}
    payload = json.dumps({"config": flat}, sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()


def cell_config(base_config: Optional[PathLike], base_overrides: Sequence[str], cell: Cell):
    """The :class:`~org_pyg.train.config.TrainConfig` of ``cell``: the base config
    with ``base_overrides`` and then the cell's overrides.

    Raises:
        ConfigError, AblationError: naming the cell and the key.
    """
    try:
        _refuse_replaced(list(base_overrides) + list(cell.overrides))
        cfg = load_config(base_config, list(base_overrides) + list(cell.overrides))
    except (ConfigError, AblationError) as e:
        raise type(e)(f"cell {cell.name!r}: {e}") from None
    if cfg.model.org.class_encoding != "scalar" and not _takes_graphs(cfg.model.name):
        raise AblationError(f"cell {cell.name!r}: {ORG_KEY}.class_encoding needs a graph "
                            f"model, got model.name={cfg.model.name!r}")
    return cfg
