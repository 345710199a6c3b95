"""How ORGPoseNet starts: its variants retrained on a finished ``org-pyg demo`` run.

The demo trains PoseNet and ORGOnly, then ORGPoseNet from them
(:data:`~org_pyg.experiments.demo.WARM_START`). This script retrains ORGPoseNet in
the same scene, on the same graphs, with the demo's recipe and epochs, starting
from the demo's trained runs in other ways, and compares each with the demo's
PoseNet on both test splits:

* ``graph``: the graph branch and head from ORGOnly, the trunk from random weights
  at the random-init backbone lr 1e-3 (the demo's start before the trunk was warm);
* ``graph+trunk@1e-3``: and the trunk from PoseNet's, still at 1e-3;
* ``graph+trunk@1e-4``: the trunk from PoseNet's at the paper's backbone lr 1e-4
  (the demo's recipe);
* ``graph+frozen trunk``: the trunk from PoseNet's, frozen (``model.freeze_trunk``);
* ``graph+trunk layer4@1e-4``: the trunk from PoseNet's, frozen up to ``layer3``
  (``model.freeze_trunk=layer3``), its ``layer4`` training at 1e-4.

Beside them, with no training, the camera centres half way between PoseNet's and
ORGOnly's predictions (from their ``eval-<split>/errors.json``): whether the two
branches carry complementary information that a fused model could use.

Usage::

    org-pyg demo --seed 1 --out runs/demo1
    python benchmarks/fusion_start.py --demo runs/demo1 [--variants graph,graph+trunk@1e-4]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Dict, List, Optional

#: Variant → (the runs of the demo it starts from, overrides on the demo's recipe).
VARIANTS = {
    "graph": (("model.graph_weights",), ["optim.backbone_lr=0.001"]),
    "graph+trunk@1e-3": (("model.graph_weights", "model.image_weights"),
                         ["optim.backbone_lr=0.001"]),
    "graph+trunk@1e-4": (("model.graph_weights", "model.image_weights"), []),
    "graph+frozen trunk": (("model.graph_weights", "model.image_weights"),
                           ["model.freeze_trunk=true"]),
    "graph+trunk layer4@1e-4": (("model.graph_weights", "model.image_weights"),
                                ["model.freeze_trunk=layer3"]),
}


def _common(demo: Path) -> dict:
    """The demo's settings, read back from its runs' configurations."""
    from org_pyg.train.config import load_config

    plain = load_config(demo / "posenet" / "config.yaml")
    graph = load_config(demo / "orgonly" / "config.yaml")
    table = json.loads((demo / "table.json").read_text())
    return dict(preset=table["preset"], data_root=plain.dataset.root, out=None,
                image_size=plain.dataset.image_size, batch_size=plain.batch_size,
                backbone=plain.model.kwargs["backbone"],
                backbone_weights=plain.model.kwargs.get("backbone_weights"),
                seed=table["seed"], progress=False, paper=False,
                detections_root=graph.dataset.kwargs.get("detections_root"))


def run_variant(name: str, demo: Path, out: Path, epochs: Optional[int]) -> dict:
    """Trains and evaluates ORGPoseNet started as ``name``; returns its table row."""
    from org_pyg.experiments import demo as demo_module

    keys, extra = VARIANTS[name]
    warm = {key: str(demo / demo_module.WARM_START[key]) for key in keys}
    common = dict(_common(demo), out=out / name.replace(" ", "_"))
    row, _ = demo_module._train_and_evaluate(
        "orgposenet", epochs or demo_module.EPOCHS["orgposenet"], common, None, False, warm,
        extra=extra)
    return row


def averaged_branches(demo: Path, split: str) -> float:
    """Median translation error (m) of the mean of PoseNet's and ORGOnly's predicted
    camera centres on ``split`` of the demo run."""
    import numpy as np

    def frames(model):
        path = demo / model / f"eval-{split}" / "errors.json"
        return json.loads(path.read_text())["frames"]

    a, b = frames("posenet"), frames("orgonly")
    if [f["image"] for f in a] != [f["image"] for f in b]:
        raise ValueError(f"{demo}: posenet and orgonly were evaluated on other frames")
    pred = (np.array([f["t_pred"] for f in a]) + np.array([f["t_pred"] for f in b])) / 2
    truth = np.array([f["t_gt"] for f in a])
    return float(np.median(np.linalg.norm(pred - truth, axis=1)))


def format_table(demo: Path, rows: Dict[str, dict]) -> str:
    from org_pyg.experiments.demo import SPLITS

    table = json.loads((demo / "table.json").read_text())
    ref = {r["model"]: r for r in table["rows"]}
    base = {s: ref["posenet"]["splits"][s]["overall"]["median_translation"] for s in SPLITS}
    lines = [f"Seed {table['seed']}, graphs: {table['detections']}; median translation (m) "
             f"and its ratio to the demo's PoseNet ({base['in_distribution']:.3f} / "
             f"{base['shifted']:.3f} m).", "",
             "| ORGPoseNet starts from | epochs | in_distribution t | ratio | shifted t "
             "| ratio | train s |", "|---|---:|---:|---:|---:|---:|---:|"]
    demo_row = ref.get("orgposenet")
    for name, row in list(rows.items()) + ([("the demo's run", demo_row)] if demo_row else []):
        t = {s: row["splits"][s]["overall"]["median_translation"] for s in SPLITS}
        lines.append(f"| {name} | {row['epochs']} | {t['in_distribution']:.3f} | "
                     f"{t['in_distribution'] / base['in_distribution']:.2f}× | "
                     f"{t['shifted']:.3f} | {t['shifted'] / base['shifted']:.2f}× | "
                     f"{row['train_seconds']:.0f} |")
    t = {s: averaged_branches(demo, s) for s in SPLITS}
    lines.append(f"| (no training) the mean of PoseNet's and ORGOnly's predictions | – | "
                 f"{t['in_distribution']:.3f} | "
                 f"{t['in_distribution'] / base['in_distribution']:.2f}× | "
                 f"{t['shifted']:.3f} | {t['shifted'] / base['shifted']:.2f}× | – |")
    return "\n".join(lines)


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demo", type=Path, required=True,
                   help="the --out folder of a finished org-pyg demo run")
    p.add_argument("--variants", default=",".join(VARIANTS),
                   help=f"comma-separated, from {list(VARIANTS)} (default: all)")
    p.add_argument("--epochs", type=int, help="ORGPoseNet's epochs (default: the demo's)")
    p.add_argument("--out", type=Path, help="run folders (default: <demo>/fusion_start)")
    args = p.parse_args(argv)
    names = [v.strip() for v in args.variants.split(",") if v.strip()]
    unknown = [v for v in names if v not in VARIANTS]
    if unknown or not names:
        p.error(f"--variants: unknown {unknown}; choose from {list(VARIANTS)}")
    for needed in ("table.json", "posenet/config.yaml", "orgonly/config.yaml"):
        if not (args.demo / needed).is_file():
            p.error(f"--demo: {args.demo / needed} is missing; pass the --out folder of "
                    f"a finished org-pyg demo run with posenet and orgonly")
    out = args.out or args.demo / "fusion_start"
    rows = {}
    for name in names:
        t0 = time.perf_counter()
        rows[name] = run_variant(name, args.demo, out, args.epochs)
        print(f"[fusion_start] {name}: {time.perf_counter() - t0:.0f} s", flush=True)
    print(format_table(args.demo, rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
